"""``oms cameras list`` and ``oms cameras check`` against viky.cti and a fake GigE camera."""

from __future__ import annotations

import pathlib
import re
from collections.abc import Iterator

import pytest

from acquisition.cameras.protocol import DeviceInfo
from global_server import cli
from global_server.cli.cameras_cmd import format_table

genicam = pytest.importorskip("genicam", reason="genicam (GenTL) is not installed")
VIKY = pathlib.Path(genicam.__file__).parent / "viky.cti"
FAKE_ADDRESS = "127.0.0.7"


def run_oms(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_the_table_aligns_columns() -> None:
    devices = [
        DeviceInfo(
            "aravis",
            "19061234",
            "Blackfly S BFS-PGE-16S2M",
            address="10.0.1.21",
            user_id="ring-a-01",
        ),
        DeviceInfo("harvesters", "0", "Viky", address="VikyTL_DEV_red"),
    ]
    assert format_table(devices) == (
        "BACKEND     SERIAL    MODEL                     ADDRESS         USER ID\n"
        "aravis      19061234  Blackfly S BFS-PGE-16S2M  10.0.1.21       ring-a-01\n"
        "harvesters  0         Viky                      VikyTL_DEV_red"
    )


@pytest.mark.skipif(not VIKY.is_file(), reason="viky.cti is absent")
def test_list_harvesters_cameras(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_oms(
        ["cameras", "list", "--backend", "harvesters", "--cti", str(VIKY)], capsys
    )
    assert code == 0
    assert out.splitlines() == [
        "BACKEND     SERIAL  MODEL  ADDRESS           USER ID",
        "harvesters  0       Viky   VikyTL_DEV_red",
        "harvesters  1       Viky   VikyTL_DEV_green",
        "harvesters  2       Viky   VikyTL_DEV_blue",
    ]


@pytest.mark.skipif(not VIKY.is_file(), reason="viky.cti is absent")
def test_check_reports_rate_losses_and_jitter(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_oms(
        [
            "cameras",
            "check",
            "2",
            "--backend",
            "harvesters",
            "--cti",
            str(VIKY),
            "--frames",
            "10",
            "--width",
            "200",
            "--height",
            "100",
            "--rate-hz",
            "50",
        ],
        capsys,
    )
    assert code == 0, out
    lines = out.splitlines()
    assert (
        "camera 2: note: exposure: the camera offers no ExposureTime or ExposureTimeAbs; exposure_us not applied"
        in lines
    )
    assert re.fullmatch(r"camera 2: 10 frames at \d+\.\d\d fps", lines[-4])
    assert lines[-3:-1] == ["  lost frames (frame-id gaps): 0", "  incomplete frames: 0"]
    assert re.fullmatch(
        r"  timestamp jitter: device n/a \(the device has no timestamps\), host \d+\.\d µs",
        lines[-1],
    )


@pytest.mark.skipif(not VIKY.is_file(), reason="viky.cti is absent")
def test_check_of_an_absent_camera_lists_what_was_found(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_oms(
        ["cameras", "check", "9", "--backend", "harvesters", "--cti", str(VIKY)], capsys
    )
    assert code == 2
    assert err == (
        "oms cameras: error: harvesters backend: no camera with serial or user id '9'; "
        "found: 0 (Viky), 1 (Viky), 2 (Viky)\n"
    )


@pytest.mark.skipif(not VIKY.is_file(), reason="viky.cti is absent")
def test_check_refuses_settings_the_camera_cannot_take(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_oms(
        [
            "cameras",
            "check",
            "0",
            "--backend",
            "harvesters",
            "--cti",
            str(VIKY),
            "--trigger",
            "line0",
            "--width",
            "200",
            "--height",
            "100",
        ],
        capsys,
    )
    assert code == 2
    assert err.startswith(
        "oms cameras: error: camera 0 refused the configuration (nothing written): "
        "TriggerSource is not offered (needed for trigger_source)"
    )


def test_check_needs_two_frames(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_oms(["cameras", "check", "0", "--frames", "1"], capsys)
    assert code == 2
    assert err == "oms cameras: error: --frames must be at least 2, got 1\n"


def test_a_named_backend_without_its_producer_is_an_error(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("GENICAM_GENTL64_PATH", raising=False)
    code, _, err = run_oms(["cameras", "list", "--backend", "harvesters"], capsys)
    assert code == 2
    assert err == (
        "oms cameras: error: harvesters backend: no GenTL producer: none given (.cti files), "
        "and none in the folders of GENICAM_GENTL64_PATH; name a producer with --cti PATH\n"
    )


# -- over real GigE Vision ---------------------------------------------------------------


@pytest.fixture
def fake_gige_camera() -> Iterator[str]:
    psutil = pytest.importorskip("psutil")
    if FAKE_ADDRESS not in {a.address for a in psutil.net_if_addrs().get("lo", [])}:
        pytest.skip(f"{FAKE_ADDRESS} is not on lo: run deploy/loopback-cameras.sh add (as root)")
    aravis_fake = pytest.importorskip("acquisition.cameras.aravis_fake")
    pytest.importorskip("acquisition.cameras.aravis_backend", exc_type=ImportError)
    camera = aravis_fake.FakeCameraProcess(
        aravis_fake.FakeCameraSpec(FAKE_ADDRESS, "OMS-CLI-1", "cli-cam")
    )
    camera.start()
    try:
        yield camera.spec.serial
    finally:
        camera.stop()


@pytest.mark.system
def test_list_and_check_a_gige_camera(
    fake_gige_camera: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = run_oms(
        ["cameras", "list", "--backend", "aravis", "--aravis-interface", "GigEVision"], capsys
    )
    assert code == 0
    assert "aravis   OMS-CLI-1  Fake   127.0.0.7  cli-cam" in out.splitlines()
    code, out, _ = run_oms(
        [
            "cameras",
            "check",
            "cli-cam",
            "--backend",
            "aravis",
            "--aravis-interface",
            "GigEVision",
            "--frames",
            "10",
            "--width",
            "320",
            "--height",
            "240",
            "--rate-hz",
            "50",
            "--exposure-us",
            "10000",
            "--packet-size",
            "8192",
        ],
        capsys,
    )
    assert code == 0, out
    lines = out.splitlines()
    assert re.fullmatch(r"camera OMS-CLI-1: 10 frames at \d+\.\d\d fps", lines[-4])
    assert lines[-3:-1] == ["  lost frames (frame-id gaps): 0", "  incomplete frames: 0"]
    assert re.fullmatch(r"  timestamp jitter: device \d+\.\d µs, host \d+\.\d µs", lines[-1])


# -- the simulated studio: a newcomer's first passing check --------------------------


def test_check_of_a_free_running_sim_camera_passes(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_oms(
        [
            "cameras",
            "check",
            "SIM-0001",
            "--backend",
            "sim",
            "--trigger",
            "off",
            "--frames",
            "4",
            "--rate-hz",
            "50",
            "--exposure-us",
            "2000",
        ],
        capsys,
    )
    assert code == 0, out
    assert "PROBLEM" not in out
    assert (
        "camera SIM-0001: note: TriggerMode Off: the camera free-runs at 50 Hz, not synchronised to the trigger"
        in out
    )
    assert out.splitlines()[-3:-1] == ["  lost frames (frame-id gaps): 0", "  incomplete frames: 0"]


def test_check_of_a_line0_triggered_sim_camera_drives_its_own_bus(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, out, _ = run_oms(
        [
            "cameras",
            "check",
            "cam_2",
            "--backend",
            "sim",
            "--trigger",
            "line0",
            "--frames",
            "4",
            "--rate-hz",
            "50",
            "--exposure-us",
            "2000",
        ],
        capsys,
    )
    assert code == 0, out
    assert "PROBLEM" not in out
    assert re.fullmatch(r"camera SIM-0002: 4 frames at \d+\.\d\d fps", out.splitlines()[-4])


@pytest.mark.parametrize(
    ("option", "value", "unit"),
    [
        ("--timeout-s", "inf", "seconds"),
        ("--timeout-s", "nan", "seconds"),
        ("--rate-hz", "-3", "Hz"),
    ],
)
def test_check_refuses_non_finite_or_negative_numbers(
    option: str, value: str, unit: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run_oms(
        ["cameras", "check", "SIM-0001", "--backend", "sim", option, value], capsys
    )
    assert code == 2
    assert (
        err
        == f"oms cameras: error: {option} must be a finite number of {unit} > 0, got {float(value)!r}\n"
    )


def test_an_empty_listing_points_at_the_simulated_studio(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from global_server.cli import cameras_cmd

    class Empty:
        name = "harvesters"

        def discover(self) -> list[DeviceInfo]:
            return []

        def close(self) -> None:
            pass

    monkeypatch.setattr(cameras_cmd, "LISTED_BY_DEFAULT", ("harvesters",))
    monkeypatch.setattr(cameras_cmd, "create_backend", lambda name, **options: Empty())
    code, out, _ = run_oms(["cameras", "list"], capsys)
    assert code == 0
    assert (
        out
        == "no cameras found (searched: harvesters); the simulated studio is listed with --backend sim\n"
    )
