"""The harvesters backend against a real GenTL producer: viky.cti, shipped in genicam.

viky offers three devices (serials 0, 1, 2), free-run only (no Trigger* features), no
timestamps (buffer.timestamp is 0), gap-free frame ids, 1–200 fps, 100–800 px,
Mono8/RGBa8.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import pathlib
from collections.abc import Iterator

import pytest
from camera_contract import CameraContract

genicam = pytest.importorskip("genicam", reason="genicam (GenTL) is not installed")
pytest.importorskip("harvesters", reason="harvesters is not installed")

from acquisition.cameras.frame_ids import frames_lost_between  # noqa: E402
from acquisition.cameras.harvesters_backend import (  # noqa: E402
    GENTL_PATH_VARIABLE,
    HarvestersBackend,
    producers_from_environment,
)
from acquisition.cameras.protocol import (  # noqa: E402
    CameraError,
    CameraSettings,
    ConfigurationRefused,
    PixelFormat,
    TriggerMode,
)

VIKY = pathlib.Path(genicam.__file__).parent / "viky.cti"
if not VIKY.is_file():
    pytest.skip(f"viky.cti is absent from {VIKY.parent}", allow_module_level=True)

pytestmark = pytest.mark.system

VIKY_SETTINGS = CameraSettings(
    width=320,
    height=240,
    pixel_format=PixelFormat.MONO8,
    trigger_mode=TriggerMode.OFF,
    frame_rate_hz=30.0,
    n_buffers=16,  # slack for a loaded machine
)


@pytest.fixture(scope="module")
def viky_backend() -> Iterator[HarvestersBackend]:
    backend = HarvestersBackend([VIKY])
    yield backend
    backend.close()


class TestHarvestersContract(CameraContract):
    @pytest.fixture
    def backend(self, viky_backend: HarvestersBackend) -> HarvestersBackend:
        return viky_backend

    @pytest.fixture
    def camera_serial(self) -> str:
        return "1"

    @pytest.fixture
    def settings(self) -> CameraSettings:
        return VIKY_SETTINGS

    @pytest.fixture
    def quiet_settings(self) -> CameraSettings:
        return dataclasses.replace(VIKY_SETTINGS, frame_rate_hz=1.0)

    @pytest.fixture
    def produce_frames(self) -> type[contextlib.nullcontext[None]]:
        return contextlib.nullcontext  # viky free-runs


def test_three_devices_stream_concurrently_then_reopen(viky_backend: HarvestersBackend) -> None:
    # a slow rate and deep queues: frames are fetched camera after camera on a loaded machine
    relaxed = dataclasses.replace(VIKY_SETTINGS, frame_rate_hz=25.0, n_buffers=16)
    serials = sorted(info.serial for info in viky_backend.discover())
    assert serials == ["0", "1", "2"]
    for _round in range(2):
        cameras = [viky_backend.open(s) for s in serials]
        try:
            for camera in cameras:
                camera.configure(relaxed)
                camera.start()
            ids: dict[str, list[int]] = {s: [] for s in serials}
            for _ in range(5):
                for camera in cameras:
                    with camera.fetch(5.0) as frame:
                        assert frame.camera_id == camera.info.serial
                        assert frame.device_timestamp_ns is None  # viky has no timestamps
                        assert frame.pixels.shape == (240, 320)
                        ids[frame.camera_id].append(frame.frame_id)
            for serial, frame_ids in ids.items():
                gaps = [frames_lost_between(a, b) for a, b in itertools.pairwise(frame_ids)]
                assert gaps == [0, 0, 0, 0], (serial, frame_ids)
        finally:
            for camera in cameras:
                camera.close()


def test_trigger_on_is_refused_naming_camera_and_features(viky_backend: HarvestersBackend) -> None:
    camera = viky_backend.open("0")
    try:
        with pytest.raises(
            ConfigurationRefused,
            match=(
                r"^camera 0 refused the configuration \(nothing written\): "
                r"TriggerSource is not offered \(needed for trigger_source\); "
                r"TriggerActivation is not offered \(needed for trigger_activation\); "
                r"TriggerMode is not offered \(needed for trigger_mode\)$"
            ),
        ):
            camera.configure(dataclasses.replace(VIKY_SETTINGS, trigger_mode=TriggerMode.ON))
    finally:
        camera.close()


def test_unoffered_pixel_format_and_sizes_are_listed(viky_backend: HarvestersBackend) -> None:
    camera = viky_backend.open("0")
    try:
        bad = dataclasses.replace(
            VIKY_SETTINGS,
            pixel_format=PixelFormat.BAYER_RG8,
            width=50,
            height=900,
            frame_rate_hz=500.0,
            packet_size=9000,
        )
        with pytest.raises(
            ConfigurationRefused,
            match=(
                r"^camera 0 refused the configuration \(nothing written\): "
                r"PixelFormat 'BayerRG8' is not offered \(offered: RGBa8, Mono8\); "
                r"Width 50 is out of range 100\.\.800; Height 900 is out of range 100\.\.800; "
                r"AcquisitionFrameRate 500 Hz is out of range 1\.\.200 Hz; "
                r"packet_size applies to GigE Vision cameras only \(got 9000\)$"
            ),
        ):
            camera.configure(bad)
    finally:
        camera.close()


def test_absent_camera_error_lists_every_device(viky_backend: HarvestersBackend) -> None:
    with pytest.raises(
        CameraError,
        match=(
            r"^harvesters backend: no camera with serial or user id 'red'; "
            r"found: 0 \(Viky\), 1 \(Viky\), 2 \(Viky\)$"
        ),
    ):
        viky_backend.open("red")


def test_producer_path_from_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: pathlib.Path
) -> None:
    monkeypatch.setenv(GENTL_PATH_VARIABLE, f"{tmp_path}{':'}{VIKY.parent}")
    assert producers_from_environment() == [VIKY]
    monkeypatch.setenv(GENTL_PATH_VARIABLE, str(tmp_path))
    with pytest.raises(
        CameraError,
        match=(
            r"^harvesters backend: no GenTL producer: none given \(\.cti files\), and none in "
            r"the folders of GENICAM_GENTL64_PATH$"
        ),
    ):
        HarvestersBackend()


def test_missing_producer_file_is_named(tmp_path: pathlib.Path) -> None:
    missing = tmp_path / "absent.cti"
    with pytest.raises(
        CameraError, match=f"^harvesters backend: GenTL producer not found: {missing}$"
    ):
        HarvestersBackend([missing])


def test_the_device_list_is_refreshed_while_a_camera_streams(
    viky_backend: HarvestersBackend,
) -> None:
    # the path a lost camera is found again by: discovery with another camera open
    first = viky_backend.open("0")
    second = None
    try:
        first.configure(VIKY_SETTINGS)
        first.start()
        with first.fetch(5.0):
            pass
        assert sorted(info.serial for info in viky_backend.discover()) == ["0", "1", "2"]
        with first.fetch(5.0):  # the refresh left the open acquirer alone
            pass
        second = viky_backend.open("2")
        second.configure(VIKY_SETTINGS)
        second.start()
        for camera in (first, second):
            with camera.fetch(5.0) as frame:
                assert frame.pixels.shape == (240, 320)
    finally:
        first.close()
        if second is not None:
            second.close()


@pytest.mark.parametrize("failing", ["stop", "destroy"])
def test_a_camera_whose_stop_or_destroy_raises_still_frees_its_serial(
    viky_backend: HarvestersBackend, monkeypatch: pytest.MonkeyPatch, failing: str
) -> None:
    camera = viky_backend.open("1")
    camera.configure(VIKY_SETTINGS)
    camera.start()
    acquirer = camera._acquirer
    real = getattr(acquirer, failing)

    def broken(*args: object, **kwargs: object) -> None:
        real(*args, **kwargs)
        raise RuntimeError(f"{failing} failed")

    monkeypatch.setattr(acquirer, failing, broken)
    with pytest.raises(RuntimeError, match=f"^{failing} failed$"):
        camera.close()
    monkeypatch.undo()  # the device works again (harvesters retries destroying it on update)
    again = viky_backend.open("1")  # not "camera 1 is already open"
    again.close()
