"""Injected faults: each one shows in the delivered metadata; chance is seeded and repeatable."""

from __future__ import annotations

import dataclasses
import itertools
import threading

import numpy as np
import pytest
from sim_studio_helpers import (
    EXPOSURE_US,
    RATE_HZ,
    SETTINGS,
    SMALL_MODEL,
    FrameRecord,
    drain,
    manual_studio,
    pulse_time_ns,
    started,
)

from acquisition.cameras.frame_ids import frames_lost_between
from acquisition.cameras.frame_source import PatternSource
from acquisition.cameras.protocol import CameraNotFound, DeviceLost, FrameStatus, PixelFormat
from acquisition.cameras.sim import SimCameraCounters
from acquisition.cameras.sim_faults import (
    DEFAULT_DURATIONS_MS,
    Fault,
    FaultKind,
    FaultPlan,
    uniform_draw,
)

PERIOD_NS = round(1e9 / RATE_HZ)
ARRIVAL_NS = round(EXPOSURE_US * 1e3 + SMALL_MODEL.transfer_latency_us * 1e3)


def run_camera(
    plan: FaultPlan, n_pulses: int, n_buffers: int = 64, tail_ns: int = 0
) -> tuple[list[FrameRecord], int]:
    """Pulse a camera with ``plan`` ``n_pulses`` times (fetching nothing until the end); return frames and t0."""
    with manual_studio(faults={"cam_1": plan}) as (bus, backend):
        camera = started(backend, "cam_1", dataclasses.replace(SETTINGS, n_buffers=n_buffers))
        bus.arm()
        t0 = bus.clock.now_ns()
        bus.start()
        bus.advance(n_pulses)
        bus.advance_time_ns(tail_ns or PERIOD_NS - 1)
        records = drain(camera, 0)
        camera.close()
    return records, t0


def lost_between(records: list[FrameRecord]) -> list[int]:
    ids = [r.frame_id for r in records]
    return [frames_lost_between(a, b) for a, b in itertools.pairwise(ids)]


def test_no_faults_gives_a_gap_free_stream() -> None:
    records, t0 = run_camera(FaultPlan(), 6)
    assert [r.frame_id for r in records] == [1, 2, 3, 4, 5, 6]
    assert [r.device_timestamp_ns for r in records] == [pulse_time_ns(t0, k) for k in range(6)]


def test_lost_in_transport_skips_a_frame_id() -> None:
    records, _ = run_camera(FaultPlan({2: Fault(FaultKind.LOST_IN_TRANSPORT)}), 5)
    assert [(r.frame_id, r.exposure_index) for r in records] == [(1, 0), (2, 1), (4, 3), (5, 4)]
    assert lost_between(records) == [0, 1, 0]


def test_missed_pulse_keeps_the_counter_and_doubles_the_timestamp_gap() -> None:
    records, _ = run_camera(FaultPlan({2: Fault(FaultKind.MISSED_PULSE)}), 5)
    assert [(r.frame_id, r.exposure_index) for r in records] == [(1, 0), (2, 1), (3, 3), (4, 4)]
    assert lost_between(records) == [0, 0, 0]
    gaps = np.diff([r.device_timestamp_ns for r in records])
    assert [round(g / PERIOD_NS) for g in gaps] == [1, 2, 1]


def test_late_delivery_delays_the_host_time_and_keeps_order() -> None:
    late_ms = 50.0
    records, t0 = run_camera(FaultPlan({1: Fault(FaultKind.LATE_DELIVERY, late_ms)}), 5)
    host = [r.host_receive_ns for r in records]
    nominal = [pulse_time_ns(t0, k) + ARRIVAL_NS for k in range(5)]
    assert [r.frame_id for r in records] == [1, 2, 3, 4, 5]
    assert host[1] == nominal[1] + round(late_ms * 1e6)
    assert host[2] == host[1]  # frame 3 was due earlier but arrives behind frame 2
    assert host[3:] == nominal[3:]
    assert host == sorted(host)


def test_duplicated_delivery_repeats_the_frame() -> None:
    records, _ = run_camera(FaultPlan({2: Fault(FaultKind.DUPLICATE_DELIVERY)}), 4)
    assert [r.frame_id for r in records] == [1, 2, 3, 3, 4]
    assert records[2].device_timestamp_ns == records[3].device_timestamp_ns
    assert records[3].host_receive_ns > records[2].host_receive_ns


def test_stall_holds_delivery_then_the_backlog_arrives_at_once() -> None:
    stall_ms = 100.0
    records, t0 = run_camera(FaultPlan({1: Fault(FaultKind.STALL, stall_ms)}), 8)
    host = [r.host_receive_ns for r in records]
    stall_end = pulse_time_ns(t0, 1) + ARRIVAL_NS + round(stall_ms * 1e6)
    assert [r.frame_id for r in records] == list(range(1, 9))
    assert host[0] == pulse_time_ns(t0, 0) + ARRIVAL_NS
    assert host[1:5] == [stall_end] * 4  # frames 2..5 were due during the stall
    assert host[5] == pulse_time_ns(t0, 5) + ARRIVAL_NS


def test_stall_overflowing_the_queue_loses_frames() -> None:
    records, _ = run_camera(FaultPlan({1: Fault(FaultKind.STALL, 100.0)}), 8, n_buffers=3)
    # nothing fetched meanwhile: frame 1 is queued; the backlog 2..5 finds two free buffers
    assert [r.frame_id for r in records] == [1, 2, 3]
    assert lost_between(records) == [0, 0]


def test_stall_backlog_into_a_small_queue_while_fetching_shows_a_gap() -> None:
    with manual_studio(faults={"cam_1": FaultPlan({1: Fault(FaultKind.STALL, 200.0)})}) as (
        bus,
        backend,
    ):
        camera = started(backend, "cam_1", dataclasses.replace(SETTINGS, n_buffers=3))
        bus.arm()
        bus.start()
        records: list[FrameRecord] = []
        for _ in range(12):  # the caller keeps up, but 7 frames arrive in one burst
            bus.advance(1)
            bus.advance_time_ns(PERIOD_NS - 1)
            records += drain(camera, 0)
        lost = camera.device_counters().lost_no_buffer
        health = camera.health()
        camera.close()
    assert lost == 4
    assert sum(lost_between(records)) == 4 and max(lost_between(records)) == 4
    # the health snapshot sees the same four from the frame-id gap alone
    assert (health.frames_lost, health.frames_delivered) == (4, len(records))
    assert health.last_frame_id == records[-1].frame_id


def test_incomplete_frame_arrives_in_order_with_its_second_half_missing() -> None:
    with manual_studio(faults={"cam_1": FaultPlan({1: Fault(FaultKind.INCOMPLETE)})}) as (
        bus,
        backend,
    ):
        camera = started(backend, "cam_1")
        bus.arm()
        bus.start()
        bus.advance(3)
        bus.advance_time_ns(PERIOD_NS - 1)
        delivered = []
        while (frame := camera.try_fetch()) is not None:
            with frame:
                delivered.append((frame.frame_id, frame.status, frame.pixels.copy()))
        camera.close()
    assert [(i, s) for i, s, _ in delivered] == [
        (1, FrameStatus.COMPLETE),
        (2, FrameStatus.INCOMPLETE),
        (3, FrameStatus.COMPLETE),
    ]
    partial = delivered[1][2]
    expected = PatternSource(64, 48, PixelFormat.MONO8, 2).frame(0, 1)
    np.testing.assert_array_equal(partial[:24], expected[:24])
    assert not partial[24:].any()


def test_disconnect_raises_device_lost_then_reconnect_resets_the_counter() -> None:
    absent_ms = 200.0
    plan = FaultPlan({3: Fault(FaultKind.DISCONNECT, absent_ms)})
    model = dataclasses.replace(SMALL_MODEL, counter_start=100)
    with manual_studio(faults={"cam_1": plan}, model=model) as (bus, backend):
        camera = started(backend, "cam_1")
        bus.arm()
        bus.start()
        bus.advance(3)
        bus.advance_time_ns(PERIOD_NS - 1)
        assert [r.frame_id for r in drain(camera, 0)] == [100, 101, 102]
        bus.advance(1)  # pulse 3: the cable is pulled
        with pytest.raises(
            DeviceLost,
            match=r"^sim camera SIM-0001 \(cam_1\) is disconnected: cannot fetch; close and reopen it$",
        ):
            camera.fetch(1.0)
        camera.stop()
        camera.close()
        assert "SIM-0001" not in [info.serial for info in backend.discover()]
        with pytest.raises(
            CameraNotFound,
            match=r"^sim: no camera with serial or user id 'cam_1'; found: SIM-0002 \(cam_2\)$",
        ):
            backend.open("cam_1")
        bus.advance_time_ns(round(absent_ms * 1e6))
        again = started(backend, "cam_1")
        bus.advance(2)
        bus.advance_time_ns(PERIOD_NS - 1)
        records = drain(again, 0)
        again.close()
    assert [r.frame_id for r in records] == [100, 101]  # counter reset like a power-cycled camera


def test_disconnect_wakes_a_waiting_fetch_promptly() -> None:
    plan = FaultPlan({0: Fault(FaultKind.DISCONNECT)})
    with manual_studio(faults={"cam_1": plan}) as (bus, backend):
        camera = started(backend, "cam_1")
        bus.arm()
        bus.start()
        raised: list[BaseException] = []
        waiting = threading.Event()

        def fetch_in_background() -> None:
            waiting.set()
            try:
                camera.fetch(30.0)
            except DeviceLost as exc:
                raised.append(exc)

        fetcher = threading.Thread(target=fetch_in_background)
        fetcher.start()
        assert waiting.wait(10.0)
        bus.advance(1)
        fetcher.join(20.0)  # far below the 30 s timeout: it was woken, not timed out
        assert not fetcher.is_alive() and len(raised) == 1
        camera.close()


def test_seeded_faults_are_repeatable_and_seed_dependent() -> None:
    chances = {
        FaultKind.LOST_IN_TRANSPORT: 0.2,
        FaultKind.MISSED_PULSE: 0.1,
        FaultKind.DUPLICATE_DELIVERY: 0.1,
    }
    first, _ = run_camera(FaultPlan(probabilities=chances, seed=11), 60)
    second, _ = run_camera(FaultPlan(probabilities=chances, seed=11), 60)
    other, _ = run_camera(FaultPlan(probabilities=chances, seed=12), 60)
    assert first == second
    assert first != other
    ids = [r.frame_id for r in first]
    assert sum(lost_between([r for i, r in enumerate(first) if i == 0 or ids[i] != ids[i - 1]])) > 0
    assert len(ids) > len(set(ids))  # some duplicates were drawn too


def test_drawn_fault_rate_matches_the_probability() -> None:
    plan = FaultPlan(probabilities={FaultKind.LOST_IN_TRANSPORT: 0.1}, seed=3)
    struck = sum(bool(plan.faults_at(k, stream=2)) for k in range(10_000))
    assert 900 <= struck <= 1100
    assert [plan.faults_at(k, 2) for k in range(50)] == [plan.faults_at(k, 2) for k in range(50)]
    assert [plan.faults_at(k, 2) for k in range(50)] != [plan.faults_at(k, 3) for k in range(50)]


def test_drawn_faults_take_default_or_given_durations() -> None:
    plan = FaultPlan(
        probabilities={FaultKind.STALL: 1.0, FaultKind.LATE_DELIVERY: 1.0},
        durations_ms={FaultKind.STALL: 40.0},
    )
    assert set(plan.faults_at(0)) == {
        Fault(FaultKind.STALL, 40.0),
        Fault(FaultKind.LATE_DELIVERY, DEFAULT_DURATIONS_MS[FaultKind.LATE_DELIVERY]),
    }


def test_schedule_and_chance_combine() -> None:
    plan = FaultPlan(
        {5: [Fault(FaultKind.LATE_DELIVERY, 5.0), Fault(FaultKind.DUPLICATE_DELIVERY)]}
    )
    assert plan.faults_at(5) == (
        Fault(FaultKind.LATE_DELIVERY, 5.0),
        Fault(FaultKind.DUPLICATE_DELIVERY),
    )
    assert plan.faults_at(4) == ()
    assert FaultPlan().empty and not plan.empty


def test_uniform_draw_is_in_the_unit_interval() -> None:
    draws = [uniform_draw(1, 2, k, FaultKind.STALL) for k in range(2000)]
    assert min(draws) >= 0.0 and max(draws) < 1.0
    assert 0.45 < float(np.mean(draws)) < 0.55


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (
            lambda: Fault(FaultKind.LATE_DELIVERY),
            r"fault late_delivery needs duration_ms > 0, got 0\.0",
        ),
        (
            lambda: Fault(FaultKind.DISCONNECT, -1.0),
            r"fault disconnect needs duration_ms >= 0, got -1\.0",
        ),
        (
            lambda: Fault(FaultKind.LOST_IN_TRANSPORT, 5.0),
            r"fault lost_in_transport takes no duration_ms, got 5\.0",
        ),
        (lambda: Fault("stall", 5.0), r"fault kind must be a FaultKind, got 'stall'"),
        (
            lambda: FaultPlan({-1: Fault(FaultKind.MISSED_PULSE)}),
            r"fault schedule index must be an integer >= 0, got -1",
        ),
        (
            lambda: FaultPlan({1: "lost"}),
            r"fault schedule at 1 must be a Fault or a list of Faults, got 'lost'",
        ),
        (
            lambda: FaultPlan(probabilities={FaultKind.STALL: 1.5}),
            r"fault probability of stall must be within \[0, 1\], got 1\.5",
        ),
        (
            lambda: FaultPlan(
                probabilities={FaultKind.STALL: 0.5}, durations_ms={FaultKind.STALL: 0.0}
            ),
            r"fault stall needs duration_ms > 0, got 0\.0",
        ),
    ],
)
def test_bad_fault_settings_are_refused(make: object, message: str) -> None:
    with pytest.raises(ValueError, match=rf"^{message}$"):
        make()  # type: ignore[operator]


def test_faults_for_unknown_cameras_are_refused() -> None:
    with (
        pytest.raises(ValueError, match=r"^sim studio faults name unknown cameras: \['cam_7'\]$"),
        manual_studio(faults={"cam_7": FaultPlan()}),
    ):
        pass


def test_counters_account_for_every_fault() -> None:
    plan = FaultPlan(
        {
            1: Fault(FaultKind.LOST_IN_TRANSPORT),
            2: Fault(FaultKind.MISSED_PULSE),
            3: Fault(FaultKind.DUPLICATE_DELIVERY),
            4: Fault(FaultKind.INCOMPLETE),
        }
    )
    with manual_studio(faults={"cam_1": plan}) as (bus, backend):
        camera = started(backend, "cam_1")
        bus.arm()
        bus.start()
        bus.advance(6)
        bus.advance_time_ns(PERIOD_NS - 1)
        statuses = []
        while (frame := camera.try_fetch()) is not None:
            with frame:
                statuses.append(frame.status)
        assert (
            statuses.count(FrameStatus.COMPLETE) == 4
            and statuses.count(FrameStatus.INCOMPLETE) == 1
        )
        counters = camera.device_counters()
        camera.disconnect()
        assert camera.device_counters() == counters  # kept after the device is lost
        camera.close()
    assert counters == SimCameraCounters(
        exposures=5, missed_pulses=1, lost_in_transport=1, duplicated=1, incomplete=1, delivered=5
    )
