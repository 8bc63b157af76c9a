"""``oms export``: per-camera PNG folders or videos, each with a frame table.

Frame table (CSV, one row per trigger index from the first to the last the exported
cameras hold): trigger_index, kind (frame, missed_pulse, transport_loss, not_written,
overwritten, corrupt), device_frame_id, device_timestamp_ns, host_receive_ns, status,
and ``file`` (images) or ``video_frame`` (video). Videos hold one frame per trigger
index, black where a camera has none, so that frame n of every camera's video is the
same trigger index: what DeepLabCut and anipose expect of synchronised videos.
"""

from __future__ import annotations

import csv
import pathlib
import shutil
import subprocess
from collections.abc import Callable, Sequence

import cv2
import numpy as np

from acquisition.storage.reader import CameraReader, Record, RecordKind, SessionReader

FORMATS = ("images", "video")
VIDEO_SUFFIX = ".mp4"


class ExportError(ValueError):
    """An export that cannot be made as asked; the message says why."""


def to_bgr_or_gray(record: Record) -> np.ndarray:
    image = record.image()
    if record.pixel_format == "BayerRG8":
        return cv2.cvtColor(image, cv2.COLOR_BayerBG2BGR)  # OpenCV names RGGB sensors "BayerBG"
    if record.pixel_format == "RGB8":
        return cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if record.pixel_format == "Mono8":
        return image
    raise ExportError(f"camera {record.camera}: exporting {record.pixel_format} frames is not yet available (8-bit formats only)")


def _row(record: Record) -> dict:
    return {
        "trigger_index": record.trigger_index,
        "kind": record.kind.value,
        "device_frame_id": "" if record.device_frame_id is None else record.device_frame_id,
        "device_timestamp_ns": "" if record.device_timestamp_ns is None else record.device_timestamp_ns,
        "host_receive_ns": "" if record.host_receive_ns is None else record.host_receive_ns,
        "status": record.status or "",
    }


def trigger_range(readers: Sequence[CameraReader]) -> range:
    held = [r.trigger_indices() for r in readers]
    held = [h for h in held if h.size]
    if not held:
        return range(0)
    return range(int(min(h[0] for h in held)), int(max(h[-1] for h in held)) + 1)


def _check_ffmpeg() -> str:
    path = shutil.which("ffmpeg")
    if path is None:
        raise ExportError("video export needs ffmpeg, which is not installed (Debian: apt-get install ffmpeg); "
                          "--format images needs nothing else")
    return path


def _export_images(reader: CameraReader, triggers: range, out: pathlib.Path, tick: Callable[[], None]) -> None:
    folder = out / reader.camera
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "frames.csv", "w", newline="", encoding="utf-8") as handle:
        table = csv.DictWriter(handle, ["trigger_index", "kind", "device_frame_id", "device_timestamp_ns",
                                        "host_receive_ns", "status", "file"])
        table.writeheader()
        for k in triggers:
            record = reader.read(k)
            row = _row(record)
            row["file"] = ""
            if record.kind is RecordKind.FRAME:
                name = f"{k:08d}.png"
                if not cv2.imwrite(str(folder / name), to_bgr_or_gray(record), [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                    raise ExportError(f"{folder / name}: could not be written")
                row["file"] = name
            table.writerow(row)
            tick()


def _export_video(reader: CameraReader, triggers: range, out: pathlib.Path, fps: float, tick: Callable[[], None]) -> None:
    ffmpeg = _check_ffmpeg()
    out.mkdir(parents=True, exist_ok=True)
    first = next((reader.read(k) for k in triggers if reader.read(k, payload=False).kind is RecordKind.FRAME), None)
    if first is None:
        raise ExportError(f"camera {reader.camera}: no frame to export")
    sample = to_bgr_or_gray(first)
    height, width = sample.shape[:2]
    pix = "gray" if sample.ndim == 2 else "bgr24"
    video = out / f"{reader.camera}{VIDEO_SUFFIX}"
    command = [ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", pix, "-s", f"{width}x{height}",
               "-r", str(fps), "-i", "-", "-c:v", "libx264", "-crf", "17", "-preset", "veryfast",
               "-pix_fmt", "yuv420p", str(video)]
    blank = np.zeros_like(sample)
    process = subprocess.Popen(command, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        with open(out / f"{reader.camera}.frames.csv", "w", newline="", encoding="utf-8") as handle:
            table = csv.DictWriter(handle, ["trigger_index", "kind", "device_frame_id", "device_timestamp_ns",
                                            "host_receive_ns", "status", "video_frame"])
            table.writeheader()
            for n, k in enumerate(triggers):
                record = reader.read(k)
                image = to_bgr_or_gray(record) if record.kind is RecordKind.FRAME else blank
                if image.shape != blank.shape:
                    raise ExportError(f"camera {reader.camera}: trigger index {k} changes the frame size")
                process.stdin.write(np.ascontiguousarray(image).tobytes())
                table.writerow({**_row(record), "video_frame": n})
                tick()
        process.stdin.close()
        error = process.stderr.read().decode(errors="replace").strip()
        if process.wait() != 0:
            raise ExportError(f"ffmpeg failed writing {video}: {error.splitlines()[-1] if error else 'no message'}")
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        process.stderr.close()


def export_session(session: pathlib.Path, out: pathlib.Path, *, format: str, cameras: Sequence[str] | None = None,
                   fps: float = 30.0, progress: Callable[[int], None] | None = None) -> dict[str, int]:
    """Export; returns trigger indices written per camera. Raises ExportError / ValueError."""
    if format not in FORMATS:
        raise ExportError(f"export format must be one of {', '.join(FORMATS)}, got {format!r}")
    if format == "video":
        _check_ffmpeg()
    if not fps > 0:
        raise ExportError(f"fps must be > 0, got {fps!r}")
    out = pathlib.Path(out)
    with SessionReader(session, cameras) as readers:
        triggers = trigger_range(list(readers.cameras.values()))
        tick = (lambda: progress(1)) if progress else (lambda: None)
        for reader in readers.cameras.values():
            if format == "images":
                _export_images(reader, triggers, out, tick)
            else:
                _export_video(reader, triggers, out, fps, tick)
        return {name: len(triggers) for name in readers.cameras}
