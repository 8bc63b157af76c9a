"""Calibration boards: the SPEC an operator types, the board's 3D corners, and detection.

SPEC strings (``oms calibrate --board SPEC``)::

    checkerboard:COLSxROWS:SQUARE_M              e.g. checkerboard:4x7:0.06
    charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT     e.g. charuco:5x7:0.04:0.03:DICT_4X4_50

A checkerboard is counted in *inner corners* (4x7 and 7x4 name the same board: the
detector tries both ways round); a ChArUco board in *squares*, as OpenCV and anipose
count it (a 5x7 board has 4x6 = 24 inner corners). Sizes are metres. Board coordinates:
``x`` along the columns, ``y`` along the rows, ``z`` into the board (OpenCV's), so a
calibration made from them is metric.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass, field

import cv2
import numpy as np

# Sub-pixel refinement window of checkerboard corners (half size, pixels), and the
# termination criteria OpenCV's own samples use.
SUBPIX_WINDOW = (5, 5)
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
# Fewest ChArUco corners that still pin down a board pose (OpenCV needs > 3 for PnP).
MIN_CHARUCO_CORNERS = 6
# Detection works on images whose long side is at most this (large photographs are
# searched on a reduced copy, then refined at full resolution).
DETECTION_MAX_SIDE_PX = 1400


class BoardKind(enum.Enum):
    CHECKERBOARD = "checkerboard"
    CHARUCO = "charuco"


SPEC_FORMS = (
    "checkerboard:COLSxROWS:SQUARE_M (inner corners, e.g. checkerboard:4x7:0.06) or "
    "charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT (squares, e.g. charuco:5x7:0.04:0.03:DICT_4X4_50)"
)


def aruco_dictionary_names() -> list[str]:
    """The predefined ArUco dictionaries this OpenCV knows (``DICT_4X4_50`` ...)."""
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and n == n.upper())


@dataclass(frozen=True)
class Detection:
    """The board corners found in one image: ``ids`` (N,) into ``Board.object_points``,
    ``corners`` (N, 2) distorted pixels."""

    ids: np.ndarray
    corners: np.ndarray


@dataclass(frozen=True)
class Board:
    """A calibration board. ``cols``/``rows`` are inner corners (checkerboard) or squares (ChArUco)."""

    kind: BoardKind
    cols: int
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = ""
    _charuco: object = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind is BoardKind.CHARUCO:
            d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
            board = cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)
            object.__setattr__(self, "_charuco", board)

    @property
    def spec(self) -> str:
        if self.kind is BoardKind.CHECKERBOARD:
            return f"checkerboard:{self.cols}x{self.rows}:{self.square_m:g}"
        return (
            f"charuco:{self.cols}x{self.rows}:{self.square_m:g}:{self.marker_m:g}:{self.dictionary}"
        )

    @property
    def inner_corners(self) -> tuple[int, int]:
        """(columns, rows) of inner corners."""
        if self.kind is BoardKind.CHECKERBOARD:
            return self.cols, self.rows
        return self.cols - 1, self.rows - 1

    @property
    def object_points(self) -> np.ndarray:
        """(N, 3) every inner corner in board coordinates (metres), in id order."""
        if self.kind is BoardKind.CHARUCO:
            return np.asarray(self._charuco.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        cols, rows = self.inner_corners
        jj, ii = np.mgrid[0:rows, 0:cols]
        xy = np.stack([ii.ravel(), jj.ravel()], axis=-1) * self.square_m
        return np.hstack([xy, np.zeros((xy.shape[0], 1))])

    @property
    def outline_m(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the printed pattern in board coordinates (without margin)."""
        if self.kind is BoardKind.CHARUCO:
            return 0.0, 0.0, self.cols * self.square_m, self.rows * self.square_m
        s = self.square_m
        return -s, -s, self.cols * s, self.rows * s

    # -- detection ------------------------------------------------------------------------

    def detect(self, image: np.ndarray) -> Detection | None:
        """The board's corners in ``image`` (grey or BGR), or ``None`` where it is not found."""
        grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if grey.dtype != np.uint8:
            raise ValueError(f"images must be 8-bit, got {grey.dtype}")
        if self.kind is BoardKind.CHARUCO:
            return self._detect_charuco(grey)
        return self._detect_checkerboard(grey)

    def _detect_checkerboard(self, grey: np.ndarray) -> Detection | None:
        scale = min(1.0, DETECTION_MAX_SIDE_PX / max(grey.shape))
        small = (
            cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            if scale < 1
            else grey
        )
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
        found = self._find_either_way(lambda p: cv2.findChessboardCorners(small, p, flags=flags))
        if found is None:
            # The sector-based detector finds boards the classic one misses (blur, glare).
            found = self._find_either_way(
                lambda p: cv2.findChessboardCornersSB(small, p, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
            )
        if found is None:
            return None
        corners, transposed = found
        corners = corners.reshape(-1, 1, 2).astype(np.float32) / np.float32(scale)
        window = tuple(max(2, round(w / scale)) for w in SUBPIX_WINDOW)
        cv2.cornerSubPix(grey, corners, window, (-1, -1), SUBPIX_CRITERIA)
        corners = corners.reshape(-1, 2).astype(np.float64)
        if transposed:  # found as rows x cols: reorder into this board's id order
            corners = corners.reshape(self.cols, self.rows, 2).transpose(1, 0, 2).reshape(-1, 2)
        return Detection(np.arange(corners.shape[0]), corners)

    def _find_either_way(self, find) -> tuple[np.ndarray, bool] | None:
        """(corners, transposed) from ``find(pattern)`` tried as cols x rows, then rows x cols."""
        for pattern, transposed in (
            ((self.cols, self.rows), False),
            ((self.rows, self.cols), True),
        ):
            ok, corners = find(pattern)
            if ok:
                return corners, transposed
        return None

    def _detect_charuco(self, grey: np.ndarray) -> Detection | None:
        detector = cv2.aruco.CharucoDetector(self._charuco)
        corners, ids, _, _ = detector.detectBoard(grey)
        if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
            return None
        return Detection(ids.reshape(-1).astype(np.intp), corners.reshape(-1, 2).astype(np.float64))

    # -- the printed pattern ----------------------------------------------------------------

    def texture(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Grey level (uint8) of the printed board at board coordinates ``x``, ``y`` (metres),
        with a white margin of one square around the pattern; NaN outside the margin -> -1."""
        x0, y0, x1, y1 = self.outline_m
        s = self.square_m
        inside = (x >= x0 - s) & (x <= x1 + s) & (y >= y0 - s) & (y <= y1 + s)
        out = np.full(x.shape, -1, dtype=np.int16)
        out[inside] = 255
        if self.kind is BoardKind.CHECKERBOARD:
            on = inside & (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
            cell = (np.floor((x[on] - x0) / s) + np.floor((y[on] - y0) / s)).astype(np.int64)
            out[on] = np.where(cell % 2 == 0, 0, 255)
            return out
        image = self._charuco_image()
        px_per_m = image.shape[1] / (x1 - x0)
        on = inside & (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        col = np.clip(((x[on] - x0) * px_per_m).astype(np.int64), 0, image.shape[1] - 1)
        row = np.clip(((y[on] - y0) * px_per_m).astype(np.int64), 0, image.shape[0] - 1)
        out[on] = image[row, col]
        return out

    def _charuco_image(self) -> np.ndarray:
        cached = getattr(self, "_charuco_png", None)
        if cached is None:
            px = 120  # pixels a square: markers stay crisp when rendered close up
            cached = self._charuco.generateImage((self.cols * px, self.rows * px), marginSize=0)
            object.__setattr__(self, "_charuco_png", cached)
        return cached


_DIMS = re.compile(r"^(\d+)[xX](\d+)$")


def _positive_metres(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(
            f"board spec {spec!r}: {what} must be a number of metres, got {text!r}"
        ) from None
    if not (value > 0 and np.isfinite(value)):
        raise ValueError(f"board spec {spec!r}: {what} must be > 0 metres, got {text!r}")
    if value > 1.0:
        raise ValueError(
            f"board spec {spec!r}: {what} {text} m is over 1 m; sizes are metres (60 mm is 0.06)"
        )
    return value


def parse_board(spec: str) -> Board:
    """The :class:`Board` a SPEC string names; ``ValueError`` naming the part that is wrong."""
    parts = spec.split(":")
    kinds = ", ".join(repr(k.value) for k in BoardKind)
    try:
        kind = BoardKind(parts[0].strip().lower())
    except ValueError:
        raise ValueError(
            f"board spec {spec!r}: unknown board kind {parts[0]!r} (expected {kinds}); forms: {SPEC_FORMS}"
        ) from None
    expected_parts = 3 if kind is BoardKind.CHECKERBOARD else 5
    if len(parts) != expected_parts:
        raise ValueError(
            f"board spec {spec!r}: {kind.value} takes {expected_parts} fields, got {len(parts)}; forms: {SPEC_FORMS}"
        )
    match = _DIMS.match(parts[1].strip())
    if not match:
        raise ValueError(
            f"board spec {spec!r}: size must be COLSxROWS such as 4x7, got {parts[1]!r}"
        )
    cols, rows = int(match.group(1)), int(match.group(2))
    square = _positive_metres(parts[2], "square size", spec)
    if kind is BoardKind.CHECKERBOARD:
        if min(cols, rows) < 2:
            raise ValueError(
                f"board spec {spec!r}: a checkerboard needs at least 2x2 inner corners, got {cols}x{rows}"
            )
        if cols == rows:
            raise ValueError(
                f"board spec {spec!r}: a square {cols}x{rows} checkerboard has no orientation; "
                "use one with different column and row counts"
            )
        return Board(kind, cols, rows, square)
    if min(cols, rows) < 3:
        raise ValueError(
            f"board spec {spec!r}: a ChArUco board needs at least 3x3 squares, got {cols}x{rows}"
        )
    marker = _positive_metres(parts[3], "marker size", spec)
    if marker >= square:
        raise ValueError(
            f"board spec {spec!r}: marker size {parts[3]} must be smaller than the square size {parts[2]}"
        )
    dictionary = parts[4].strip().upper()
    known = aruco_dictionary_names()
    if dictionary not in known:
        raise ValueError(
            f"board spec {spec!r}: unknown ArUco dictionary {parts[4]!r} (expected one of {', '.join(known)})"
        )
    markers_needed = (cols * rows) // 2
    capacity = (
        int(dictionary.rsplit("_", 1)[1])
        if dictionary.rsplit("_", 1)[1].isdigit()
        else markers_needed
    )
    if capacity < markers_needed:
        raise ValueError(
            f"board spec {spec!r}: a {cols}x{rows} ChArUco board needs {markers_needed} markers, "
            f"{dictionary} has {capacity}"
        )
    return Board(kind, cols, rows, square, marker, dictionary)
