"""The session report as a picture: per camera, frame intervals over the session and its gaps.

One row per camera (rig order): a grey band, the camera's largest frame interval per
second of the session as a line (scaled to 0..4 pulse periods; a red dot where it passes
1.5 periods), and every gap as a red bar over its trigger indices (orange for a host's
down time). Drawn with OpenCV (a runtime dependency), so no plotting library is needed.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np

ROW_PX, LEFT_PX, RIGHT_PX, TOP_PX, BOTTOM_PX = 26, 110, 20, 40, 34
WIDTH_PX = 1200
FONT = cv2.FONT_HERSHEY_SIMPLEX
RED, ORANGE, GREY, DARK, LINE = (
    (40, 40, 220),
    (0, 140, 255),
    (235, 235, 235),
    (60, 60, 60),
    (160, 90, 20),
)


def render_report(report: Mapping[str, Any]) -> np.ndarray:
    """An H×W×3 uint8 BGR image of ``report`` (the ``report.json`` of a session)."""
    cameras = list(report.get("cameras", {}))
    rate = float(report.get("rate_hz") or 30.0)
    total = int(
        report.get("pulses_emitted")
        or max((c.get("expected", 0) for c in report["cameras"].values()), default=0)
        or 1
    )
    height = TOP_PX + BOTTOM_PX + ROW_PX * max(1, len(cameras))
    img = np.full((height, WIDTH_PX, 3), 255, np.uint8)
    plot_w = WIDTH_PX - LEFT_PX - RIGHT_PX
    x_of = lambda k: int(LEFT_PX + plot_w * min(max(k, 0), total) / total)  # noqa: E731 - the one scale
    title = (f"session {report.get('session', '?')}  {report.get('state', '?')}  "
             f"{report.get('frames_received', 0)}/{report.get('frames_expected', 0)} frames  {report.get('gaps', 0)} gaps")  # fmt: skip
    cv2.putText(img, title, (10, 24), FONT, 0.55, DARK, 1, cv2.LINE_AA)
    intervals = report.get("intervals", {}).get("max_interval_ms", {})
    bin_pulses = max(1, round(rate * float(report.get("intervals", {}).get("bin_s", 1.0))))
    period_ms = 1e3 / rate
    gaps_by_camera: dict[str, list[tuple[int, int, tuple[int, int, int]]]] = {}
    for host in report.get("host_gaps", {}).values():
        for g in host:
            gaps_by_camera.setdefault(g["camera"], []).append(
                (g["first_index"], g["last_index"], RED)
            )
    for g in report.get("down_gaps", []):
        gaps_by_camera.setdefault(g["camera"], []).append(
            (g["first_index"], g["last_index"], ORANGE)
        )
    for row, name in enumerate(cameras):
        y0 = TOP_PX + row * ROW_PX
        cv2.rectangle(img, (LEFT_PX, y0 + 3), (LEFT_PX + plot_w, y0 + ROW_PX - 3), GREY, -1)
        cv2.putText(img, name, (8, y0 + ROW_PX - 9), FONT, 0.45, DARK, 1, cv2.LINE_AA)
        points = []
        for b, ms in intervals.get(name, []):
            y = y0 + ROW_PX - 3 - int((ROW_PX - 6) * min(ms / (4 * period_ms), 1.0))
            points.append((x_of(b * bin_pulses + bin_pulses // 2), y))
            if ms > 1.5 * period_ms:
                cv2.circle(img, points[-1], 3, RED, -1)
        if len(points) > 1:
            cv2.polylines(img, [np.array(points, np.int32)], False, LINE, 1, cv2.LINE_AA)
        for first, last, colour in gaps_by_camera.get(name, []):
            cv2.rectangle(
                img,
                (x_of(first), y0 + 3),
                (max(x_of(last + 1), x_of(first) + 2), y0 + ROW_PX - 3),
                colour,
                -1,
            )
    axis_y = height - BOTTOM_PX + 14
    for i in range(6):
        k = total * i // 5
        cv2.putText(img, f"{k}", (x_of(k) - 10, axis_y), FONT, 0.4, DARK, 1, cv2.LINE_AA)
    cv2.putText(img, "trigger index (line: largest frame interval per second, 0-4 periods; red: gaps; orange: host down)",
                (LEFT_PX, axis_y + 16), FONT, 0.4, DARK, 1, cv2.LINE_AA)  # fmt: skip
    return img


def write_report_png(report: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    ok, data = cv2.imencode(".png", render_report(report))
    if not ok:
        raise OSError(f"{path}: OpenCV could not encode the plot")
    with open(path, "wb") as f:
        f.write(data.tobytes())
