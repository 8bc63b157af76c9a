"""oms session verify, oms archive, oms export on real session folders."""

from __future__ import annotations

import csv
import os
import signal
import time

import cv2
import numpy as np
import pytest

from acquisition.storage import GapKind, RecordKind, SessionReader, SessionWriter
from acquisition.storage.archive import archive_session
from global_server.cli import main
from tests.storage_helpers import meta, pattern, small_config


def _session(path, frames=12, cameras=("left", "right")):
    with SessionWriter.create(path, list(cameras), small_config(ring_bytes=256 * 3 * 400, index_entries=1024)) as session:
        for camera in cameras:
            for k in range(frames):
                if k == 4:
                    session.write_gap(camera, k, GapKind.MISSED_PULSE, 0)
                else:
                    session.write_frame(meta(camera, k), pattern(k))
    return path


def test_verify_prints_per_camera_counts_and_flags_corruption(tmp_path, capsys):
    session = _session(tmp_path / "s")
    assert main(["session", "verify", str(session)]) == 0
    out = capsys.readouterr().out
    assert "left: ok: 11 frames, gaps: missed_pulse 1; torn entries 0, corrupt records 0" in out
    assert out.endswith("2 cameras, 0 with corrupt or torn records\n")
    with open(session / "cameras" / "right" / "frames.omsr", "r+b") as handle:
        handle.seek(4096 + 768 * 2 + 300)
        handle.write(b"\x00\xff\x00")
    assert main(["session", "verify", str(session)]) == 1
    out = capsys.readouterr().out
    assert "right: CORRUPT: 10 frames, gaps: missed_pulse 1; torn entries 0, corrupt records 1" in out
    assert out.endswith("2 cameras, 1 with corrupt or torn records: right\n")


def test_verify_and_export_refuse_bad_folders_with_one_line(tmp_path, capsys):
    assert main(["session", "verify", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"oms session: error: {tmp_path}/manifest.json: missing (expected the session manifest of a session folder)\n"
    session = _session(tmp_path / "s")
    assert main(["export", str(session), "--format", "images", "--out", str(tmp_path / "o"), "--cameras", "left,nope"]) == 2
    assert capsys.readouterr().err == f"oms export: error: {session}: no camera named 'nope' (the session has left, right)\n"
    (session / "cameras" / "left" / "index.omsi").unlink()
    assert main(["session", "verify", str(session)]) == 1
    assert "left: CORRUPT: " in capsys.readouterr().out


def test_archive_copies_verifies_resumes_and_follows_a_recording(tmp_path, capsys):
    source = tmp_path / "s"
    config = small_config(ring_bytes=256 * 3 * 400, index_entries=1024)
    session = SessionWriter.create(source, ["cam"], config)
    for k in range(30):
        session.write_frame(meta("cam", k), pattern(k))
    assert main(["archive", str(source), "--to", str(tmp_path / "a"), "--quiet"]) == 0
    assert "cam: 30 frames and 0 gaps copied, 0 already archived" in capsys.readouterr().out
    for k in range(30, 40):  # still recording
        session.write_frame(meta("cam", k), pattern(k))
    session.write_gap("cam", 40, GapKind.TRANSPORT_LOSS, 5)
    assert main(["archive", str(source), "--to", str(tmp_path / "a"), "--quiet"]) == 0
    assert "cam: 10 frames and 1 gaps copied, 30 already archived" in capsys.readouterr().out
    session.close()
    assert main(["session", "verify", str(tmp_path / "a" / "s")]) == 0
    with SessionReader(tmp_path / "a" / "s") as archived:
        assert all(np.array_equal(archived.read("cam", k).image(), pattern(k)) for k in range(40))
        assert archived.read("cam", 40).kind is RecordKind.TRANSPORT_LOSS


@pytest.mark.system
def test_archive_killed_midway_resumes_without_loss(tmp_path):
    """kill -9 the archiver at several points inside its copy (not at a wall-clock guess:
    a fast machine finishes 300 small frames before any fixed delay), then resume."""
    source = _session(tmp_path / "s", frames=300, cameras=("cam",))
    for kill_after in (37, 50, 40):  # records copied by that run before it is killed
        reached, ready = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(reached)
            copied = 0

            def stall_at_kill_point(n: int, kill_after: int = kill_after, ready: int = ready) -> None:
                nonlocal copied
                copied += n
                if copied >= kill_after:
                    os.write(ready, b"x")
                    time.sleep(60)  # killed here, mid-archive

            try:
                archive_session(source, tmp_path / "a", progress=stall_at_kill_point)
                os._exit(0)
            except BaseException:
                os._exit(3)
        os.close(ready)
        assert os.read(reached, 1) == b"x", "the archiver ended before its kill point"
        os.close(reached)
        os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        assert os.WIFSIGNALED(status)
    _, results = archive_session(source, tmp_path / "a")
    assert results[0].copied_frames + results[0].already >= 299 - results[0].copied_gaps
    with SessionReader(tmp_path / "a" / "s") as archived:
        kinds = [archived.read("cam", k).kind for k in range(300)]
        assert kinds.count(RecordKind.FRAME) == 299 and kinds[4] is RecordKind.MISSED_PULSE
        assert all(np.array_equal(archived.read("cam", k).image(), pattern(k)) for k in range(0, 300, 7) if k != 4)


def test_export_images_writes_pngs_and_a_frame_table(tmp_path, capsys):
    session = _session(tmp_path / "s")
    assert main(["export", str(session), "--format", "images", "--out", str(tmp_path / "o"), "--cameras", "left", "--quiet"]) == 0
    folder = tmp_path / "o" / "left"
    assert sorted(p.name for p in folder.iterdir())[:2] == ["00000000.png", "00000001.png"]
    assert np.array_equal(cv2.imread(str(folder / "00000007.png"), cv2.IMREAD_UNCHANGED), pattern(7))
    rows = list(csv.DictReader((folder / "frames.csv").read_text(encoding="utf-8").splitlines()))
    assert len(rows) == 12 and rows[4]["kind"] == "missed_pulse" and rows[4]["file"] == ""
    assert rows[5] == {"trigger_index": "5", "kind": "frame", "device_frame_id": "6", "device_timestamp_ns": str(1_000_000 + 5 * 33_333_333),
                       "host_receive_ns": rows[5]["host_receive_ns"], "status": "complete", "file": "00000005.png"}
    assert not (tmp_path / "o" / "right").exists()


@pytest.mark.system
def test_export_video_through_ffmpeg_keeps_one_frame_per_trigger_index(tmp_path):
    session = _session(tmp_path / "s")
    assert main(["export", str(session), "--format", "video", "--out", str(tmp_path / "v"), "--quiet"]) == 0
    capture = cv2.VideoCapture(str(tmp_path / "v" / "left.mp4"))
    count = 0
    while True:
        ok, image = capture.read()
        if not ok:
            break
        if count == 4:
            assert image.max() < 20  # the gap is a black frame
        count += 1
    capture.release()
    assert count == 12
    rows = list(csv.DictReader((tmp_path / "v" / "right.frames.csv").read_text(encoding="utf-8").splitlines()))
    assert [r["video_frame"] for r in rows] == [str(n) for n in range(12)]


def test_export_video_without_ffmpeg_says_what_to_install(tmp_path, monkeypatch, capsys):
    session = _session(tmp_path / "s")
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert main(["export", str(session), "--format", "video", "--out", str(tmp_path / "v")]) == 2
    assert capsys.readouterr().err == ("oms export: error: video export needs ffmpeg, which is not installed "
                                       "(Debian: apt-get install ffmpeg); --format images needs nothing else\n")
