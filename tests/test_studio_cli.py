"""``oms sim render`` end to end on a tiny render, and its argument errors."""

from __future__ import annotations

import io
import os
import pathlib
import re
import stat
import sys

import cv2
import numpy as np
import pytest

from acquisition.cameras.protocol import PixelFormat
from acquisition.studio.export import export_scene
from acquisition.studio.scene import simulate_scene
from global_server import cli
from inference.geometry.rig import Rig
from inference.geometry.studio_rig import studio_rig

TINY = ["sim", "render", "--cameras", "3", "--frames", "4", "--downscale", "8", "--seed", "5"]


def run_cli(args: list[str]) -> int:
    return cli.main(args)


@pytest.mark.parametrize("pixel_format", ["Mono8", "BayerRG8", "RGB8"])
def test_render_writes_frames_calibration_and_ground_truth(
    tmp_path: pathlib.Path, pixel_format: str, capsys
) -> None:
    out = tmp_path / "render"
    assert (
        run_cli(
            [
                *TINY,
                "--animals",
                "2",
                "--pixel-format",
                pixel_format,
                "--overlay",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    line = capsys.readouterr().out
    assert re.fullmatch(
        re.escape(f"wrote 4 frames x 3 cameras (160x128 {pixel_format}) to {out} in ")
        + r"\d+\.\d s \(\d+\.\d frames/s\): "
        + re.escape("calibration.toml, ground_truth.npz, cam_1/ .. cam_3/ (PNG frames), overlay/\n"),
        line,
    ), line
    rig = Rig.load(out / "calibration.toml")
    assert rig.names == ["cam_1", "cam_2", "cam_3"] and rig[0].size == (160, 128)
    for name in rig.names:
        frames = sorted(p.name for p in (out / name).iterdir())
        assert frames == [f"{f:06d}.png" for f in range(4)]
        image = cv2.imread(str(out / name / "000002.png"), cv2.IMREAD_UNCHANGED)
        assert image.shape == ((128, 160, 3) if pixel_format == "RGB8" else (128, 160))
        assert (out / "overlay" / name / "000003.png").is_file()
    truth = np.load(out / "ground_truth.npz")
    assert truth["points2d"].shape == (4, 3, 13, 2)
    assert truth["visible"].shape == (4, 3, 13) and truth["visible"].dtype == bool
    assert truth["points3d"].shape == (4, 13, 3) and truth["points3d_all"].shape == (4, 2, 13, 3)
    assert truth["camera_names"].tolist() == rig.names
    assert truth["action_names"][truth["actions"]].shape == (4,)
    np.testing.assert_allclose(truth["points2d"][:, 1], rig[1].project(truth["points3d"]))


def test_rgb_png_is_written_in_rgb_order(tmp_path: pathlib.Path) -> None:
    out = tmp_path / "rgb"
    assert run_cli([*TINY, "--pixel-format", "RGB8", "--walls", "green", "--out", str(out)]) == 0
    bgr = cv2.imread(str(out / "cam_1" / "000000.png")).astype(int)
    assert np.median(bgr[..., 1] - bgr[..., 2]) > 30  # green walls read back green


def test_same_seed_same_bytes_on_disk(tmp_path: pathlib.Path) -> None:
    for name in ("a", "b"):
        assert run_cli([*TINY, "--fisheye", "--out", str(tmp_path / name)]) == 0
    for path in sorted((tmp_path / "a").rglob("*.png")):
        assert path.read_bytes() == (tmp_path / "b" / path.relative_to(tmp_path / "a")).read_bytes()
    a, b = (
        np.load(tmp_path / "a" / "ground_truth.npz"),
        np.load(tmp_path / "b" / "ground_truth.npz"),
    )
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key])
    assert Rig.load(tmp_path / "a" / "calibration.toml")[0].fisheye


def test_refuses_a_non_empty_folder_unless_forced(tmp_path: pathlib.Path, capsys) -> None:
    (tmp_path / "keep.txt").write_text("data")
    assert run_cli([*TINY, "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (
        f"oms sim: error: output folder {str(tmp_path)!r} is not empty; pass --force to write into it\n"
    )
    assert run_cli([*TINY, "--force", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "keep.txt").read_text() == "data" and (
        tmp_path / "ground_truth.npz"
    ).is_file()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--cameras", "1"], "--cameras must be an integer within 2..256, got 1"),
        (["--cameras", str(10**18)], "--cameras must be an integer within 2..256, got 1000000000000000000"),
        (["--cameras", "9" * 5000], "--cameras must be an integer within 2..256, got '99999999999999999999...(5000 characters)'"),
        (["--frames", "0"], "--frames must be an integer within 1..18000, got 0"),
        (["--frames", "18001"], "--frames must be an integer within 1..18000, got 18001"),
        (["--frames", "ten"], "--frames must be an integer within 1..18000, got 'ten'"),
        (
            ["--frames", "18000", "--cameras", "62"],
            "--frames x --cameras must be at most 500000 images, got 18000 x 62 = 1116000; render shorter runs",
        ),
        (["--seed", str(2**63)], "--seed must be an integer within 0..9223372036854775807, got 9223372036854775808"),
        (["--seed", "1" + "0" * 60], "--seed must be an integer within 0..9223372036854775807, got a number of 61 digits"),
        (["--animals", "3"], "--animals must be 1 or 2, got 3"),
        (["--seed", "-2"], "--seed must be an integer within 0..9223372036854775807, got -2"),
        (["--downscale", "3"], "--downscale must be one of 1, 2, 4, 8, got 3"),
        (
            ["--pixel-format", "Mono12p"],
            "pixel format must be one of Mono8, BayerRG8, RGB8, got 'Mono12p'",
        ),
        (["--walls", "blue"], "--walls must be one of beige, green, got 'blue'"),
    ],
)
def test_bad_arguments_get_one_line_errors(
    tmp_path: pathlib.Path, capsys, args: list[str], message: str
) -> None:
    out = tmp_path / "never"
    assert run_cli([*TINY, *args, "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"oms sim: error: {message}\n"
    assert not out.exists()


def test_output_path_that_is_a_file(tmp_path: pathlib.Path, capsys) -> None:
    target = tmp_path / "file"
    target.write_text("")
    assert run_cli([*TINY, "--out", str(target)]) == 2
    assert (
        capsys.readouterr().err
        == f"oms sim: error: output path {str(target)!r} exists and is not a folder\n"
    )


def test_generated_rig_matches_the_studio(tmp_path: pathlib.Path) -> None:
    assert run_cli([*TINY, "--out", str(tmp_path / "r")]) == 0
    saved = Rig.load(tmp_path / "r" / "calibration.toml")
    for camera, reference in zip(saved, studio_rig(3), strict=True):
        np.testing.assert_allclose(camera.center, reference.center, atol=1e-9)


def test_camera_names_that_are_not_folder_names_are_refused(tmp_path: pathlib.Path) -> None:
    rig = Rig([studio_rig(2)[0].with_name("../escape"), studio_rig(2)[1]])
    with pytest.raises(
        ValueError, match=r"^camera name '\.\./escape' cannot be used as an output folder name$"
    ):
        export_scene(simulate_scene(1), rig, tmp_path, pixel_format=PixelFormat.MONO8)
    assert not any(tmp_path.iterdir())


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize("quiet", [False, True])
def test_render_shows_a_progress_bar_on_a_terminal(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, quiet: bool
) -> None:
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    args = [*TINY, "--cameras", "2", "--frames", "1", "--out", str(tmp_path / "r")]
    assert run_cli([*args, "--quiet"] if quiet else args) == 0
    if quiet:
        assert terminal.getvalue() == ""
    else:
        assert "rendering:" in terminal.getvalue() and "0/2" in terminal.getvalue()


def test_an_output_folder_that_cannot_be_created(tmp_path: pathlib.Path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = blocker / "render"
    assert run_cli([*TINY, "--out", str(out)]) == 2
    assert capsys.readouterr().err == (
        f"oms sim: error: cannot create output folder {str(out)!r}: Not a directory\n"
    )


def test_rendered_files_have_the_usual_mode(tmp_path: pathlib.Path) -> None:
    previous = os.umask(0o022)
    try:
        assert run_cli([*TINY, "--cameras", "2", "--frames", "1", "--out", str(tmp_path / "r")]) == 0
    finally:
        os.umask(previous)
    files = [path for path in (tmp_path / "r").rglob("*") if path.is_file()]
    assert sorted(path.relative_to(tmp_path / "r").as_posix() for path in files) == [
        "calibration.toml", "cam_1/000000.png", "cam_2/000000.png", "ground_truth.npz",
    ]  # fmt: skip
    for path in files:
        assert stat.S_IMODE(path.stat().st_mode) == 0o644, path
    assert not list((tmp_path / "r").rglob(".*.tmp"))
