"""Calibration reports: per-camera RMS and coverage as text, and the rig drawn from above
and from the side (PNG, drawn with OpenCV: matplotlib is not a dependency)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from inference.geometry import Camera
from inference.geometry.studio_rig import interior_bounds

PANEL_PX = 560
MARGIN_PX = 40
VIEW_LINE_M = 0.3  # length of the drawn viewing direction
GREEN, RED, GREY, BLACK = (40, 150, 40), (30, 30, 210), (150, 150, 150), (0, 0, 0)


@dataclass(frozen=True)
class RigReportRow:
    name: str
    views: int
    rms_px: float
    neighbours: int  # cameras sharing at least ``min_shared`` views with it
    passed: bool
    note: str = ""


def rig_report_rows(
    names: Sequence[str],
    views: np.ndarray,
    rms_px: np.ndarray,
    shared: np.ndarray,
    *,
    max_rms_px: float,
    min_shared: int = 3,
) -> list[RigReportRow]:
    """One row per camera: PASS when its RMS is within ``max_rms_px`` and it has a neighbour."""
    rows = []
    off_diagonal = shared.copy()
    np.fill_diagonal(off_diagonal, 0)
    for i, name in enumerate(names):
        neighbours = int(np.sum(off_diagonal[i] >= min_shared))
        notes = []
        if not rms_px[i] <= max_rms_px:
            notes.append(f"rms {rms_px[i]:.2f} px > {max_rms_px:g} px")
        if neighbours == 0:
            notes.append(f"no camera shares {min_shared}+ board views with it")
        rows.append(
            RigReportRow(
                name, int(views[i]), float(rms_px[i]), neighbours, not notes, "; ".join(notes)
            )
        )
    return rows


def format_rig_report(
    rows: Sequence[RigReportRow], shared: np.ndarray, names: Sequence[str]
) -> str:
    """The text report: a table of cameras and the weakest camera pairs."""
    width = max(6, *(len(r.name) for r in rows))
    lines = [f"{'camera':<{width}}  views  rms_px  neighbours  verdict", "-" * (width + 36)]
    for r in rows:
        verdict = "PASS" if r.passed else f"FAIL ({r.note})"
        lines.append(
            f"{r.name:<{width}}  {r.views:5d}  {r.rms_px:6.3f}  {r.neighbours:10d}  {verdict}"
        )
    off = shared.copy().astype(float)
    np.fill_diagonal(off, np.nan)
    pairs = int(np.sum(np.triu(shared, 1) > 0))
    total = len(names) * (len(names) - 1) // 2
    lines.append(f"camera pairs with a shared board view: {pairs} of {total}")
    best = [int(np.nanmax(off[i])) if len(names) > 1 else 0 for i in range(len(names))]
    order = np.argsort(best)[:3]
    lines.append(
        "fewest views shared with the best neighbour: "
        + ", ".join(f"{names[i]} ({best[i]})" for i in order)
    )
    failed = sum(not r.passed for r in rows)
    lines.append(f"overall: {'PASS' if failed == 0 else f'FAIL ({failed} camera(s))'}")
    return "\n".join(lines)


def _panel(
    cameras: Sequence[Camera], failed: set[str], axes: tuple[int, int], title: str
) -> np.ndarray:
    """One projection of the rig onto world axes ``axes`` (0 = x, 1 = y, 2 = z)."""
    lo, hi = interior_bounds()
    centres = np.stack([c.center for c in cameras])
    span_lo = np.minimum(lo, centres.min(axis=0)) - 0.2
    span_hi = np.maximum(hi, centres.max(axis=0)) + 0.2
    a, b = axes
    size = PANEL_PX - 2 * MARGIN_PX
    scale = size / max(span_hi[a] - span_lo[a], span_hi[b] - span_lo[b])

    def px(p: np.ndarray) -> tuple[int, int]:
        return (
            round(MARGIN_PX + (p[a] - span_lo[a]) * scale),
            round(PANEL_PX - MARGIN_PX - (p[b] - span_lo[b]) * scale),
        )

    image = np.full((PANEL_PX, PANEL_PX, 3), 255, dtype=np.uint8)
    corner_lo, corner_hi = np.array(lo), np.array(hi)
    cv2.rectangle(image, px(corner_lo), px(corner_hi), GREY, 2)
    cv2.putText(image, title, (MARGIN_PX, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, BLACK, 1, cv2.LINE_AA)
    for c, centre in zip(cameras, centres, strict=True):
        colour = RED if c.name in failed else GREEN
        tip = centre + c.rotation[2] * VIEW_LINE_M
        cv2.line(image, px(centre), px(tip), colour, 1, cv2.LINE_AA)
        cv2.circle(image, px(centre), 4, colour, -1, cv2.LINE_AA)
        if c.name in failed:
            cv2.putText(
                image,
                c.name,
                (px(centre)[0] + 5, px(centre)[1] - 5),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                RED,
                1,
                cv2.LINE_AA,
            )
    return image


def rig_picture(cameras: Sequence[Camera], failed: Sequence[str] = ()) -> np.ndarray:
    """(H, W, 3) BGR picture: the rig seen from above (x-y) and from the side (x-z), the
    enclosure drawn in grey, cameras green (PASS) or red and named (FAIL)."""
    bad = set(failed)
    top = _panel(cameras, bad, (0, 1), "from above (x right, y up)")
    side = _panel(cameras, bad, (0, 2), "from the side (x right, z up)")
    return np.hstack([top, side])


def save_rig_picture(
    path: str | os.PathLike[str], cameras: Sequence[Camera], failed: Sequence[str] = ()
) -> None:
    if not cv2.imwrite(os.fspath(path), rig_picture(cameras, failed)):
        raise ValueError(
            f"{os.fspath(path)}: cannot write the picture (a .png path in a writable folder?)"
        )
