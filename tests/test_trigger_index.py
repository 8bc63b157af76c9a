"""Trigger-index assignment in accelerated time: ground truth known, zero misfiled frames."""

from __future__ import annotations

import numpy as np
import pytest
from sync_streams import PERIOD_NS, make_stream, run_stream

from acquisition.local_server import (
    AlarmKind,
    Basis,
    Decision,
    DeviceClockFit,
    Gap,
    GapKind,
    PulseTimeline,
    SyncAlarm,
    TriggerIndexAssigner,
    receive_latency_ns,
)

T0 = 10_000_000_000
P = PERIOD_NS
LAT = 6_000_000  # expected pulse-to-receive latency given to the assigner


def assigner(camera: str = "cam_1", **kw) -> TriggerIndexAssigner:
    kw.setdefault("receive_latency_ns", LAT)
    return TriggerIndexAssigner(camera, PulseTimeline(T0, P), **kw)


def edge(k: int) -> int:
    return T0 + round(k * P)


def ts_of(k: int, offset: int = 5_000_000_000, ppm: float = 100.0) -> int:
    t = edge(k)
    return offset + t + round(t * ppm * 1e-6)


def feed(a: TriggerIndexAssigner, frames):
    """frames: (frame_id, true pulse, extra delay ns); returns the assignments."""
    return [a.assign(fid, ts_of(k), edge(k) + 5_500_000 + delay) for fid, k, delay in frames]


def index_sets(gaps: list[Gap]) -> dict[GapKind, set[int]]:
    out: dict[GapKind, set[int]] = {kind: set() for kind in GapKind}
    for g in gaps:
        out[g.kind].update(range(g.first_index, g.last_index + 1))
    return out


def check_against_truth(stream, out, gaps, n_pulses):
    index = np.array([-1 if a.index is None else a.index for a in out])
    decision = np.array([a.decision.value for a in out])
    assert np.sum(index != stream.true_index) == 0  # zero frames under a wrong index
    assert not np.any(decision == Decision.UNASSIGNABLE.value)
    assert np.all(decision[stream.duplicate] == Decision.DUPLICATE.value)
    originals = ~stream.duplicate
    assert np.all(decision[originals & stream.very_late] == Decision.LATE.value)
    assert np.all(decision[originals & ~stream.very_late] == Decision.FILED.value)
    filed = set(stream.true_index[decision == Decision.FILED.value].tolist())
    sets = index_sets(gaps)
    covered = set().union(*sets.values())
    assert covered == set(range(n_pulses)) - filed  # every unfiled index has exactly one gap...
    assert sum(g.length for g in gaps) == len(covered)  # ...and no index has two
    missed, lost, gone = (
        set(stream.missed.tolist()),
        set(stream.lost.tolist()),
        set(stream.disconnected.tolist()),
    )
    very_late = set(stream.true_index[stream.very_late].tolist())
    assert sets[GapKind.MISSED_PULSE] <= missed
    assert sets[GapKind.TRANSPORT_LOSS] <= lost | very_late
    assert sets[GapKind.MIXED] <= missed | lost | very_late
    assert sets[GapKind.DISCONNECTED] >= gone
    assert sets[GapKind.DISCONNECTED] <= gone | missed | lost | very_late
    for g in gaps:
        if g.kind in (GapKind.MISSED_PULSE, GapKind.TRANSPORT_LOSS, GapKind.MIXED):
            assert g.frames_lost + g.pulses_missed == g.length
            assert g.before_frame_id is not None and g.after_frame_id is not None


@pytest.mark.parametrize("drift_ppm", [100.0, -100.0])
def test_200k_frames_with_drift_wraps_faults_and_a_reconnect_are_all_filed_right(drift_ppm):
    n = 200_000
    stream = make_stream(
        n, seed=7 if drift_ppm > 0 else 8, drift_ppm=drift_ppm,
        reconnects=((120_000, 90), (160_000, 30)), late_anchor_ns=35_000_000,
    )  # fmt: skip
    assert stream.wraps >= 3 and len(stream.frame_id) >= 100_000
    assert len(stream.missed) > 100 and len(stream.lost) > 100 and stream.duplicate.sum() > 50
    assert np.sum(np.diff(stream.true_index) < 0) > 100  # out-of-order deliveries
    a = assigner()
    out, gaps = run_stream(a, stream)
    gaps += a.finish(n)
    check_against_truth(stream, out, gaps, n)
    snap = a.snapshot()
    assert snap.drift_ppm == pytest.approx(drift_ppm, abs=1.0)
    assert snap.reanchors == 2 and snap.basis is Basis.TIMESTAMP
    shifted = [al for x in out for al in x.alarms if al.kind is AlarmKind.ANCHOR_SHIFT]
    assert len(shifted) == 2  # both reconnects' first frames came 35 ms late and were refiled
    assert (
        snap.pulses_missed >= len(stream.missed) - 2
    )  # missed pulses next to a loss may count as mixed


def test_frame_id_basis_without_timestamps_files_100k_frames_right_when_no_pulse_is_missed():
    n = 120_000
    stream = make_stream(
        n,
        seed=11,
        timestamps=False,
        p_missed=0.0,
        reconnects=((70_000, 45),),
        late_anchor_ns=35_000_000,
    )
    assert stream.wraps >= 1
    a = assigner("viky")
    out, gaps = run_stream(a, stream)
    gaps += a.finish(n)
    check_against_truth(stream, out, gaps, n)
    assert a.snapshot().basis is Basis.FRAME_ID


def test_frame_id_basis_infers_missed_pulses_from_receive_times_and_refiles_the_frames_between():
    stream = make_stream(30_000, seed=3, timestamps=False, p_missed=0.001, p_very_late=0.0)
    a = assigner("viky", confirm_frames=3)
    out, gaps = run_stream(a, stream)
    gaps += a.finish(30_000)
    index = np.array([x.index for x in out])
    inferred = [al for x in out for al in x.alarms if al.kind is AlarmKind.MISSED_PULSE_INFERRED]
    assert len(inferred) == len(stream.missed) > 10
    assert sum(len(x.refiled) for x in out) == 2 * len(stream.missed)  # confirm_frames - 1 each
    assert int(np.sum(index != stream.true_index)) == 0
    missed = index_sets(gaps)[GapKind.MISSED_PULSE]
    assert missed == set(stream.missed.tolist())


def test_first_frame_anchors_to_the_nearest_pulse_and_later_frames_follow_timestamps():
    a = assigner()
    out = feed(a, [(100, 3, 0), (101, 4, 0), (102, 5, 12_000_000)])  # the third one 12 ms late
    assert [(x.decision, x.index, x.basis) for x in out] == [
        (Decision.FILED, 3, Basis.ANCHOR),
        (Decision.FILED, 4, Basis.TIMESTAMP),
        (Decision.FILED, 5, Basis.TIMESTAMP),
    ]
    assert out[1].lag_ns == 5_500_000
    assert (
        abs(out[1].exposure_ns - edge(4)) < 5_000
    )  # 100 ppm not yet fitted after one period: 3.3 µs
    assert out[0].gaps == ()
    assert [(g.kind, g.first_index, g.last_index, g.after_index) for g in a.finish(6)] == [
        (GapKind.UNDELIVERED, 0, 2, 3)  # before the camera's first frame: cause unknown
    ]
    head = a.snapshot()
    assert head.filed == 3 and head.newest_index == 5


def test_frame_received_before_the_first_pulse_is_unassignable():
    a = assigner()
    x = a.assign(7, 1_000, T0 - 100_000_000)
    assert x.decision is Decision.UNASSIGNABLE and x.index is None
    assert x.reason == "received 100000000 ns before the first pulse"


def test_missed_pulse_and_transport_loss_are_told_apart_with_their_evidence():
    a = assigner(reorder_window=2)
    # pulse 2 missed (id does not skip); pulse 5 exposed as id 105, lost (id skips)
    out = feed(a, [(100, 0, 0), (101, 1, 0), (102, 3, 0), (103, 4, 0), (105, 6, 0), (106, 7, 0)])
    gaps = [g for x in out for g in x.gaps] + list(a.finish(8))
    assert [
        (g.kind, g.first_index, g.last_index, g.frames_lost, g.pulses_missed) for g in gaps
    ] == [
        (GapKind.MISSED_PULSE, 2, 2, 0, 1),
        (GapKind.TRANSPORT_LOSS, 5, 5, 1, 0),
    ]
    missed = gaps[0]
    assert (
        missed.before_index,
        missed.before_frame_id,
        missed.after_index,
        missed.after_frame_id,
    ) == (1, 101, 3, 102)
    assert missed.device_dt_ns == ts_of(3) - ts_of(1) and missed.basis == "timestamp"


def test_a_run_with_both_is_mixed():
    a = assigner(reorder_window=1)
    out = feed(a, [(100, 0, 0), (102, 4, 0)])  # 3 indices, 1 frame lost, 2 pulses missed
    (g,) = [g for x in out for g in x.gaps] + list(a.finish(5))
    assert (g.kind, g.first_index, g.last_index, g.frames_lost, g.pulses_missed) == (
        GapKind.MIXED,
        1,
        3,
        1,
        2,
    )


def test_out_of_order_frame_fills_its_hole_within_the_window_and_later_is_late():
    a = assigner(reorder_window=4)
    out = feed(a, [(100, 0, 0), (102, 2, 0), (103, 3, 0), (101, 1, 3 * round(P))])
    assert out[-1].decision is Decision.FILED and out[-1].index == 1 and out[-1].gaps == ()
    out = feed(a, [(k + 100, k, 0) for k in range(5, 12)] + [(104, 4, 8 * round(P))])
    assert out[-1].decision is Decision.LATE and out[-1].index == 4
    gaps = [g for x in out for g in x.gaps]
    assert [(g.kind, g.first_index) for g in gaps] == [(GapKind.TRANSPORT_LOSS, 4)]


def test_duplicate_delivery_is_flagged_before_and_after_its_index_is_final():
    a = assigner(reorder_window=2)
    out = feed(
        a, [(100, 0, 0), (100, 0, 100_000), (101, 1, 0), (102, 2, 0), (103, 3, 0), (101, 1, 0)]
    )
    assert [x.decision for x in out] == [Decision.FILED, Decision.DUPLICATE] + [
        Decision.FILED
    ] * 3 + [Decision.DUPLICATE]
    assert a.snapshot().duplicates == 2


def test_two_different_frames_on_one_index_collide():
    a = assigner()
    feed(a, [(100, 0, 0), (101, 1, 0)])
    x = a.assign(555, ts_of(1) + 1_000, edge(1) + 5_600_000)
    assert x.decision is Decision.UNASSIGNABLE and x.index == 1
    assert x.reason == "trigger index 1 is already filed with frame id 101 (this one: 555)"
    assert x.alarms[0].kind is AlarmKind.INDEX_COLLISION


def test_off_grid_timestamps_are_unassignable_and_a_clock_jump_reanchors():
    a = assigner(reanchor_after=3)
    feed(a, [(100, 0, 0), (101, 1, 0)])
    half = round(P / 2)
    bad = a.assign(102, ts_of(2) + half, edge(2) + 5_500_000)
    assert bad.decision is Decision.UNASSIGNABLE and bad.alarms[0].kind is AlarmKind.OFF_GRID
    # the device clock restarted (no reconnect): frames 3.. carry timestamps half a period off
    out = [
        a.assign(100 + k, ts_of(k, offset=5_000_000_000 + half), edge(k) + 5_500_000)
        for k in (3, 4)
    ]
    assert out[0].decision is Decision.UNASSIGNABLE  # the second in a row
    assert out[1].decision is Decision.FILED and out[1].index == 4 and out[1].basis is Basis.ANCHOR
    assert [al.kind for al in out[1].alarms] == [AlarmKind.OFF_GRID, AlarmKind.CLOCK_JUMP]
    nxt = a.assign(105, ts_of(5, offset=5_000_000_000 + half), edge(5) + 5_500_000)
    assert nxt.index == 5 and nxt.basis is Basis.TIMESTAMP
    gaps = a.finish(6)
    assert [(g.kind, g.first_index, g.last_index) for g in gaps] == [(GapKind.UNDELIVERED, 2, 3)]
    assert a.snapshot().unassignable == 2


def test_reconnect_reanchors_and_the_missed_interval_is_one_disconnected_gap():
    a = assigner(reorder_window=2)
    feed(a, [(100 + k, k, 0) for k in range(5)])
    gaps = list(a.reanchor())
    # reopened: counter restarts at 1, device clock restarts
    out = [
        a.assign(1 + j, 1_000 + round(j * P), edge(k) + 5_500_000)
        for j, k in enumerate(range(40, 44))
    ]
    assert [x.index for x in out] == [40, 41, 42, 43]
    gaps += [g for x in out for g in x.gaps] + list(a.finish(44))
    (g,) = gaps
    assert (g.kind, g.first_index, g.last_index, g.before_index, g.after_index) == (
        GapKind.DISCONNECTED, 5, 39, 4, 40,
    )  # fmt: skip


def test_finish_closes_the_head_and_tail_as_undelivered():
    a = assigner()
    feed(a, [(100, 3, 0), (101, 4, 0)])
    gaps = a.finish(10)
    assert [(g.kind, g.first_index, g.last_index) for g in gaps] == [
        (GapKind.UNDELIVERED, 0, 2),
        (GapKind.UNDELIVERED, 5, 9),
    ]
    with pytest.raises(RuntimeError, match=r"^camera 'cam_1': assigner already finished$"):
        a.assign(102, ts_of(5), edge(5) + 5_500_000)


def test_trigger_box_count_is_authoritative_and_a_frame_ahead_of_it_raises_an_alarm():
    a = assigner()
    feed(a, [(100 + k, k, 0) for k in range(10)])
    at = edge(9) + 5_600_000
    assert a.check_pulse_count(10, at) == ()
    (alarm,) = a.check_pulse_count(8, at)
    assert (alarm.kind, alarm.trigger_index, alarm.value) == (AlarmKind.PULSE_COUNT, 9, 2.0)
    assert alarm.message == (
        "camera 'cam_1' filed a frame under trigger index 9, but the trigger box had counted "
        "only 8 pulses when it arrived (2 ahead)"
    )


def test_frame_counter_advancing_without_a_pulse_raises_counter_ahead():
    a = assigner(reorder_window=1)
    out = feed(a, [(100, 0, 0), (102, 1, 0), (103, 2, 0)])
    alarms = [al for x in out for al in x.alarms]
    assert [(al.kind, al.trigger_index, al.value) for al in alarms] == [
        (AlarmKind.COUNTER_AHEAD, 1, 1.0)
    ]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"reorder_window": 0}, "^assigner reorder_window must be an integer >= 1, got 0$"),
        (
            {"receive_latency_ns": -1},
            "^assigner receive_latency_ns must be an integer >= 0, got -1$",
        ),
        (
            {"max_residual": 0.5},
            r"^assigner max_residual must be within \(0, 0.5\) periods, got 0.5$",
        ),
        ({"memory": 2}, "^assigner memory must be an integer >= 16, got 2$"),
    ],
)
def test_bad_assigner_settings_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        assigner(**kwargs)


def test_bad_frames_and_counts_are_named():
    a = assigner()
    with pytest.raises(
        ValueError, match=r"^camera 'cam_1': frame id must be an integer >= 0, got -3$"
    ):
        a.assign(-3, None, T0)
    with pytest.raises(
        ValueError, match=r"^camera 'cam_1': device timestamp must be >= 0 ns or None, got -5$"
    ):
        a.assign(1, -5, T0)
    with pytest.raises(ValueError, match=r"^pulse count must be an integer >= 0, got -1$"):
        a.check_pulse_count(-1, T0)
    with pytest.raises(ValueError, match=r"^pulses_emitted must be an integer >= 0, got 1.5$"):
        a.finish(1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^camera must be a non-empty string, got ''$"):
        TriggerIndexAssigner("", PulseTimeline(T0, P))


def test_pulse_timeline_follows_noted_pulses_and_the_authoritative_count():
    tl = PulseTimeline(1_000, 100.0)
    assert (tl.edge_ns(3), tl.index_near(1_260), tl.emitted_by(1_250), tl.emitted_by(999)) == (
        1_300,
        3,
        3,
        0,
    )
    tl.note_pulse(10, 2_010)
    tl.note_pulse(20, 3_030)
    assert tl.period_ns == pytest.approx(102.0) and tl.edge_ns(20) == 3_030
    shifted = PulseTimeline(1_000, 100.0)
    assert shifted.note_count(4, 1_350) == 0
    assert shifted.note_count(2, 1_350) == 2  # the box started two pulses later than scheduled
    assert shifted.first_edge_ns == 1_200 and shifted.pulses_counted == 2
    with pytest.raises(
        ValueError, match=r"^pulse timeline period_ns must be a finite number > 0, got 0$"
    ):
        PulseTimeline(0, 0)
    tl2 = PulseTimeline(1_000, 100.0)
    tl2.note_pulse(10, 2_010)
    with pytest.raises(ValueError, match=r"^pulse 12 at 1900 ns is not after pulse 10 at 2010 ns$"):
        tl2.note_pulse(12, 1_900)


def test_clock_fit_estimates_drift_and_ignores_an_outlier():
    fit = DeviceClockFit(P)
    fit.anchor(0, 1_000)
    rng = np.random.default_rng(0)
    for k in range(1, 5_000):
        ts = 1_000 + round(k * P * (1 + 37e-6)) + int(rng.normal(0, 2_000))
        fit.add(k, ts if k != 2_000 else ts + 10_000_000)
    assert fit.drift_ppm == pytest.approx(37.0, abs=0.5)
    assert fit.locate(1_000 + round(90_000 * P * (1 + 37e-6)))[0] == 90_000
    with pytest.raises(ValueError, match=r"^clock fit samples must be >= 4, got 2$"):
        DeviceClockFit(P, samples=2)


def test_records_round_trip_as_maps_and_reject_unknown_kinds():
    g = Gap("cam_2", GapKind.MIXED, 4, 6, 1, 2, before_index=3, after_index=7, basis="timestamp")
    assert Gap.from_dict({**g.to_dict(), "future_field": 1}) == g
    al = SyncAlarm(AlarmKind.SKEW, "cam_2", 9, 1.5e6, 1e6, "skew")
    assert SyncAlarm.from_dict(al.to_dict()) == al
    with pytest.raises(ValueError, match=r"^gap kind must be one of .*, got 'lost'$"):
        Gap.from_dict({**g.to_dict(), "kind": "lost"})
    with pytest.raises(
        ValueError, match=r"^gap of 'cam_2' must have 0 <= first_index <= last_index, got 5..4$"
    ):
        Gap("cam_2", GapKind.MIXED, 5, 4, 0, 0)


def test_receive_latency_is_exposure_plus_transfer_unless_the_rig_says():
    from acquisition.cameras.protocol import CameraSettings
    from acquisition.rig_model import SyncSettings

    full = CameraSettings(exposure_us=5000.0)  # 1280 x 1024 Mono8 over 1 Gb/s: 10.5 ms
    assert receive_latency_ns(full) == 5_000_000 + 10_485_760 + 1_000_000
    assert receive_latency_ns(full, SyncSettings(receive_latency_ms=12.5)) == 12_500_000
    with pytest.raises(ValueError, match=r"^link_bits_per_s must be > 0, got 0$"):
        receive_latency_ns(full, link_bits_per_s=0)


def test_records_from_the_wire_name_a_missing_or_mistyped_field():
    g = Gap("cam_2", GapKind.MIXED, 4, 6, 1, 2).to_dict()
    del g["first_index"]
    with pytest.raises(ValueError, match=r"^gap record lacks field 'first_index'$"):
        Gap.from_dict(g)
    with pytest.raises(ValueError, match=r"^gap field 'last_index' must be int, got '6'$"):
        Gap.from_dict({**Gap("c", GapKind.MIXED, 4, 6, 1, 2).to_dict(), "last_index": "6"})
    with pytest.raises(ValueError, match=r"^alarm field 'value' must be a number, got 'x'$"):
        SyncAlarm.from_dict(
            {**SyncAlarm(AlarmKind.SKEW, None, None, 1.0, 1.0, "m").to_dict(), "value": "x"}
        )
    with pytest.raises(ValueError, match=r"^alarm record must be a map, got list$"):
        SyncAlarm.from_dict([])  # type: ignore[arg-type]


@pytest.mark.parametrize("timestamps", [True, False])
def test_a_late_anchor_frame_is_caught_by_the_next_frame_and_refiled(timestamps):
    a = assigner(reorder_window=4)
    stamp = ts_of if timestamps else (lambda k: None)
    late = 35_000_000  # after pulse 4's edge: the anchor takes pulse 4
    first = a.assign(100, stamp(3), edge(3) + 5_500_000 + late)
    assert first.index == 4 and first.refiled == ()
    second = a.assign(101, stamp(4), edge(4) + 5_500_000)
    assert (second.decision, second.index, second.refiled) == (Decision.FILED, 4, ((4, 3),))
    (alarm,) = second.alarms
    assert (alarm.kind, alarm.trigger_index, alarm.value) == (AlarmKind.ANCHOR_SHIFT, 3, -1.0)
    assert alarm.message == "camera 'cam_1': its anchor frame arrived late; frames refiled (4 -> 3)"
    out = [a.assign(100 + k - 3, stamp(k), edge(k) + 5_500_000) for k in range(5, 12)]
    assert [x.index for x in out] == list(range(5, 12)) and all(x.refiled == () for x in out)
    assert all(x.alarms == () for x in out)
    gaps = [g for x in out for g in x.gaps] + list(a.finish(12))
    assert [(g.kind, g.first_index, g.last_index) for g in gaps] == [(GapKind.UNDELIVERED, 0, 2)]
