"""A Lab Streaming Layer outlet of the poses, for labs that record through LSL (extra ``lsl``).

One LSL stream of type ``MoCap``, float64, irregular rate, ``animals × 13 × 3`` channels
(animal-major, then landmark, then x/y/z, metres, NaN missing) followed by ``animals ×
13`` confidence channels, labelled ``a{id}_{landmark}_{x|y|z}`` / ``a{id}_{landmark}_conf``
in the stream's ``desc``. Each sample is stamped with the pose's trigger time mapped
onto LSL's clock, so LabRecorder lines it up with the lab's other streams.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from inference.stream.messages import DEFAULT_CLOCK, Pose, StreamMeta


def _pylsl() -> Any:
    try:
        import pylsl
    except ImportError as exc:  # the extra is optional
        raise ImportError(
            f"the LSL outlet needs pylsl: pip install 'openmonkeystudio[lsl]' ({exc})"
        ) from None
    return pylsl


class LslPoseOutlet:
    """Push poses of a fixed set of animals to an LSL outlet named ``name``."""

    def __init__(
        self,
        animal_ids: Sequence[int] = (0,),
        *,
        name: str = "OpenMonkeyStudio pose",
        source_id: str = "oms-pose-stream",
        meta: StreamMeta | None = None,
    ) -> None:
        ids = [int(i) for i in animal_ids]
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"animal ids {list(animal_ids)}: expected at least one, each once")
        self._pylsl = pylsl = _pylsl()
        self._meta = meta or StreamMeta()
        self._ids = ids
        self._row = {animal_id: row for row, animal_id in enumerate(ids)}
        n = len(self._meta.landmarks)
        self._n_landmarks = n
        self.channel_count = len(ids) * n * 4
        info = pylsl.StreamInfo(name, "MoCap", self.channel_count, pylsl.IRREGULAR_RATE, "double64", source_id)
        channels = info.desc().append_child("channels")
        for animal_id in ids:
            for landmark in self._meta.landmarks:
                for axis in "xyz":
                    ch = channels.append_child("channel")
                    ch.append_child_value("label", f"a{animal_id}_{landmark}_{axis}")
                    ch.append_child_value("unit", "meters")
                    ch.append_child_value("type", f"Position{axis.upper()}")
        for animal_id in ids:
            for landmark in self._meta.landmarks:
                ch = channels.append_child("channel")
                ch.append_child_value("label", f"a{animal_id}_{landmark}_conf")
                ch.append_child_value("type", "Confidence")
        info.desc().append_child_value("skeleton", ";".join(f"{a}-{b}" for a, b in self._meta.skeleton))
        info.desc().append_child_value("frame", "studio")
        self._outlet = pylsl.StreamOutlet(info)
        self.pushed = 0
        self.skipped_animals = 0  # animals in a pose that are not among animal_ids

    def sample(self, pose: Pose) -> np.ndarray:
        """The LSL sample of ``pose``: NaN for animals absent from it."""
        n = self._n_landmarks
        positions = np.full((len(self._ids), n, 3), np.nan)
        confidence = np.full((len(self._ids), n), np.nan)
        for animal in pose.animals:
            row = self._row.get(animal.id)
            if row is None:
                self.skipped_animals += 1
                continue
            positions[row] = animal.positions
            confidence[row] = animal.confidence
        return np.concatenate([positions.ravel(), confidence.ravel()])

    def lsl_timestamp(self, pose: Pose) -> float:
        """The trigger time on LSL's clock (``local_clock()``); now if the clock is not realtime."""
        now_lsl = self._pylsl.local_clock()
        if pose.trigger_clock != DEFAULT_CLOCK:
            return now_lsl
        return now_lsl - (time.time_ns() - pose.trigger_time_ns) / 1e9

    def push(self, pose: Pose) -> None:
        self._outlet.push_sample(self.sample(pose).tolist(), self.lsl_timestamp(pose))
        self.pushed += 1

    def have_consumers(self) -> bool:
        return bool(self._outlet.have_consumers())

    def close(self) -> None:
        del self._outlet

    def __enter__(self) -> LslPoseOutlet:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
