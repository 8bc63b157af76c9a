"""Calibration TOML files: round trips, file order, foreign layouts and every bad input."""

from __future__ import annotations

import datetime
import pathlib
import re
import textwrap
import zlib

import numpy as np
import pytest

from inference.geometry import Camera, Rig, studio_rig
from inference.geometry.calibration_file import (
    load_calibration,
    load_calibration_with_metadata,
    save_calibration,
)


def _camera(
    name: str,
    *,
    distortion: tuple[float, ...] = (-0.11, 0.04, 0.001, -0.002),
    fisheye: bool = False,
) -> Camera:
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    return Camera(
        name=name,
        size=(1280, 1024),
        matrix=[[787.123456789, 0.25, 640.5], [0.0, 786.987654321, 511.75], [0.0, 0.0, 1.0]],
        distortion=distortion,
        rvec=rng.normal(size=3),
        tvec=rng.normal(size=3) * 2.0,
        fisheye=fisheye,
    )


def _assert_same(a: Camera, b: Camera) -> None:
    assert a.name == b.name and a.size == b.size and a.fisheye == b.fisheye
    for field in ("matrix", "distortion", "rvec", "tvec"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


@pytest.mark.parametrize(
    ("distortion", "fisheye"),
    [
        ((-0.11, 0.04, 0.001, -0.002), False),
        ((-0.11, 0.04, 0.001, -0.002, 1e-5), False),
        ((0.05, -0.01, 0.002, -0.0005), True),
    ],
    ids=["pinhole-4", "pinhole-5", "fisheye"],
)
def test_round_trip_is_exact(
    tmp_path: pathlib.Path, distortion: tuple[float, ...], fisheye: bool
) -> None:
    cams = [_camera(f"cam_{i}", distortion=distortion, fisheye=fisheye) for i in range(1, 4)]
    path = tmp_path / "calib.toml"
    save_calibration(cams, path)
    loaded = load_calibration(path)
    assert len(loaded) == 3
    for a, b in zip(cams, loaded, strict=True):
        _assert_same(a, b)


def test_round_trip_of_extreme_floats(tmp_path: pathlib.Path) -> None:
    cam = Camera(
        "c",
        (640, 480),
        [[1e-300 + 500.0, 0, 320], [0, 5e2, 240], [0, 0, 1]],
        [1e-17, -3.3e-12, 0.0, -0.0],
        [1e-16, 0.0, 2.5],
        [1e20, -1e-20, 0.1 + 0.2],
    )
    save_calibration([cam], tmp_path / "c.toml")
    _assert_same(cam, load_calibration(tmp_path / "c.toml")[0])


def test_metadata_round_trips_and_is_not_a_camera(tmp_path: pathlib.Path) -> None:
    metadata = {
        "adjusted": False,
        "error": 0.123456789012345,
        "tool": 'oms "calibrate"\n',
        "n_frames": 1200,
        "board": {"rows": 7, "square_m": 0.025},
        "when": datetime.datetime(2026, 12, 13, 12, 0, 0, tzinfo=datetime.UTC),
        "views": ["cam_1", "cam_2"],
        "odd key": [[1, 2], [3.5]],
    }
    path = tmp_path / "calib.toml"
    save_calibration([_camera("cam_1"), _camera("cam_2")], path, metadata=metadata)
    cams, loaded_metadata = load_calibration_with_metadata(path)
    assert [c.name for c in cams] == ["cam_1", "cam_2"]
    assert loaded_metadata == metadata
    assert load_calibration_with_metadata(tmp_path / "calib.toml")[1]["board"]["rows"] == 7


def test_unwritable_metadata_names_the_key(tmp_path: pathlib.Path) -> None:
    with pytest.raises(
        ValueError, match=r"^metadata key 'errors': cannot write a value of type ndarray to TOML$"
    ):
        save_calibration([_camera("a")], tmp_path / "c.toml", metadata={"errors": np.zeros(3)})
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_file_order_is_kept_never_sorted_as_text(tmp_path: pathlib.Path) -> None:
    names = ["cam_2", "cam_10", "cam_1", "cam_11", "zeta", "alpha"]
    path = tmp_path / "calib.toml"
    save_calibration([_camera(n) for n in names], path)
    assert [c.name for c in load_calibration(path)] == names
    assert Rig.load(path).names == names


def test_studio_rig_round_trips_through_rig_save_and_load(tmp_path: pathlib.Path) -> None:
    rig = studio_rig(62)
    rig.save(tmp_path / "studio.toml")
    loaded = Rig.load(tmp_path / "studio.toml")
    assert loaded.names == [f"cam_{i}" for i in range(1, 63)]
    np.testing.assert_array_equal(loaded.extrinsics, rig.extrinsics)


def test_names_needing_quotes_round_trip(tmp_path: pathlib.Path) -> None:
    names = ["cam 1", "cam.2", 'q"uote', "ünï"]
    save_calibration([_camera(n) for n in names], tmp_path / "c.toml")
    assert [c.name for c in load_calibration(tmp_path / "c.toml")] == names


def test_pose2sim_calibration_loads_as_it_is(shared_data: pathlib.Path) -> None:
    cams, metadata = load_calibration_with_metadata(shared_data / "pose2sim_demo_calib_scene.toml")
    assert [c.name for c in cams] == [
        "int_cam01_img",
        "int_cam02_img",
        "int_cam03_img",
        "int_cam04_img",
    ]
    assert metadata == {"adjusted": False, "error": 0.0}
    first = cams[0]
    assert first.size == (1088, 1920) and not first.fisheye
    np.testing.assert_array_equal(
        first.matrix,
        [
            [1671.5012042021037, 0.0, 564.6403499852015],
            [0.0, 1671.3866928599075, 933.0074897877159],
            [0.0, 0.0, 1.0],
        ],
    )
    np.testing.assert_array_equal(
        first.distortion,
        [-0.05310342256182765, 0.1510044676505964, -0.00011989435671705446, 0.0006503403122568441],
    )
    np.testing.assert_array_equal(
        first.rvec, [1.678784562972848, 1.031972654261743, -0.3910235872501538]
    )
    np.testing.assert_array_equal(
        first.tvec, [0.2609476905995074, 0.9641586618892432, 2.932963441842366]
    )
    # the four cameras look at a common scene in front of them
    centres = np.stack([c.center for c in cams])
    assert np.all(np.linalg.norm(centres, axis=1) > 1.0)
    for cam in cams:
        assert cam.world_to_camera(np.zeros(3))[2] > 0


ANIPOSE_STYLE = """\
[cam_0]
size = [1280, 1024]
matrix = [[800.0, 0.0, 640.0], [0.0, 800.0, 512.0], [0.0, 0.0, 1.0]]
distortions = [-0.1, 0.01, 0.0, 0.0, 0.0]
rotation = [0.0, 0.0, 0.0]
translation = [0.0, 0.0, 0.0]
{extra}
[cam_1]
size = [1280, 1024]
matrix = [[810.0, 0.0, 640.0], [0.0, 810.0, 512.0], [0.0, 0.0, 1.0]]
distortions = [0.01, 0.0, 0.0, 0.0]
rotation = [0.0, 0.1, 0.0]
translation = [-0.5, 0.0, 0.0]
fisheye = true

[cam_10]
size = [1280, 1024]
matrix = [[820.0, 0.0, 640.0], [0.0, 820.0, 512.0], [0.0, 0.0, 1.0]]
distortions = [0.0, 0.0, 0.0, 0.0]
rotation = [0.0, 0.2, 0.0]
translation = [-1.0, 0.0, 0.0]

[cam_2]
size = [1280, 1024]
matrix = [[830.0, 0.0, 640.0], [0.0, 830.0, 512.0], [0.0, 0.0, 1.0]]
distortions = [0.0, 0.0, 0.0, 0.0]
rotation = [0.0, 0.3, 0.0]
translation = [-1.5, 0.0, 0.0]

[metadata]
error = 0.42
"""


def test_aniposelib_style_tables_without_name_keys(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "anipose.toml"
    path.write_text(ANIPOSE_STYLE.format(extra=""))
    cams, metadata = load_calibration_with_metadata(path)
    assert [c.name for c in cams] == ["cam_0", "cam_1", "cam_10", "cam_2"]  # the file's order
    assert [c.focal for c in cams] == [800.0, 810.0, 820.0, 830.0]
    assert [c.fisheye for c in cams] == [False, True, False, False]
    assert cams[0].distortion.shape == (5,)
    assert metadata == {"error": 0.42}


# -- bad input: each message names the file, the camera and the key --------------------

GOOD_TABLE = {
    "name": '"cam_3"',
    "size": "[1280.0, 1024.0]",
    "matrix": "[[787.0, 0.0, 640.0], [0.0, 787.0, 512.0], [0.0, 0.0, 1.0]]",
    "distortions": "[-0.1, 0.01, 0.0, 0.0]",
    "rotation": "[0.0, 0.0, 0.0]",
    "translation": "[0.0, 0.0, 2.0]",
}


def _table(table_key: str = "cam_3", **overrides: str | None) -> str:
    fields = {**GOOD_TABLE, **overrides}
    lines = [f"[{table_key}]"] + [f"{k} = {v}" for k, v in fields.items() if v is not None]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"matrix": "[[787.0, 0.0, 640.0], [0.0, 787.0, 512.0]]"},
            "key 'matrix' must be a 3x3 array of numbers, got 2 rows",
        ),
        (
            {"matrix": "[[787.0, 0.0], [0.0, 787.0, 512.0], [0.0, 0.0, 1.0]]"},
            "key 'matrix' must be a 3x3 array of numbers, got 2 numbers in row 0",
        ),
        (
            {"matrix": "[1.0, 2.0, 3.0]"},
            "key 'matrix' must be a 3x3 array of numbers, got the number 1.0 as row 0",
        ),
        ({"matrix": '"K"'}, "key 'matrix' must be a 3x3 array of numbers, got the string 'K'"),
        (
            {"matrix": '[[787.0, 0.0, "x"], [0.0, 787.0, 512.0], [0.0, 0.0, 1.0]]'},
            "key 'matrix' must hold numbers, got the string 'x' at [0][2]",
        ),
        (
            {"matrix": "[[nan, 0.0, 640.0], [0.0, 787.0, 512.0], [0.0, 0.0, 1.0]]"},
            "key 'matrix' must hold finite numbers, got nan at [0][0]",
        ),
        ({"matrix": None}, "missing key 'matrix'"),
        ({"translation": None}, "missing key 'translation'"),
        (
            {"distortions": "[-0.1, 0.01, 0.0]"},
            "key 'distortions' must be 4 or 5 numbers (pinhole k1 k2 p1 p2 [k3]), got 3",
        ),
        (
            {"distortions": "[-0.1, 0.01, 0.0, 0.0, 0.0]", "fisheye": "true"},
            "key 'distortions' must be 4 numbers (fisheye k1 k2 k3 k4), got 5",
        ),
        (
            {"distortions": "[true, 0.01, 0.0, 0.0]"},
            "key 'distortions' must hold numbers, got a boolean at [0]",
        ),
        (
            {"rotation": "[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]"},
            "key 'rotation' must hold numbers, got an array at [0]",
        ),
        (
            {"rotation": "[0.0, 0.0]"},
            "key 'rotation' must be 3 numbers (a Rodrigues vector), got 2",
        ),
        ({"translation": "{x = 1.0}"}, "key 'translation' must be 3 numbers (metres), got a table"),
        (
            {"size": "[1280, 1024, 3]"},
            "key 'size' must be [width, height] in whole pixels > 0, got 3 numbers",
        ),
        (
            {"size": "[1280.5, 1024]"},
            "key 'size' must be [width, height] in whole pixels > 0, got 1280.5",
        ),
        ({"size": "[0, 1024]"}, "key 'size' must be [width, height] in whole pixels > 0, got 0"),
        (
            {"size": '"1280x1024"'},
            "key 'size' must be [width, height] in whole pixels > 0, got the string '1280x1024'",
        ),
        ({"fisheye": '"no"'}, "key 'fisheye' must be true or false, got the string 'no'"),
        ({"matirx": "[]"}, "unknown key 'matirx' (did you mean 'matrix'?)"),
        (
            {"serial": '"123"'},
            "unknown key 'serial' (expected one of name, size, matrix, distortions, rotation, translation, fisheye)",
        ),
    ],
)
def test_bad_camera_table(
    tmp_path: pathlib.Path, overrides: dict[str, str | None], message: str
) -> None:
    path = tmp_path / "calib.toml"
    path.write_text(_table(**overrides))
    with pytest.raises(
        ValueError, match=f"^{re.escape(f'{path}: camera {chr(39)}cam_3{chr(39)}: {message}')}$"
    ):
        load_calibration(path)


def test_bad_name_is_reported_under_the_table_key(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "calib.toml"
    path.write_text(_table("cam_0", name="3"))
    with pytest.raises(
        ValueError,
        match=f"^{re.escape(str(path))}: camera 'cam_0': key 'name' must be a non-empty string, got the number 3$",
    ):
        load_calibration(path)


def test_camera_model_checks_are_prefixed_with_the_file(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "calib.toml"
    path.write_text(_table(matrix="[[-787.0, 0.0, 640.0], [0.0, 787.0, 512.0], [0.0, 0.0, 1.0]]"))
    with pytest.raises(
        ValueError,
        match=f"^{re.escape(str(path))}: camera 'cam_3': focal lengths must be > 0, got fx=-787.0, fy=787.0$",
    ):
        load_calibration(path)


def test_duplicate_name(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "calib.toml"
    path.write_text(_table("a") + _table("b", name='"cam_7"') + _table("c", name='"cam_7"'))
    with pytest.raises(
        ValueError,
        match=f"^{re.escape(str(path))}: camera 'cam_7': name appears twice \\(tables 'b' and 'c'\\)$",
    ):
        load_calibration(path)


def test_duplicate_name_from_a_table_key_and_a_name_value(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "calib.toml"
    path.write_text(_table("cam_3", name=None) + _table("other"))
    with pytest.raises(
        ValueError,
        match=f"^{re.escape(str(path))}: camera 'cam_3': name appears twice \\(tables 'cam_3' and 'other'\\)$",
    ):
        load_calibration(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[metadata]\nerror = 0.1\n", "no camera tables (a calibration needs at least one camera)"),
        ("", "no camera tables (a calibration needs at least one camera)"),
        ("version = 2\n", "top-level key 'version' must be a camera table, got the number 2"),
        ("metadata = 3\n[cam_1]\n", "key 'metadata' must be a table, got the number 3"),
        (
            "[cam_1\nsize = 3\n",
            "not a valid TOML file: Expected ']' at the end of a table declaration (at line 1, column 7)",
        ),
        ("\xff\xfe", "not a valid TOML file: invalid start byte at byte 0"),
    ],
)
def test_bad_file(tmp_path: pathlib.Path, text: str, message: str) -> None:
    path = tmp_path / "calib.toml"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(ValueError, match=f"^{re.escape(f'{path}: {message}')}$"):
        load_calibration(path)


def test_missing_file(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ValueError, match=f"^{re.escape(str(path))}: no such calibration file$"):
        load_calibration(path)


def test_directory_instead_of_file(tmp_path: pathlib.Path) -> None:
    with pytest.raises(
        ValueError,
        match=f"^{re.escape(str(tmp_path))}: cannot read the calibration file: Is a directory$",
    ):
        load_calibration(tmp_path)


def test_save_refuses_duplicate_and_reserved_names(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ValueError, match=r"^camera name 'a' appears twice; names must be unique$"):
        save_calibration([_camera("a"), _camera("a")], tmp_path / "c.toml")
    with pytest.raises(
        ValueError, match=r"^a camera may not be named 'metadata': that table holds metadata$"
    ):
        save_calibration([_camera("metadata")], tmp_path / "c.toml")
    with pytest.raises(ValueError, match=r"^a calibration needs at least one camera, got none$"):
        save_calibration([], tmp_path / "c.toml")
    assert not list(tmp_path.iterdir())


def test_written_file_is_readable_text() -> None:
    from inference.geometry.calibration_file import format_calibration

    text = format_calibration([_camera("cam_1")], {"error": 0.5})
    assert text.startswith(
        textwrap.dedent("""\
        [cam_1]
        name = "cam_1"
        size = [1280, 1024]
        matrix = [[787.123456789, 0.25, 640.5], [0.0, 786.987654321, 511.75], [0.0, 0.0, 1.0]]
        distortions = [-0.11, 0.04, 0.001, -0.002]
        """)
    )
    assert text.endswith("fisheye = false\n\n[metadata]\nerror = 0.5\n")
