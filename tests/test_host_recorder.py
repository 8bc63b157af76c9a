"""The host recording pipeline in-process: sim cameras on a manual-clock bus, the real ring."""

from __future__ import annotations

import json
import threading
import time

import cv2
import numpy as np
import pytest

from acquisition.cameras.frame_source import PatternSource
from acquisition.cameras.sim import SimBackend
from acquisition.cameras.sim_device import SimDeviceModel
from acquisition.local_server.host_recorder import GAPS_FILE, HostRecorder
from acquisition.rig_model import Encoding, StorageMode
from acquisition.storage import RecordKind, RingConfig, SessionReader
from tests.local_server_rigs import sim_rig
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus

SMALL_RING = dict(ring_bytes=8 << 20, index_entries=4096, direct_io=False)


def make(tmp_path, n_cameras=3, encoding="raw", **kw):
    _BASES.clear()
    rig = sim_rig(tmp_path, n_cameras, encoding=encoding)
    bus = SimulatedTriggerBus(clock="manual")
    backend = SimBackend(n_cameras, bus=bus, model=SimDeviceModel(sensor_width=64, sensor_height=48))
    ring = RingConfig(mode=StorageMode.RING, encoding=Encoding(encoding), **SMALL_RING)
    recorder = HostRecorder(rig, "solo", backend, tmp_path / "session", pulses=bus, ring=ring, **kw)
    bus.configure(TriggerConfig(rate_hz=30.0))
    bus.arm()
    return rig, bus, backend, recorder


def drive(bus, recorder, n):
    """Fire n pulses. Pulse k delivers frame k - 1 (the camera catches up on each pulse);
    after each, wait until the grab threads took what was delivered."""
    for _ in range(n):
        bus.advance(1)
        wait_grabbed(recorder)


def flush(bus, recorder):
    """Deliver the frames of the last pulses (a fetch polls every 50 ms)."""
    bus.advance_time_ns(round(1e9 / 30))
    time.sleep(0.2)
    wait_grabbed(recorder)


_BASES: dict[int, int] = {}


def wait_grabbed(recorder, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pending = False
        for grabber in recorder.grabbers.values():
            camera = grabber.camera  # a reopened camera counts from 0: grabbed since it was first seen
            if camera is not None:
                base = _BASES.setdefault(id(camera), grabber.counts().frames)
                pending |= camera.device_counters().delivered > grabber.counts().frames - base
        if not pending:
            return
        time.sleep(0.0005)
    raise AssertionError("the grab threads did not take the delivered frames within 20 s")


def test_every_pulse_is_filed_and_committed_at_its_index(tmp_path):
    rig, bus, backend, recorder = make(tmp_path)
    try:
        recorder.arm()
        bus.start()
        drive(bus, recorder, 120)
        flush(bus, recorder)
        bus.stop()
        assert recorder.stop(pulses_emitted=120)
        status = {s.camera: s for s in recorder.status()}
        entries, gaps = recorder.take_sync_records()
        edge = recorder.timeline.timeline.edge_ns
    finally:
        recorder.close()
        backend.close()
    for name in rig.camera_names:
        s = status[name]
        assert (s.frames, s.committed, s.dropped, s.gaps) == (120, 120, 0, 0), s
        assert s.last_trigger_index == 119
    assert gaps == [] and len(entries) == 3 * 120
    # clock-corrected exposure: the pulse edge plus the camera's small offset from its own grid
    assert all(abs(e.exposure_ns - edge(e.trigger_index)) < 1_000_000 for e in entries)
    # the sim cameras hand out strided views (PatternSource windows): the grab thread's copy
    # must store exactly the image the camera exposed at each index
    source = PatternSource(64, 48, n_cameras=3)
    with SessionReader(tmp_path / "session") as reader:
        for camera_index, name in enumerate(rig.camera_names):
            records = list(reader.camera(name).records())
            assert [r.trigger_index for r in records] == list(range(120))
            assert all(r.kind is RecordKind.FRAME for r in records)
            for r in records[::7]:
                assert np.array_equal(r.image(), source.frame(camera_index, r.trigger_index)), (name, r.trigger_index)


def gap_lines(tmp_path):
    return [json.loads(line) for line in (tmp_path / "session" / GAPS_FILE).read_text().splitlines()]


def test_an_unplugged_camera_is_reopened_and_its_interval_is_a_disconnected_gap(tmp_path):
    _rig, bus, backend, recorder = make(tmp_path, reconnect_interval_s=0.01)
    try:
        recorder.arm()
        bus.start()
        drive(bus, recorder, 40)
        backend.unplug("SIM-0002")
        drive(bus, recorder, 30)
        backend.plug_in("SIM-0002")
        deadline = time.monotonic() + 10
        while recorder.grabbers["cam_2"].counts().reconnects == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        drive(bus, recorder, 40)
        flush(bus, recorder)
        bus.stop()
        recorder.stop(pulses_emitted=110)
        status = {s.camera: s for s in recorder.status()}
    finally:
        recorder.close()
        backend.close()
    assert status["cam_2"].reconnects == 1
    for name in ("cam_1", "cam_3"):
        assert (status[name].frames, status[name].gaps, status[name].reconnects) == (110, 0, 0)
    gaps = [g for g in gap_lines(tmp_path) if g["camera"] == "cam_2"]
    assert [g["kind"] for g in gaps] == ["disconnected"]
    first, last = gaps[0]["first_index"], gaps[0]["last_index"]
    assert 39 <= first <= 41 and 69 <= last <= 72
    with SessionReader(tmp_path / "session") as reader:
        records = {r.trigger_index: r.kind for r in reader.camera("cam_2").records(payload=False)}
    assert sorted(records) == list(range(110))  # every index: a frame or a gap record
    assert {records[i] for i in range(first, last + 1)} == {RecordKind.TRANSPORT_LOSS}
    assert status["cam_2"].frames == 110 - (last - first + 1)


def test_a_full_buffer_pool_drops_with_a_gap_record_and_grabbing_never_waits(tmp_path, monkeypatch):
    _rig, bus, backend, recorder = make(tmp_path, n_cameras=1, buffers_per_camera=2)
    release = threading.Event()
    real = recorder.pool._do

    def slow(job):
        release.wait(10)
        real(job)

    monkeypatch.setattr(recorder.pool, "_do", slow)
    try:
        recorder.arm()
        bus.start()
        drive(bus, recorder, 30)  # returns: the grab thread never blocked on the stuck writer
        release.set()
        flush(bus, recorder)
        bus.stop()
        recorder.stop(pulses_emitted=30)
        (status,) = recorder.status()
        alarms = recorder.recent_alarms()
    finally:
        recorder.close()
        backend.close()
    assert status.frames == 30 and status.dropped > 0
    assert status.committed + status.dropped == 30
    dropped = [g for g in gap_lines(tmp_path) if g["reason"].startswith("dropped")]
    assert len(dropped) == status.dropped
    assert any("wait for the writer" in a for a in alarms)
    with SessionReader(tmp_path / "session") as reader:
        kinds = [r.kind for r in reader.camera("cam_1").records(payload=False)]
    assert len(kinds) == 30 and kinds.count(RecordKind.TRANSPORT_LOSS) == status.dropped


def test_restarted_on_its_session_it_resumes_after_the_newest_index_with_a_down_gap(tmp_path):
    rig, bus, backend, recorder = make(tmp_path, n_cameras=2)
    recorder.arm()
    bus.start()
    drive(bus, recorder, 30)
    recorder.close()  # no stop: as if killed (the writer's files stay as they are)
    backend.close()
    drive_bus_only = bus.advance(20)  # pulses while the daemon is down
    assert drive_bus_only == 20
    backend = SimBackend(2, bus=bus, model=SimDeviceModel(sensor_width=64, sensor_height=48))
    ring = RingConfig(mode=StorageMode.RING, encoding=Encoding.RAW, **SMALL_RING)
    recorder = HostRecorder(rig, "solo", backend, tmp_path / "session", pulses=bus, ring=ring)
    try:
        assert recorder.resumed
        recorder.arm()
        drive(bus, recorder, 30)
        flush(bus, recorder)
        bus.stop()
        recorder.stop(pulses_emitted=80)
    finally:
        recorder.close()
        backend.close()
    down = [g for g in gap_lines(tmp_path) if g["reason"].startswith("down")]
    assert sorted(g["camera"] for g in down) == ["cam_1", "cam_2"]
    with SessionReader(tmp_path / "session") as reader:
        for name in ("cam_1", "cam_2"):
            kinds = {r.trigger_index: r.kind for r in reader.camera(name).records(payload=False)}
            assert sorted(kinds) == list(range(80))
            # frame 29 was in transit at the kill (pulse k delivers frame k - 1): down from 29
            assert [i for i, k in kinds.items() if k is not RecordKind.FRAME] == list(range(29, 50))


def test_jpeg_frames_decode_to_the_camera_image(tmp_path):
    _rig, bus, backend, recorder = make(tmp_path, n_cameras=1, encoding="jpeg")
    try:
        recorder.arm()
        bus.start()
        drive(bus, recorder, 5)
        flush(bus, recorder)
        bus.stop()
        recorder.stop(pulses_emitted=5)
    finally:
        recorder.close()
        backend.close()
    with SessionReader(tmp_path / "session") as reader:
        records = list(reader.camera("cam_1").records())
    assert [r.encoding for r in records] == ["jpeg"] * 5
    assert records[0].image().shape == (48, 64) and records[0].image().dtype == np.uint8
    source = PatternSource(64, 48)
    for r in records:  # the stored JPEG is the bare encoder's, byte for byte, of the camera's image
        ok, expected = cv2.imencode(".jpg", source.frame(0, r.trigger_index), [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok and bytes(r.payload) == expected.tobytes(), r.trigger_index


def test_a_host_without_cameras_is_refused(tmp_path):
    rig = sim_rig(tmp_path, 1)
    with pytest.raises(ValueError, match="host 'other' runs no camera"):
        HostRecorder(rig, "other", SimBackend(1), tmp_path / "s")


def test_a_counting_trigger_box_corrects_the_host_timeline_and_a_disagreement_is_an_alarm(tmp_path):
    """Without pulses heard the timeline starts at the first frame; the box's count is
    authoritative (DESIGN.md): fed to the timeline, which follows it, with an alarm."""
    _BASES.clear()
    rig = sim_rig(tmp_path, 2)
    bus = SimulatedTriggerBus(clock="manual")
    backend = SimBackend(2, bus=bus, model=SimDeviceModel(sensor_width=64, sensor_height=48))
    ring = RingConfig(mode=StorageMode.RING, encoding=Encoding.RAW, **SMALL_RING)
    recorder = HostRecorder(rig, "solo", backend, tmp_path / "session", ring=ring)  # no pulse source
    alarms = []
    recorder.alarms.subscribe(alarms.append)
    bus.configure(TriggerConfig(rate_hz=30.0))
    bus.arm()
    try:
        recorder.arm()
        bus.start()
        drive(bus, recorder, 10)
        flush(bus, recorder)
        timeline = recorder.timeline.timeline
        assert timeline is not None and not recorder.timeline.hears_pulses
        asked = timeline.edge_ns(20) + 1_000  # the box answered just after pulse 20's edge
        answered = asked + 2_000_000
        assert recorder.note_trigger_count(21, asked, answered) == 0  # it agrees
        assert alarms == [] and timeline.pulses_counted == 21
        # the box emitted two pulses the cameras never saw before the first frame
        assert recorder.note_trigger_count(23, asked, answered) == -2
        assert timeline.emitted_by(answered) == 23
        (alarm,) = alarms
        assert "the trigger box counted 23 pulses, the host's pulse timeline 21" in alarm
        assert "moved by -2 periods" in alarm and recorder.recent_alarms() == [alarm]
        with pytest.raises(ValueError, match="pulse count must be an integer >= 0, got -1"):
            recorder.note_trigger_count(-1, asked, answered)
        with pytest.raises(ValueError, match="answered at 1 ns, before it was asked at 2 ns"):
            recorder.note_trigger_count(3, 2, 1)
        bus.stop()
    finally:
        recorder.close()
        backend.close()


def test_a_host_that_hears_the_pulses_takes_no_correction_from_a_count(tmp_path):
    _rig, bus, backend, recorder = make(tmp_path, 1)
    try:
        recorder.arm()
        bus.start()
        drive(bus, recorder, 5)
        timeline = recorder.timeline.timeline
        assert recorder.note_trigger_count(99, timeline.edge_ns(4), timeline.edge_ns(4) + 1) == 0
        bus.stop()
    finally:
        recorder.close()
        backend.close()
