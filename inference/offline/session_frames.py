"""The frames of a recorded session, per trigger index, as the detector's views."""

from __future__ import annotations

import concurrent.futures
import os
import pathlib

import numpy as np

from acquisition.cameras.protocol import PixelFormat
from acquisition.storage import RecordKind, SessionReader
from inference.geometry.rig import Rig
from inference.offline.detect import ViewFrame

DETECTABLE_FORMATS = {
    f.value: f for f in (PixelFormat.MONO8, PixelFormat.BAYER_RG8, PixelFormat.RGB8)
}


class InferInputError(ValueError):
    """A session, calibration or model that ``oms infer`` cannot run on; names the value."""


class SessionFrames:
    """A session folder (ring buffer or archive) read through the calibrated cameras it has.

    The views are the calibration's cameras that the session recorded, in calibration
    order; a session camera the calibration lacks is an error (it would be silently
    ignored otherwise).
    """

    def __init__(
        self, folder: pathlib.Path, calibration: Rig, *, read_threads: int | None = None
    ) -> None:
        # Decoding dominates reading (zstd and the row sums release the GIL): one thread a
        # few views, so that 62 views decode in the time the model takes for their crops.
        threads = read_threads or max(1, min(8, (os.cpu_count() or 1)))
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max_workers=threads, thread_name_prefix="oms-infer-decode"
        )
        self.reader = SessionReader(pathlib.Path(folder))
        try:
            recorded = list(self.reader.cameras)
            uncalibrated = [n for n in recorded if n not in calibration.names]
            if uncalibrated:
                raise InferInputError(
                    f"{folder}: cameras {', '.join(uncalibrated)} are not in the calibration "
                    f"(it has {', '.join(calibration.names)})"
                )
            self.rig = Rig([c for c in calibration if c.name in recorded])
            self.session_id = str(self.reader.manifest.session_id)
        except BaseException:
            self.reader.close()
            self._pool.shutdown()
            raise

    @property
    def camera_names(self) -> list[str]:
        return self.rig.names

    def trigger_range(self) -> tuple[int, int] | None:
        """(first, last) trigger index any camera holds a record of; None if none."""
        lows, highs = [], []
        for name in self.rig.names:
            indices = self.reader.camera(name).trigger_indices()
            if len(indices):
                lows.append(int(indices[0]))
                highs.append(int(indices[-1]))
        return (min(lows), max(highs)) if lows else None

    def views(self, trigger_index: int) -> list[ViewFrame | None]:
        """Every view's frame at ``trigger_index`` (None: a gap, not written, overwritten or corrupt)."""
        return list(self._pool.map(lambda camera: self._view(camera, trigger_index), self.rig))

    def _view(self, camera, trigger_index: int) -> ViewFrame | None:
        record = self.reader.read(camera.name, trigger_index)
        if record.kind is not RecordKind.FRAME:
            return None
        pixel_format = DETECTABLE_FORMATS.get(record.pixel_format)
        if pixel_format is None:
            raise InferInputError(
                f"camera {camera.name} trigger index {trigger_index}: pixel format {record.pixel_format} "
                f"cannot be detected on (expected one of {', '.join(DETECTABLE_FORMATS)})"
            )
        if (record.width, record.height) != tuple(camera.size):
            raise InferInputError(
                f"camera {camera.name} trigger index {trigger_index}: frames are {record.width}x{record.height}, "
                f"the calibration says {camera.size[0]}x{camera.size[1]}"
            )
        return ViewFrame(camera, np.asarray(record.image()), pixel_format, trigger_index)

    def close(self) -> None:
        self._pool.shutdown()
        self.reader.close()

    def __enter__(self) -> SessionFrames:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
