"""Overlay PNGs of flagged annotations on their task crops (cv2).

Green: an annotation that passed; red circle: a flagged one, joined by a line to the
blue cross where the other views put the landmark (the leave-one-out reprojection).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from inference.dataset.annotations import Annotations
from inference.dataset.proposals import TaskImage
from inference.dataset.verification import Verification
from inference.geometry.skeleton import MACAQUE


def write_overlays(directory: Path, task_dir: Path, task: list[TaskImage],
                   annotations: Annotations, verification: Verification) -> int:  # fmt: skip
    """One PNG per task image with a flagged annotation; returns how many were written."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    by_key = {(im.frame, im.camera): im for im in task}
    written = 0
    for i in np.flatnonzero(verification.flagged.any(axis=1)):
        image = by_key.get((int(annotations.frames[i]), annotations.cameras[i]))
        if image is None:
            continue
        crop = cv2.imread(str(Path(task_dir) / image.file), cv2.IMREAD_COLOR)
        if crop is None:
            raise ValueError(f"{Path(task_dir) / image.file}: cannot read the task crop")
        at = image.crop.to_crop(annotations.points[i], image.size)
        back = image.crop.to_crop(verification.reprojected[i], image.size)
        for j in range(MACAQUE.n_landmarks):
            if not np.all(np.isfinite(at[j])):
                continue
            p = tuple(int(np.rint(v)) for v in at[j])
            if verification.flagged[i, j]:
                cv2.circle(crop, p, 6, (0, 0, 255), 2)
                if np.all(np.isfinite(back[j])):
                    q = tuple(int(np.rint(v)) for v in back[j])
                    cv2.line(crop, p, q, (0, 0, 255), 1)
                    cv2.drawMarker(crop, q, (255, 0, 0), cv2.MARKER_CROSS, 10, 2)
                cv2.putText(
                    crop,
                    MACAQUE.landmarks[j],
                    (p[0] + 7, p[1]),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.4,
                    (0, 0, 255),
                    1,
                )
            else:
                cv2.circle(crop, p, 3, (0, 200, 0), -1)
        name = f"{int(annotations.frames[i]):06d}_{annotations.cameras[i]}.png"
        if not cv2.imwrite(str(directory / name), crop):
            raise OSError(f"could not write {directory / name}")
        written += 1
    return written
