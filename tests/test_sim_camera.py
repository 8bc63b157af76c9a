"""Simulated cameras on a manual-clock bus: exposure on pulses, counters, clocks, queues, settings."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from sim_studio_helpers import (
    EXPOSURE_US,
    RATE_HZ,
    SETTINGS,
    SMALL_MODEL,
    drain,
    manual_studio,
    pulse_time_ns,
    started,
)

from acquisition.cameras.frame_ids import frames_lost_between
from acquisition.cameras.frame_source import PatternSource
from acquisition.cameras.lifecycle import CameraStateError
from acquisition.cameras.protocol import (
    CameraBackend,
    CameraError,
    CameraNotFound,
    CameraSettings,
    ConfigurationRefused,
    FetchTimeout,
    FrameStatus,
    PixelFormat,
    TriggerActivation,
    TriggerMode,
    TriggerSource,
)
from acquisition.cameras.sim import SimBackend
from acquisition.cameras.sim_camera import UNWIRED_LINE0
from acquisition.cameras.sim_device import SimCameraSpec, SimDeviceModel, studio_camera_specs
from acquisition.cameras.sim_faults import FaultPlan

LATENCY_NS = round(SMALL_MODEL.transfer_latency_us * 1e3)
EXPOSURE_NS = round(EXPOSURE_US * 1e3)
SETTLE_NS = 25_000_000  # after a pulse: every frame in flight has arrived, the next pulse not due


def test_backend_conforms_and_discovers_the_studio() -> None:
    backend = SimBackend(3)
    assert isinstance(backend, CameraBackend) and backend.name == "sim"
    found = backend.discover()
    assert [(i.serial, i.user_id) for i in found] == [
        ("SIM-0001", "cam_1"),
        ("SIM-0002", "cam_2"),
        ("SIM-0003", "cam_3"),
    ]
    assert {i.backend for i in found} == {"sim"}
    assert len(SimBackend().discover()) == 62  # the paper's studio by default


def test_open_unknown_camera_lists_what_was_found() -> None:
    backend = SimBackend(2)
    with pytest.raises(
        CameraNotFound,
        match=r"^sim: no camera with serial or user id 'cam_9'; found: SIM-0001 \(cam_1\), SIM-0002 \(cam_2\)$",
    ):
        backend.open("cam_9")


def test_open_twice_is_refused_until_closed() -> None:
    backend = SimBackend(1)
    camera = backend.open("SIM-0001")
    with pytest.raises(
        CameraError, match=r"^sim camera SIM-0001 \(cam_1\) is already open: close it first$"
    ):
        backend.open("cam_1")
    camera.close()
    backend.open("cam_1").close()


def test_frames_arrive_only_on_pulses_with_modelled_times() -> None:
    with manual_studio() as (bus, backend):
        camera = started(backend, "cam_2")
        bus.arm()
        bus.advance_time_ns(SETTLE_NS)  # armed but not started: nothing
        assert camera.try_fetch() is None
        t0 = bus.clock.now_ns()
        bus.start()
        bus.advance(3)
        bus.advance_time_ns(SETTLE_NS)
        records = drain(camera, camera_index=1)
        assert [r.frame_id for r in records] == [1, 2, 3]
        assert [r.exposure_index for r in records] == [0, 1, 2]
        assert [r.device_timestamp_ns for r in records] == [pulse_time_ns(t0, k) for k in range(3)]
        assert [r.host_receive_ns for r in records] == [
            pulse_time_ns(t0, k) + EXPOSURE_NS + LATENCY_NS for k in range(3)
        ]
        assert {r.status for r in records} == {FrameStatus.COMPLETE}
        camera.close()


def test_a_frame_is_not_there_before_its_host_receive_time() -> None:
    with manual_studio() as (bus, backend):
        camera = started(backend, "cam_1")
        bus.arm()
        bus.start()
        bus.advance(1)
        assert camera.try_fetch() is None
        with pytest.raises(
            FetchTimeout, match=r"^sim camera SIM-0001 \(cam_1\): no frame within 0 s$"
        ):
            camera.fetch(0.0)
        bus.clock.advance_ns(EXPOSURE_NS + LATENCY_NS)
        assert [r.frame_id for r in drain(camera, 0)] == [1]
        camera.close()


def test_unstarted_camera_ignores_pulses_and_fetch_is_a_state_error() -> None:
    with manual_studio() as (bus, backend):
        camera = backend.open("cam_1")
        camera.configure(SETTINGS)
        bus.arm()
        bus.start()
        bus.advance(3)
        with pytest.raises(
            CameraStateError,
            match=r"^camera SIM-0001 \(cam_1\): cannot fetch while configured \(only while streaming\)$",
        ):
            camera.try_fetch()
        camera.start()
        bus.advance(1)
        bus.advance_time_ns(SETTLE_NS)
        assert [(r.frame_id, r.exposure_index) for r in drain(camera, 0)] == [(1, 3)]
        camera.close()


def test_free_run_ignores_pulses_and_ticks_at_its_frame_rate() -> None:
    with manual_studio() as (bus, backend):
        free = dataclasses.replace(SETTINGS, trigger_mode=TriggerMode.OFF, frame_rate_hz=10.0)
        camera = started(backend, "cam_1", free)
        bus.arm()
        bus.start()
        bus.advance_time_ns(1_000_000_000)  # 31 pulses, ignored; 11 ticks, 10 of them arrived
        records = drain(camera, 0)
        assert [r.frame_id for r in records] == list(range(1, 11))
        assert set(np.diff([r.device_timestamp_ns for r in records])) == {100_000_000}
        camera.close()


@pytest.mark.parametrize(
    ("bits", "start", "expected"),
    [(16, 65533, [65533, 65534, 65535, 1, 2]), (64, 65533, [65533, 65534, 65535, 65536, 65537])],
)
def test_frame_counter_wraps_to_one_never_zero(bits: int, start: int, expected: list[int]) -> None:
    model = dataclasses.replace(SMALL_MODEL, counter_bits=bits, counter_start=start)
    with manual_studio(model=model) as (bus, backend):
        camera = started(backend, "cam_1")
        bus.arm()
        bus.start()
        bus.advance(5)
        bus.advance_time_ns(SETTLE_NS)
        ids = [r.frame_id for r in drain(camera, 0)]
        assert ids == expected
        assert [frames_lost_between(a, b) for a, b in itertools.pairwise(ids)] == [0] * 4
        camera.close()


def test_device_clock_offset_and_drift_show_in_timestamps() -> None:
    offset_ns, ppm = 5_000_000_000, 50.0
    spec = SimCameraSpec(
        "SIM-0001", "cam_1", 0, clock_offset_ns=offset_ns, clock_drift_ppm=ppm, model=SMALL_MODEL
    )
    with manual_studio(cameras=[spec]) as (bus, backend):
        camera = started(backend, "cam_1")
        bus.arm()
        t0 = bus.clock.now_ns()
        bus.start()
        bus.advance(4)
        bus.advance_time_ns(SETTLE_NS)
        stamps = [r.device_timestamp_ns for r in drain(camera, 0)]
        true_ns = [pulse_time_ns(t0, k) for k in range(4)]
        assert stamps == [offset_ns + t + round(t * ppm * 1e-6) for t in true_ns]
        # the device's period is longer by 50 ppm than the true one (±1 ns rounding)
        gaps = np.diff(stamps) - np.diff(true_ns)
        assert np.all(np.abs(gaps - np.diff(true_ns) * ppm * 1e-6) <= 1)
        camera.close()


def test_studio_cameras_have_their_own_seeded_clocks() -> None:
    specs = studio_camera_specs(4, clock_seed=7)
    again = studio_camera_specs(4, clock_seed=7)
    assert specs == again
    assert len({s.clock_offset_ns for s in specs}) == 4
    assert all(abs(s.clock_drift_ppm) <= 20 for s in specs)
    assert {
        (s.clock_offset_ns, s.clock_drift_ppm) for s in studio_camera_specs(3, clock_seed=None)
    } == {(0, 0.0)}


def test_falling_edge_exposes_after_the_high_time() -> None:
    with manual_studio() as (bus, backend):
        falling = dataclasses.replace(SETTINGS, trigger_activation=TriggerActivation.FALLING_EDGE)
        camera = started(backend, "cam_1", falling)
        bus.arm()
        t0 = bus.clock.now_ns()
        bus.start()
        bus.advance(2)
        bus.advance_time_ns(SETTLE_NS)
        half_period_ns = round(0.5 * 1e9 / RATE_HZ)
        stamps = [r.device_timestamp_ns for r in drain(camera, 0)]
        assert stamps == [pulse_time_ns(t0, k) + half_period_ns for k in range(2)]
        camera.close()


def test_bounded_queue_loses_frames_once_every_buffer_is_taken() -> None:
    with manual_studio() as (bus, backend):
        camera = started(backend, "cam_1", dataclasses.replace(SETTINGS, n_buffers=4))
        bus.arm()
        bus.start()
        bus.advance(2)
        bus.advance_time_ns(SETTLE_NS)
        held = [camera.fetch(0.0), camera.fetch(0.0)]  # two buffers out with the caller
        bus.advance(6)
        bus.advance_time_ns(SETTLE_NS)
        assert [r.frame_id for r in drain(camera, 0)] == [3, 4]  # 5..8 found no buffer
        assert camera.device_counters().lost_no_buffer == 4
        for frame in held:
            frame.release()
        bus.advance(1)
        bus.advance_time_ns(SETTLE_NS)
        assert [r.frame_id for r in drain(camera, 0)] == [9]
        camera.close()


def test_released_buffers_are_reused() -> None:
    with manual_studio() as (bus, backend):
        camera = started(backend, "cam_1", dataclasses.replace(SETTINGS, n_buffers=2))
        bus.arm()
        bus.start()
        ids = []
        for _ in range(10):
            bus.advance(1)
            bus.advance_time_ns(SETTLE_NS)
            ids += [r.frame_id for r in drain(camera, 0)]
        assert ids == list(range(1, 11))
        assert camera.device_counters().lost_no_buffer == 0
        camera.close()


def test_camera_busy_with_a_long_exposure_misses_every_other_pulse() -> None:
    with manual_studio() as (bus, backend):
        camera = started(backend, "cam_1", dataclasses.replace(SETTINGS, exposure_us=25_000.0))
        bus.arm()
        bus.start()
        bus.advance(6)
        bus.advance_time_ns(SETTLE_NS)
        records = drain(camera, 0)
        assert [(r.frame_id, r.exposure_index) for r in records] == [(1, 0), (2, 2), (3, 4)]
        assert camera.device_counters().missed_pulses == 3
        assert camera.preflight(RATE_HZ).problems[0].startswith("exposure plus readout (37000 µs)")
        camera.close()


def test_stop_flushes_and_restart_continues_the_counter() -> None:
    with manual_studio() as (bus, backend):
        camera = started(backend, "cam_1")
        bus.arm()
        bus.start()
        bus.advance(2)
        bus.advance_time_ns(SETTLE_NS)
        stale = camera.fetch(0.0)
        camera.stop()
        stale.release()  # a frame of the stopped acquisition: harmless
        camera.start()
        bus.advance(1)
        bus.advance_time_ns(SETTLE_NS)
        assert [r.frame_id for r in drain(camera, 0)] == [3]
        camera.close()


def test_pattern_mode_serves_every_eight_bit_format() -> None:
    with manual_studio(n_cameras=3) as (bus, backend):
        for index, fmt in enumerate((PixelFormat.MONO8, PixelFormat.BAYER_RG8, PixelFormat.RGB8)):
            camera = started(
                backend, f"cam_{index + 1}", dataclasses.replace(SETTINGS, pixel_format=fmt)
            )
            bus.arm()
            bus.start()
            bus.advance(1)
            bus.advance_time_ns(SETTLE_NS)
            with camera.fetch(0.0) as frame:
                assert frame.pixel_format is fmt
                assert frame.pixels.shape == ((48, 64, 3) if fmt is PixelFormat.RGB8 else (48, 64))
                assert not frame.pixels.flags.writeable
            bus.stop()
            camera.close()


class ConstantSource:
    """A fixed-scene FrameSource: each exposure is filled with its index."""

    width, height, pixel_format = 32, 16, PixelFormat.MONO8

    def frame(self, camera_index: int, exposure_index: int) -> np.ndarray:
        return np.full((self.height, self.width), exposure_index + 10 * camera_index, np.uint8)


def test_a_given_frame_source_supplies_the_pixels_and_fixes_size_and_format() -> None:
    source = ConstantSource()
    settings = CameraSettings(width=32, height=16, exposure_us=EXPOSURE_US)
    with manual_studio(source=source) as (bus, backend):
        camera = backend.open("cam_2")
        with pytest.raises(
            ConfigurationRefused,
            match=r"^sim camera SIM-0002 \(cam_2\): PixelFormat 'RGB8' refused: expected one of Mono8$",
        ):
            camera.configure(dataclasses.replace(settings, pixel_format=PixelFormat.RGB8))
        camera.configure(settings)
        camera.start()
        bus.arm()
        bus.start()
        bus.advance(2)
        bus.advance_time_ns(SETTLE_NS)
        values = []
        while (frame := camera.try_fetch()) is not None:
            with frame:
                values.append(int(frame.pixels[0, 0]))
        assert values == [10, 11]
        camera.close()


REFUSALS = [
    ({"width": 640}, r"Width 640 refused: expected 64 \(the full sensor; no ROI\)"),
    ({"offset_y": 8}, r"OffsetY 8 refused: expected 0 \(the full sensor; no ROI\)"),
    (
        {"pixel_format": PixelFormat.MONO12P},
        r"PixelFormat 'Mono12p' refused: expected one of Mono8, BayerRG8, RGB8",
    ),
    ({"exposure_us": 5.0}, r"ExposureTime 5\.0 refused: expected 10\.\.30000 us"),
    ({"gain_db": 60.0}, r"Gain 60\.0 refused: expected 0\.\.47 dB"),
    (
        {"trigger_mode": TriggerMode.OFF, "frame_rate_hz": 80.0},
        r"AcquisitionFrameRate 80\.0 refused: expected <= 71\.43 Hz at ExposureTime 2000 us",
    ),
    ({"n_buffers": 5000}, r"StreamBufferCount 5000 refused: expected <= 1024"),
]


@pytest.mark.parametrize(("change", "message"), REFUSALS)
def test_configure_refuses_out_of_range_settings_naming_camera_and_feature(
    change: dict[str, object], message: str
) -> None:
    with manual_studio() as (_bus, backend):
        camera = backend.open("cam_1")
        with pytest.raises(
            ConfigurationRefused, match=rf"^sim camera SIM-0001 \(cam_1\): {message}$"
        ):
            camera.configure(dataclasses.replace(SETTINGS, **change))
        assert camera.settings == CameraSettings(width=64, height=48)  # nothing written
        camera.close()


def test_configure_while_streaming_is_a_state_error() -> None:
    with manual_studio() as (_bus, backend):
        camera = started(backend, "cam_1")
        with pytest.raises(
            CameraStateError, match=r"^camera SIM-0001 \(cam_1\): cannot configure while streaming"
        ):
            camera.configure(SETTINGS)
        camera.close()


def test_preflight_judges_timing_wiring_and_link() -> None:
    with manual_studio() as (_bus, backend):
        camera = backend.open("cam_1")
        camera.configure(SETTINGS)
        assert camera.preflight(RATE_HZ).ok
        assert camera.preflight(RATE_HZ).camera_id == "SIM-0001"
        assert camera.preflight(100.0).problems == (
            "exposure plus readout (14000 µs) does not fit the trigger period (10000 µs at 100 Hz)",
        )
        camera.configure(dataclasses.replace(SETTINGS, trigger_source=TriggerSource.LINE1))
        assert camera.preflight(RATE_HZ).problems == (
            "TriggerSource Line1 is not wired: the simulated trigger drives Line0",
        )
        camera.close()
    unwired = SimBackend(1, model=SMALL_MODEL).open("cam_1")
    unwired.configure(SETTINGS)
    assert unwired.preflight(RATE_HZ).problems == (UNWIRED_LINE0,)
    unwired.close()
    full_size = SimBackend(1).open("cam_1")
    full_size.configure(CameraSettings(pixel_format=PixelFormat.RGB8))
    assert full_size.preflight(RATE_HZ).problems[-1] == (
        "the stream (944 Mbit/s) exceeds 90% of the 1000 Mbit/s link"
    )
    full_size.close()


def test_pattern_of_the_backend_is_shared_between_cameras() -> None:
    with manual_studio() as (bus, backend):
        first, second = started(backend, "cam_1"), started(backend, "cam_2")
        bus.arm()
        bus.start()
        bus.advance(1)
        bus.advance_time_ns(SETTLE_NS)
        with first.fetch(0.0) as a, second.fetch(0.0) as b:
            assert np.shares_memory(a.pixels, b.pixels)  # views of one precomputed array
            assert not np.array_equal(a.pixels, b.pixels)
            assert PatternSource(64, 48, PixelFormat.MONO8, 2).verify_pattern(b.pixels, 1, 0)
        first.close()
        second.close()


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (
            lambda: SimDeviceModel(counter_bits=4),
            r"sim device counter_bits must be within 8\.\.64, got 4",
        ),
        (
            lambda: SimDeviceModel(counter_start=0),
            r"sim device counter_start must be within 1\.\.65535, got 0",
        ),
        (lambda: SimDeviceModel(readout_us=-1.0), r"sim device readout_us must be >= 0, got -1\.0"),
        (lambda: SimBackend(0), r"sim studio n_cameras must be an integer >= 1, got 0"),
        (
            lambda: SimBackend(cameras=[SimCameraSpec("A", "x", 0), SimCameraSpec("A", "y", 1)]),
            r"sim backend cameras must have unique serials, repeated: \['A'\]",
        ),
        (
            lambda: studio_camera_specs(2, faults={"SIM-0001": FaultPlan(), "cam_1": FaultPlan()}),
            r"sim studio faults name camera SIM-0001 twice: as 'SIM-0001' and 'cam_1'",
        ),
    ],
)
def test_bad_device_and_studio_definitions_are_refused(make: object, message: str) -> None:
    with pytest.raises(ValueError, match=rf"^{message}$"):
        make()  # type: ignore[operator]
