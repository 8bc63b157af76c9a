"""The Aravis backend over real GigE Vision: fake cameras on loopback addresses.

Each fake camera is a Python process hosting ``Aravis.GvFakeCamera`` on 127.0.0.N
(added to lo by deploy/loopback-cameras.sh); trigger pulses from a timer thread set its
trigger latch, and the client configures TriggerSource=Line0 as on the real rig.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import threading
from collections.abc import Callable, Iterator

import pytest
from camera_contract import CameraContract

pytest.importorskip("gi", reason="PyGObject is not installed")
aravis_backend = pytest.importorskip(
    "acquisition.cameras.aravis_backend", reason="Aravis 0.8 typelib (gir1.2-aravis-0.8) is absent",
    exc_type=ImportError,
)
psutil = pytest.importorskip("psutil")

from acquisition.cameras.aravis_fake import (  # noqa: E402
    FakeCameraProcess,
    FakeCameraSpec,
    PulseTrain,
    fake_pattern,
    start_fleet,
    stop_fleet,
)
from acquisition.cameras.frame_ids import frames_lost_between  # noqa: E402
from acquisition.cameras.protocol import (  # noqa: E402
    CameraSettings,
    ConfigurationRefused,
    DeviceLost,
    FrameStatus,
    PixelFormat,
    TriggerMode,
    TriggerSource,
)

pytestmark = pytest.mark.system

ADDRESSES = [f"127.0.0.{n}" for n in range(2, 7)]
PULSE_HZ = 50.0
GIGE_ONLY = ("GigEVision",)
# exposure 10 ms and gain 0: the fake camera's ramp is then exactly (x + y + id) mod 255
TRIGGERED = CameraSettings(
    width=320, height=240, pixel_format=PixelFormat.MONO8, exposure_us=10000.0,
    trigger_mode=TriggerMode.ON, trigger_source=TriggerSource.LINE0, n_buffers=32,
    packet_size=8192,
)


def missing_loopback_addresses() -> list[str]:
    present = {a.address for a in psutil.net_if_addrs().get("lo", [])}
    return [a for a in ADDRESSES if a not in present]


if missing_loopback_addresses():
    pytest.skip(
        f"loopback addresses {', '.join(missing_loopback_addresses())} are absent: "
        "run deploy/loopback-cameras.sh add (as root)",
        allow_module_level=True,
    )


@pytest.fixture(scope="module", autouse=True)
def no_fake_camera_left() -> Iterator[None]:
    yield  # set up first, torn down last: after every fake camera fixture
    children = [p for p in psutil.Process().children(recursive=True)
                if "acquisition.cameras.aravis_fake" in " ".join(p.cmdline())]
    assert children == [], f"fake camera processes left behind: {[c.pid for c in children]}"


@pytest.fixture(autouse=True)
def no_pulse_thread_left() -> Iterator[None]:
    yield
    assert [t.name for t in threading.enumerate() if t.name == "fake-pulse-train"] == []


def spec(index: int) -> FakeCameraSpec:
    return FakeCameraSpec(ADDRESSES[index], f"OMS-FAKE-{index}", user_id=f"ring-{index}")


@pytest.fixture(scope="module")
def fake_host() -> Iterator[list[FakeCameraProcess]]:
    """One fake camera for the module; ``one_fake`` restarts it where a test killed it."""
    holder = [FakeCameraProcess(spec(0))]
    holder[0].start()
    try:
        yield holder
    finally:
        holder[0].stop()


@pytest.fixture
def one_fake(fake_host: list[FakeCameraProcess]) -> FakeCameraProcess:
    if not fake_host[0].running:
        fake_host[0].stop()  # reaps the killed one
        fake_host[0] = FakeCameraProcess(spec(0))
        fake_host[0].start()
    return fake_host[0]


@pytest.fixture(scope="module")
def shared_backend() -> aravis_backend.AravisBackend:
    # GigE only: USB3 Vision discovery would start libusb's event thread for the process
    return aravis_backend.AravisBackend(interfaces=GIGE_ONLY)  # keeps its discovery: opening is fast


class TestAravisContract(CameraContract):
    @pytest.fixture
    def backend(
        self, one_fake: FakeCameraProcess, shared_backend: aravis_backend.AravisBackend
    ) -> aravis_backend.AravisBackend:
        return shared_backend

    @pytest.fixture
    def camera_serial(self, one_fake: FakeCameraProcess) -> str:
        return one_fake.spec.serial

    @pytest.fixture
    def settings(self) -> CameraSettings:
        return TRIGGERED

    @pytest.fixture
    def quiet_settings(self) -> CameraSettings:
        return TRIGGERED  # triggered: no pulses, no frames

    @pytest.fixture
    def produce_frames(
        self, one_fake: FakeCameraProcess, fake_host: list[FakeCameraProcess]
    ) -> Callable[[], contextlib.AbstractContextManager[PulseTrain]]:
        return lambda: PulseTrain([fake_host[0]], PULSE_HZ)  # the one running now (reconnect)

    @pytest.fixture
    def disconnect(self, one_fake: FakeCameraProcess) -> Callable[[], None]:
        return one_fake.kill

    @pytest.fixture
    def reconnect(self, fake_host: list[FakeCameraProcess]) -> Callable[[], None]:
        def power_on() -> None:
            fake_host[0].stop()  # reaps the killed one
            fake_host[0] = FakeCameraProcess(spec(0))
            fake_host[0].start()

        return power_on

    @pytest.fixture
    def shared_user_id(
        self, shared_backend: aravis_backend.AravisBackend
    ) -> Iterator[tuple[aravis_backend.AravisBackend, str, tuple[str, ...]]]:
        twins = [FakeCameraSpec(ADDRESSES[i], f"OMS-TWIN-{i}", user_id="twin") for i in (1, 2)]
        fakes = start_fleet(twins)
        try:
            yield shared_backend, "twin", tuple(t.serial for t in twins)
        finally:
            stop_fleet(fakes)


def test_four_triggered_cameras_stream_together_without_loss(
    shared_backend: aravis_backend.AravisBackend,
) -> None:
    fakes = start_fleet([spec(i) for i in range(1, 5)])  # spec(0) is the module's camera
    cameras = []
    try:
        cameras = [shared_backend.open(fake.spec.serial) for fake in fakes]
        for camera in cameras:
            camera.configure(TRIGGERED)
            camera.start()
        ids: dict[str, list[int]] = {c.info.serial: [] for c in cameras}
        with PulseTrain(fakes, PULSE_HZ):
            for _ in range(20):
                for camera in cameras:
                    with camera.fetch(5.0) as frame:
                        assert frame.status is FrameStatus.COMPLETE
                        expected = fake_pattern(320, 240, frame.frame_id, 10000.0, 0.0)
                        assert (frame.pixels == expected).all(), f"pixels of frame {frame.frame_id}"
                        ids[frame.camera_id].append(frame.frame_id)
        for serial, frame_ids in ids.items():
            lost = sum(frames_lost_between(a, b) for a, b in itertools.pairwise(frame_ids))
            assert lost == 0, (serial, frame_ids)
    finally:
        for camera in cameras:
            camera.close()
        stop_fleet(fakes)


def test_frame_ids_wrap_from_65535_to_1_without_loss(shared_backend: aravis_backend.AravisBackend) -> None:
    fresh = FakeCameraProcess(spec(1))  # its ids start at 65401 (they persist across acquisitions)
    fresh.start()
    camera = shared_backend.open(fresh.spec.serial)
    try:
        fast = dataclasses.replace(
            TRIGGERED, width=64, height=48, trigger_mode=TriggerMode.OFF, frame_rate_hz=300.0,
            n_buffers=128,
        )
        camera.configure(fast)
        camera.start()
        frame_ids = []
        while len(frame_ids) < 150:  # ids start at 65401: the wrap comes after 135 frames
            with camera.fetch(5.0) as frame:
                frame_ids.append(frame.frame_id)
        camera.stop()
        assert 65535 in frame_ids and 1 in frame_ids
        assert frame_ids.index(1) == frame_ids.index(65535) + 1
        assert [frames_lost_between(a, b) for a, b in itertools.pairwise(frame_ids)] == [0] * 149
    finally:
        camera.close()
        fresh.stop()


def test_frames_the_host_could_not_take_show_as_an_id_gap(
    one_fake: FakeCameraProcess, shared_backend: aravis_backend.AravisBackend
) -> None:
    camera = shared_backend.open(one_fake.spec.serial)
    try:
        camera.configure(dataclasses.replace(TRIGGERED, n_buffers=2))
        camera.start()
        with PulseTrain([one_fake], PULSE_HZ) as pulses:
            held = [camera.fetch(5.0), camera.fetch(5.0)]  # both buffers held: the stream underruns
            while pulses.count < 12:
                pulses._stop.wait(0.01)
            last_held = held[-1].frame_id
            for frame in held:
                frame.release()
            with camera.fetch(5.0) as frame:
                after = frame.frame_id
        health = camera.health()
        assert frames_lost_between(last_held, after) > 0
        # the health snapshot counts exactly that gap: every other frame came
        assert health.frames_lost == frames_lost_between(last_held, after)
        assert health.frames_delivered == 3 and health.last_frame_id == after
    finally:
        camera.close()


def test_a_replugged_camera_is_still_reported_lost_and_stop_close_still_work(
    fake_host: list[FakeCameraProcess], shared_backend: aravis_backend.AravisBackend
) -> None:
    one_fake = fake_host[0]
    camera = shared_backend.open(one_fake.spec.serial)
    camera.configure(TRIGGERED)
    camera.start()
    one_fake.kill()
    with pytest.raises(DeviceLost, match=r"^camera OMS-FAKE-0 at 127\.0\.0\.2 is lost: no frame and no answer to 2 GVCP reads$"):
        for _ in range(100):
            camera.try_fetch(0.1)
    # the camera comes back (power cycled): it answers, but the session's control is gone
    fake_host[0] = FakeCameraProcess(one_fake.spec)
    fake_host[0].start()
    with pytest.raises(DeviceLost, match=r"^camera OMS-FAKE-0 at 127\.0\.0\.2 was lost$"):
        camera.try_fetch(0.0)
    camera.stop()
    camera.close()


def test_a_rebooted_camera_that_answers_again_is_lost(
    fake_host: list[FakeCameraProcess], shared_backend: aravis_backend.AravisBackend
) -> None:
    one_fake = fake_host[0]
    camera = shared_backend.open(one_fake.spec.serial)
    try:
        camera.configure(TRIGGERED)
        camera.start()
        one_fake.kill()
        fake_host[0] = FakeCameraProcess(one_fake.spec)
        fake_host[0].start()  # back within a probe interval: only the control check sees it
        # ... unless Aravis's own heartbeat noticed the loss first (a loaded machine: seen in
        # a full run); either way the camera is lost with its reason named.
        with pytest.raises(DeviceLost, match=(
            r"^camera OMS-FAKE-0 at 127\.0\.0\.2 is lost: (the device answers but no longer "
            r"has us in control \(rebooted\?\)|Aravis reported the control connection lost)$"
        )):
            for _ in range(100):
                camera.try_fetch(0.1)
    finally:
        camera.close()


def test_packet_size_off_the_device_increment_is_refused(
    one_fake: FakeCameraProcess, shared_backend: aravis_backend.AravisBackend
) -> None:
    camera = shared_backend.open(one_fake.spec.serial)
    try:
        bad = dataclasses.replace(TRIGGERED, packet_size=9001, pixel_format=PixelFormat.MONO12P,
                                  gain_db=11.0)
        with pytest.raises(ConfigurationRefused, match=(
            r"^camera OMS-FAKE-0 refused the configuration \(nothing written\): "
            r"PixelFormat 'Mono12p' is not offered \(offered: BayerBG8, BayerGB8, BayerGR8, "
            r"BayerRG8, Mono8, RGB8, Mono16\); Gain 11 dB is out of range 0\.\.10 dB; "
            r"GevSCPSPacketSize 9001 is not 220 plus a multiple of 4$"
        )):
            camera.configure(bad)
    finally:
        camera.close()


def test_line1_is_accepted_but_never_pulsed(
    one_fake: FakeCameraProcess, shared_backend: aravis_backend.AravisBackend
) -> None:
    camera = shared_backend.open(one_fake.spec.serial)
    try:
        camera.configure(dataclasses.replace(TRIGGERED, trigger_source=TriggerSource.LINE1))
        camera.start()
        with PulseTrain([one_fake], PULSE_HZ):
            assert camera.try_fetch(0.3) is None  # pulses arrive on Line0 only
        camera.stop()
    finally:
        camera.close()


def test_a_fake_camera_that_cannot_start_is_detected_and_reaped() -> None:
    absent = "127.0.0.250"  # not on lo: the fake camera finds no interface to serve on
    camera = FakeCameraProcess(FakeCameraSpec(absent, "OMS-NOWHERE"))
    with pytest.raises(RuntimeError, match=(
        r"^fake camera OMS-NOWHERE on 127\.0\.0\.250 did not start \(exit status 1\): "
        r"fake camera OMS-NOWHERE: failed to start on 127\.0\.0\.250$"
    )):
        camera.start(timeout_s=5.0)
    assert camera.pid is not None and not psutil.pid_exists(camera.pid)


def test_unknown_interfaces_are_refused() -> None:
    with pytest.raises(ValueError, match=(
        r"^aravis interfaces must be among GigEVision, USB3Vision, got \['GigE'\]$"
    )):
        aravis_backend.AravisBackend(interfaces=("GigE",))


def test_a_killed_camera_among_several_is_found_and_reopened_while_the_others_stream(
    shared_backend: aravis_backend.AravisBackend,
) -> None:
    fakes = start_fleet([spec(i) for i in range(1, 4)])  # spec(0) is the module's camera
    cameras: dict[str, aravis_backend.AravisCamera] = {}
    try:
        for fake in fakes:
            cameras[fake.spec.serial] = shared_backend.open(fake.spec.serial)
            cameras[fake.spec.serial].configure(TRIGGERED)
            cameras[fake.spec.serial].start()
        victim = fakes[1]
        survivors = [cameras[f.spec.serial] for f in (fakes[0], fakes[2])]
        with PulseTrain([fakes[0], fakes[2]], PULSE_HZ):
            victim.kill()
            with pytest.raises(DeviceLost):
                for _ in range(100):
                    cameras[victim.spec.serial].try_fetch(0.1)
                    for camera in survivors:  # the others keep delivering meanwhile
                        with camera.fetch(5.0):
                            pass
            cameras[victim.spec.serial].close()
            fakes[1] = FakeCameraProcess(victim.spec)
            fakes[1].start()
            # reopened by serial while the others stream: the stale discovery is refreshed
            cameras[victim.spec.serial] = shared_backend.open(victim.spec.serial)
            cameras[victim.spec.serial].configure(TRIGGERED)
            cameras[victim.spec.serial].start()
            for camera in survivors:
                with camera.fetch(5.0) as frame:
                    assert frame.status is FrameStatus.COMPLETE
        with PulseTrain([fakes[1]], PULSE_HZ), cameras[victim.spec.serial].fetch(5.0) as frame:
            assert frame.status is FrameStatus.COMPLETE
        for camera in survivors:
            assert camera.health().frames_lost == 0
    finally:
        for camera in cameras.values():
            camera.close()
        stop_fleet(fakes)
