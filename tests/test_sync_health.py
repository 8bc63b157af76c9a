"""Live sync health: missing frames, skew, stalls and frame counters, per trigger index."""

from __future__ import annotations

import numpy as np
import pytest

from acquisition.local_server import AlarmKind, Gap, GapKind, PulseTimeline
from acquisition.rig_model import SyncSettings
from global_server.sync_health import SyncHealth

T0 = 1_000_000_000
P = 1e9 / 30
CAMS = ["cam_1", "cam_2", "cam_3"]


def edge(k) -> np.ndarray:
    return T0 + np.round(np.asarray(k) * P)


def health(**settings) -> SyncHealth:
    return SyncHealth(CAMS, PulseTimeline(T0, P), SyncSettings(**settings), window=1024)


def deliver(
    h: SyncHealth, camera: str, ks, *, skew_ns: float = 0.0, ids=None, lag_ns: int = 6_000_000
):
    ks = np.asarray(ks)
    return h.record_frames(camera, ks, edge(ks) + skew_ns, edge(ks).astype(np.int64) + lag_ns, ids)


def kinds(alarms):
    return [(a.kind, a.camera, a.trigger_index) for a in alarms]


def test_every_camera_on_time_raises_nothing_and_counts_frames():
    h = health()
    for cam in CAMS:
        deliver(h, cam, range(100), ids=np.arange(100) + 7)
    assert h.advance(int(edge(100))) == ()
    snap = h.snapshot()
    assert snap.final_upto == 84  # 500 ms of frame wait behind the newest pulse
    assert [c.frames for c in snap.cameras] == [100, 100, 100]
    assert snap.cameras[0].lag_ms == pytest.approx(6.0)
    assert snap.spread_max_ns == 0.0
    ih = h.index_health(10)
    assert ih.final and ih.delivered == tuple(CAMS) and ih.missing == () and ih.spread_ns == 0.0


def test_a_missing_frame_alarms_once_per_run_and_a_gap_record_explains_it():
    h = health()
    deliver(h, "cam_1", range(40))
    deliver(h, "cam_2", [k for k in range(40) if k not in (5, 6, 7)])
    deliver(h, "cam_3", [k for k in range(40) if k != 20])
    h.record_gap(Gap("cam_2", GapKind.TRANSPORT_LOSS, 5, 7, 3, 0))
    alarms = h.advance(int(edge(40)) + 500_000_000)
    assert kinds(alarms) == [
        (AlarmKind.MISSING_FRAME, "cam_2", 5),
        (AlarmKind.MISSING_FRAME, "cam_3", 20),
    ]
    assert (
        alarms[0].message
        == "camera 'cam_2' has no frame for trigger index 5 (a gap record explains it)"
    )
    assert alarms[1].message == "camera 'cam_3' has no frame for trigger index 20"
    assert h.index_health(6).explained == ("cam_2",)
    h.close(40)
    cams = {c.name: c for c in h.snapshot().cameras}
    assert (
        cams["cam_2"].missing,
        cams["cam_2"].unexplained,
        cams["cam_2"].gaps["transport_loss"],
    ) == (3, 0, 1)
    assert (cams["cam_3"].missing, cams["cam_3"].unexplained) == (1, 1)


def test_skew_above_the_rig_threshold_names_the_camera_farthest_off():
    h = health(skew_alarm_ms=1.0)
    deliver(h, "cam_1", range(20))
    deliver(h, "cam_2", range(20), skew_ns=200_000)
    deliver(h, "cam_3", range(10))
    deliver(h, "cam_3", [10], skew_ns=2_500_000)
    deliver(h, "cam_3", range(11, 20))
    alarms = h.advance(int(edge(19)) + 500_000_000)
    assert kinds(alarms) == [(AlarmKind.SKEW, "cam_3", 10)]
    assert (alarms[0].value, alarms[0].threshold) == (2_500_000.0, 1_000_000.0)
    assert alarms[0].message == (
        "trigger index 10: exposures spread 2.500 ms across cameras (alarm above 1 ms); "
        "farthest from the median: 'cam_3'"
    )
    assert h.index_health(10).spread_ns == 2_500_000.0
    assert health(skew_alarm_ms=5.0).advance(0) == ()  # a loose rig (fake GigE cameras)


def test_a_stalled_camera_alarms_once_and_clears_when_it_delivers():
    h = health(stall_timeout_s=1.0)
    for cam in CAMS:
        deliver(h, cam, range(30))
    for cam in ("cam_1", "cam_3"):
        deliver(h, cam, range(30, 90))
    now = int(edge(89)) + 6_000_000
    stalled = [a for a in h.advance(now) if a.kind is AlarmKind.STALLED]
    assert kinds(stalled) == [(AlarmKind.STALLED, "cam_2", 29)]
    assert stalled[0].threshold == 1.0 and stalled[0].value == pytest.approx(2.0, abs=0.01)
    assert [a for a in h.advance(now + 100_000_000) if a.kind is AlarmKind.STALLED] == []
    assert h.snapshot().cameras[1].stalled
    deliver(h, "cam_2", range(90, 95))
    assert not h.snapshot().cameras[1].stalled


DEMO_P = 1e9 / 5  # oms demo: 5 Hz, cam_1 and cam_2 on local1 (the trigger host), cam_3 on local2


def demo_health() -> SyncHealth:
    return SyncHealth(CAMS, PulseTimeline(T0, DEMO_P), SyncSettings(), window=1024)


def demo_frames(h: SyncHealth, camera: str, ks) -> None:
    ks = np.asarray(ks)
    at = T0 + np.round(ks * DEMO_P)
    h.record_frames(camera, ks, at, at.astype(np.int64) + 7_000_000)  # received 7 ms after the edge


def stalls(alarms):
    return [(a.camera, a.trigger_index) for a in alarms if a.kind is AlarmKind.STALLED]


def test_a_host_whose_first_frames_arrive_a_moment_after_anothers_is_not_stalled():
    # Each host holds its first 8 frames (reorder_window_pulses) until the 8th: 1.4 s at 5 Hz.
    # In oms demo local2's arrived 1.82 s after pulse 0's frame was received, local1's 0.3 s
    # later: 2.1 s after that frame, which was the stall clock's start for local1's cameras.
    h = demo_health()
    seen = []
    demo_frames(h, "cam_3", range(9))
    for t_ms in range(1820, 2130, 100):
        seen += stalls(h.advance(T0 + t_ms * 1_000_000))
    demo_frames(h, "cam_1", range(11))
    demo_frames(h, "cam_2", range(11))
    demo_frames(h, "cam_3", range(9, 11))
    for t_ms in range(2130, 4000, 100):
        seen += stalls(h.advance(T0 + t_ms * 1_000_000))
    assert seen == []
    assert not any(c.stalled for c in h.snapshot().cameras)


def test_a_camera_that_never_delivers_is_stalled_timeout_after_the_first_frames_are_heard():
    # the other hosts' frames are heard at 1.8 s; cam_1 (the trigger host's) sends nothing
    h = demo_health()
    heard_ns = T0 + 1_800_000_000
    demo_frames(h, "cam_2", range(9))
    demo_frames(h, "cam_3", range(9))
    assert stalls(h.advance(heard_ns)) == []
    now, found = heard_ns, []
    while not found and now < heard_ns + 5_000_000_000:
        now += 100_000_000
        k = int((now - T0) // DEMO_P)
        demo_frames(h, "cam_2", [k])
        demo_frames(h, "cam_3", [k])
        found = [a for a in h.advance(now) if a.kind is AlarmKind.STALLED]
    assert stalls(found) == [("cam_1", None)]
    assert (now - heard_ns) / 1e9 == pytest.approx(2.1, abs=1e-9)  # first check past 2 s
    assert found[0].value == pytest.approx(2.1) and found[0].threshold == 2.0
    assert h.snapshot().cameras[0].stalled


def test_a_frame_counter_running_ahead_of_the_pulses_alarms():
    h = health()
    deliver(h, "cam_1", range(10), ids=np.arange(10) + 100)
    assert h.advance(int(edge(10))) == ()
    deliver(h, "cam_1", range(10, 20), ids=np.arange(10, 20) + 102)  # 2 exposures, no pulse
    alarms = [a for a in h.advance(int(edge(20))) if a.camera == "cam_1"]
    assert kinds(alarms) == [(AlarmKind.COUNTER_AHEAD, "cam_1", 19)]
    assert alarms[0].value == 2.0


def test_a_counter_behind_the_pulses_alarms_unless_gap_records_explain_the_missed_pulses():
    for explained in (False, True):
        h = health(gap_report_timeout_s=1.0)
        ks = [k for k in range(200) if k not in (50, 51)]
        ids = np.arange(len(ks)) + 1  # the counter did not advance for the two missed pulses
        deliver(h, "cam_1", ks, ids=ids)
        if explained:
            h.record_gap(Gap("cam_1", GapKind.MISSED_PULSE, 50, 51, 0, 2))
        h.advance(int(edge(199)))
        alarms = h.advance(int(edge(199)) + 1_100_000_000)
        behind = [a for a in alarms if a.kind is AlarmKind.COUNTER_BEHIND]
        if explained:
            assert behind == []
        else:
            assert (
                kinds(behind) == [(AlarmKind.COUNTER_BEHIND, "cam_1", 199)]
                and behind[0].value == 2.0
            )


def test_trigger_box_count_flags_cameras_ahead_of_it():
    h = health()
    deliver(h, "cam_1", range(12))
    deliver(h, "cam_2", range(10))
    alarms = h.note_pulse_count(10, int(edge(12)) + 10_000_000)
    assert kinds(alarms) == [(AlarmKind.COUNTER_AHEAD, "cam_1", 11)]
    assert h.snapshot().alarms["counter_ahead"] == 1


def test_window_stays_bounded_over_many_pulses():
    h = health()
    for start in range(0, 20_000, 300):
        for cam in CAMS:
            deliver(h, cam, range(start, start + 300))
        h.advance(int(edge(start + 300)))
    h.close(20_200)
    snap = h.snapshot()
    assert snap.final_upto == 20_199
    assert [c.missing for c in snap.cameras] == [100, 100, 100]  # the tail nobody delivered
    assert [c.unexplained for c in snap.cameras] == [100, 100, 100]
    assert h._delivered.shape == (1024, 3)


def test_bad_input_is_named():
    with pytest.raises(
        ValueError, match=r"^sync health camera names must be unique, got 'a' twice$"
    ):
        SyncHealth(["a", "a"], PulseTimeline(T0, P))
    with pytest.raises(
        ValueError, match=r"^sync health window must be an integer >= 330 pulses .*, got 100$"
    ):
        SyncHealth(CAMS, PulseTimeline(T0, P), window=100)
    h = health()
    with pytest.raises(
        ValueError, match=r"^unknown camera 'cam_9' \(this session has 3 cameras\)$"
    ):
        deliver(h, "cam_9", [1])
    with pytest.raises(ValueError, match=r"^trigger indices must be >= 0, got -1$"):
        deliver(h, "cam_1", [-1])
    with pytest.raises(
        ValueError,
        match=r"^record_frames needs one exposure and receive time per index, got 2 indices, 1 exposures and 2 receive times$",
    ):
        h.record_frames("cam_1", [1, 2], [0.0], [5, 6])
    with pytest.raises(ValueError, match=r"^camera columns must be within 0..2, got 0..3$"):
        h.record_frames(np.array([0, 3]), [1, 2], [0.0, 0.0], [5, 6])
    with pytest.raises(
        ValueError, match=r"^trigger index 5000 is outside the sync-health window 0..1023$"
    ):
        h.index_health(5000)


def test_a_reconnect_restarts_the_frame_counter_without_a_counter_alarm():
    h = health(gap_report_timeout_s=1.0)
    deliver(h, "cam_1", range(100), ids=np.arange(100) + 5_000)
    h.advance(int(edge(100)))
    deliver(
        h, "cam_1", range(130, 300), ids=np.arange(170) + 1
    )  # reopened: the counter restarts at 1
    h.record_gap(Gap("cam_1", GapKind.DISCONNECTED, 100, 129, 0, 0))
    alarms = h.advance(int(edge(300))) + h.advance(int(edge(300)) + 2_000_000_000)
    assert [a for a in alarms if a.camera == "cam_1" and a.kind.value.startswith("counter")] == []


def test_the_session_spread_outlives_the_window_and_its_quantiles_are_within_a_percent():
    # a window of 1024 pulses and 3000 indices: most have retired by the end, all by close()
    rng = np.random.default_rng(7)
    h = health(skew_alarm_ms=1e6)
    n = 3000
    skew = rng.lognormal(np.log(200_000), 0.8, n)  # cam_2's offset, ns; cam_1 on the edge
    for lo in range(0, n, 300):  # as the hosts send them: a batch, then time moves on
        ks = np.arange(lo, lo + 300)
        deliver(h, "cam_1", ks)
        h.record_frames("cam_2", ks, edge(ks) + skew[ks], edge(ks).astype(np.int64))
        deliver(h, "cam_3", ks[::2])  # a camera missing half the indices leaves the spread be
        h.advance(int(edge(lo + 300)))
    h.close(n)
    assert h.snapshot().spread_max_ns is None  # the live window is empty after close
    stats = h.snapshot().session_spread
    assert stats.indices == n
    assert stats.max_ns == pytest.approx(skew.max(), abs=1.0)
    assert stats.p50_ns == pytest.approx(np.quantile(skew, 0.5), rel=0.01)
    assert stats.p99_ns == pytest.approx(np.quantile(skew, 0.99), rel=0.01)
