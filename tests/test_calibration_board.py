"""Board SPEC strings, detection on rendered boards, and the exactness of the renderer."""

from __future__ import annotations

import numpy as np
import pytest

from inference.calibration import BoardKind, parse_board
from inference.calibration.synthetic import _rays, intrinsic_views, project_board, render_board
from inference.geometry import studio_rig


def test_parse_checkerboard_and_charuco() -> None:
    board = parse_board("checkerboard:4x7:0.06")
    assert (board.kind, board.cols, board.rows, board.square_m) == (
        BoardKind.CHECKERBOARD,
        4,
        7,
        0.06,
    )
    assert board.object_points.shape == (28, 3)
    assert np.allclose(board.object_points[5], [0.06, 0.06, 0.0])  # row-major, x along columns
    charuco = parse_board("charuco:5x7:0.04:0.03:dict_4x4_50")
    assert (charuco.kind, charuco.inner_corners, charuco.dictionary) == (
        BoardKind.CHARUCO,
        (4, 6),
        "DICT_4X4_50",
    )
    assert charuco.object_points.shape == (24, 3)
    assert parse_board(charuco.spec) == charuco


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (
            "chessboard:4x7:0.06",
            r"^board spec 'chessboard:4x7:0.06': unknown board kind 'chessboard' \(expected 'checkerboard', 'charuco'\)",
        ),
        ("checkerboard:4x7", r"^board spec 'checkerboard:4x7': checkerboard takes 3 fields, got 2"),
        (
            "checkerboard:4by7:0.06",
            r"^board spec 'checkerboard:4by7:0.06': size must be COLSxROWS such as 4x7, got '4by7'$",
        ),
        (
            "checkerboard:4x7:60",
            r"^board spec 'checkerboard:4x7:60': square size 60 m is over 1 m; sizes are metres \(60 mm is 0.06\)$",
        ),
        (
            "checkerboard:4x7:-0.06",
            r"^board spec 'checkerboard:4x7:-0.06': square size must be > 0 metres, got '-0.06'$",
        ),
        (
            "checkerboard:4x7:abc",
            r"^board spec 'checkerboard:4x7:abc': square size must be a number of metres, got 'abc'$",
        ),
        (
            "checkerboard:5x5:0.06",
            r"^board spec 'checkerboard:5x5:0.06': a square 5x5 checkerboard has no orientation",
        ),
        ("checkerboard:1x7:0.06", r"at least 2x2 inner corners, got 1x7$"),
        (
            "charuco:5x7:0.04:0.03",
            r"^board spec 'charuco:5x7:0.04:0.03': charuco takes 5 fields, got 4",
        ),
        (
            "charuco:5x7:0.04:0.05:DICT_4X4_50",
            r"marker size 0.05 must be smaller than the square size 0.04$",
        ),
        (
            "charuco:5x7:0.04:0.03:DICT_9X9_50",
            r"unknown ArUco dictionary 'DICT_9X9_50' \(expected one of DICT_4X4_100, ",
        ),
        (
            "charuco:12x12:0.04:0.03:DICT_4X4_50",
            r"a 12x12 ChArUco board needs 72 markers, DICT_4X4_50 has 50$",
        ),
    ],
)
def test_bad_board_specs_name_the_part(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_board(spec)


def _detection_error(camera, board, pose, rng) -> tuple[int, float]:
    found = board.detect(render_board(camera, board, pose, rng=rng))
    assert found is not None
    truth = project_board(camera, board, pose)
    assert set(found.ids) <= set(truth.ids)
    exact = truth.corners[np.searchsorted(truth.ids, found.ids)]
    return found.ids.size, float(np.max(np.linalg.norm(found.corners - exact, axis=1)))


@pytest.mark.parametrize(
    "spec",
    ["checkerboard:9x6:0.05", "checkerboard:6x9:0.05", "charuco:7x10:0.06:0.045:DICT_5X5_100"],
)
@pytest.mark.parametrize("fisheye", [False, True])
def test_rendered_boards_are_found_where_the_lens_model_puts_them(spec: str, fisheye: bool) -> None:
    """Corners found in a rendered image sit within a pixel of their projection, with ids
    in the board's order: the renderer is exact and a 6x9 spec finds a 9x6 board."""
    camera = studio_rig(4, fisheye=fisheye)[0]
    board = parse_board(spec)
    rng = np.random.default_rng(3)
    pose = intrinsic_views(camera, board, 1, rng)[0]
    count, worst = _detection_error(camera, board, pose, rng)
    assert count >= board.object_points.shape[0] * 0.8
    assert worst < 1.0


def test_board_not_in_the_image_is_none() -> None:
    board = parse_board("checkerboard:4x7:0.06")
    assert board.detect(np.full((200, 300), 128, np.uint8)) is None
    with pytest.raises(ValueError, match=r"^images must be 8-bit, got uint16$"):
        board.detect(np.zeros((20, 30), np.uint16))


@pytest.mark.parametrize("fisheye", [False, True])
def test_interpolated_rays_match_the_lens_model_off_the_grid(fisheye: bool) -> None:
    camera = studio_rig(2, fisheye=fisheye)[0]
    offsets = (np.arange(3) + 0.5) / 3 - 0.5
    worst = 0.0
    for x0, y0 in [(0, 0), (1270, 1014), (0, 1014), (1270, 0), (637, 509), (301, 777)]:
        rays = _rays(camera, 3, (x0, y0, x0 + 10, y0 + 10))
        us = (np.arange(x0, x0 + 10)[:, None] + offsets).ravel()
        vs = (np.arange(y0, y0 + 10)[:, None] + offsets).ravel()
        pixels = np.stack(np.meshgrid(us, vs), axis=-1)
        back = camera.distort(rays[..., :2] / rays[..., 2:])  # where each ray lands in the image
        worst = max(worst, float(np.max(np.linalg.norm(back - pixels, axis=-1))))
    assert worst < 0.01  # pixels (0.004 at worst, in the fisheye image corners)
