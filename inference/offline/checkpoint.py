"""Resuming a run: the finished chunks, kept in a folder next to the output.

``POSES.npz.partial/`` holds ``run.json`` (what the run is: session, model, calibration,
settings, shard) and one ``chunk-<first trigger index>.npz`` per finished chunk, each
written whole (temporary file, then rename), so a run killed at any moment leaves only
whole chunks. A rerun with the same ``run.json`` skips them; a rerun of a different run
onto the same output is refused, naming what differs. The folder is removed once the
output is written.
"""

from __future__ import annotations

import json
import pathlib
import shutil

from inference.geometry.atomic_write import atomic_write
from inference.offline.poses import PoseTable, load_npz, save_npz
from inference.offline.session_frames import InferInputError

RUN_FILE = "run.json"


def checkpoint_folder(output: pathlib.Path) -> pathlib.Path:
    output = pathlib.Path(output)
    return output.with_name(output.name + ".partial")


class Checkpoint:
    def __init__(self, folder: pathlib.Path, identity: dict) -> None:
        self.folder = pathlib.Path(folder)
        self.identity = json.loads(json.dumps(identity, sort_keys=True))  # as it reads back

    def open(self) -> int:
        """Create the folder, or check a leftover one is this run's; the chunks it holds."""
        run_file = self.folder / RUN_FILE
        if self.folder.exists():
            try:
                held = json.loads(run_file.read_text())
            except (OSError, ValueError):
                raise InferInputError(
                    f"{self.folder} exists but is not a checkpoint of oms infer (no readable {RUN_FILE}); remove it"
                ) from None
            if held != self.identity:
                differ = sorted(
                    k for k in set(held) | set(self.identity) if held.get(k) != self.identity.get(k)
                )
                raise InferInputError(
                    f"{self.folder} is the checkpoint of another run (it differs in {', '.join(differ)}); "
                    "remove it or choose another output"
                )
            return len(list(self.folder.glob("chunk-*.npz")))
        self.folder.mkdir(parents=False)
        with atomic_write(run_file, binary=False) as f:
            f.write(json.dumps(self.identity, sort_keys=True, indent=1) + "\n")
        return 0

    def _path(self, start: int) -> pathlib.Path:
        return self.folder / f"chunk-{start:012d}.npz"

    def load(self, start: int) -> PoseTable | None:
        path = self._path(start)
        return load_npz(path) if path.exists() else None

    def save(self, start: int, table: PoseTable) -> None:
        save_npz(table, self._path(start))

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
