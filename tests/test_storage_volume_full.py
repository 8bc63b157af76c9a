"""Volume full on a real size-limited file system (a 64 MB tmpfs; root needed to mount it)."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

from acquisition.rig_model import Encoding, StorageMode
from acquisition.storage import RecordingFull, RecordKind, SessionReader, SessionWriter, VolumeFull
from acquisition.storage.archive import archive_session
from tests.storage_helpers import meta, small_config

pytestmark = pytest.mark.system


@pytest.fixture
def volume(tmp_path):
    """A 64 MB tmpfs mounted for this test, unmounted after it."""
    if os.geteuid() != 0:
        if os.environ.get("CI"):
            pytest.fail("CI must run as root to mount the size-limited tmpfs of the volume-full tests")
        pytest.skip("mounting a tmpfs needs root")
    path = tmp_path / "vol"
    path.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(path)], check=True)
    try:
        yield path
    finally:
        subprocess.run(["umount", "--lazy", str(path)], check=True)  # lazy: even if a failed test left a file open


def test_a_ring_larger_than_the_volume_is_refused_naming_it(volume):
    config = small_config(ring_bytes=80 << 20, block=4096)
    with pytest.raises(VolumeFull, match=rf"frames\.omsr: volume {volume} is full: {4096 + (80 << 20)} bytes wanted, \d+ bytes \(0\.0\d GB\) free$"):
        SessionWriter.create(volume / "s", ["cam"], config)
    assert not (volume / "s" / "cameras" / "cam" / "frames.omsr").exists()


def test_record_mode_stops_the_camera_on_a_full_tmpfs_and_keeps_every_frame(volume, caplog):
    frame = np.full((1024, 1280), 7, np.uint8)
    config = small_config(mode=StorageMode.RECORD, encoding=Encoding.RAW, ring_bytes=12 * 1314816, block=4096,
                          index_entries=64, direct_io=True)
    session = SessionWriter.create(volume / "s", ["cam"], config)
    writer = session.camera("cam")
    # tmpfs takes O_DIRECT from Linux 6.6 on; older kernels refuse it and the writer says so
    direct = writer.status().direct_io
    assert direct or any("O_DIRECT is not supported on volume" in r.getMessage() for r in caplog.records)
    for k in range(12):
        writer.write_frame(meta("cam", k, 1280, 1024), frame)
    with pytest.raises(RecordingFull, match=rf"on volume {volume} is full in record mode .*bytes \(0\.\d\d GB\) free on the volume\)"):
        writer.write_frame(meta("cam", 12, 1280, 1024), frame)
    session.close()
    with SessionReader(volume / "s") as reader:
        assert [reader.read("cam", k).kind for k in range(13)] == [RecordKind.FRAME] * 12 + [RecordKind.NOT_WRITTEN]


def test_archive_to_a_full_volume_names_it_and_leaves_the_source_intact(volume, tmp_path):
    source = tmp_path / "s"
    frame = np.random.default_rng(0).integers(0, 255, (1024, 1280), np.uint8)
    with SessionWriter.create(source, ["cam"], small_config(ring_bytes=60 * 1314816, block=4096, index_entries=64)) as session:
        for k in range(60):  # 79 MB: more than the 64 MB volume
            session.write_frame(meta("cam", k, 1280, 1024), frame)
    with pytest.raises(VolumeFull, match=rf"^\[Errno 28\] {volume}/s/cameras/cam/frames\.omsr: volume {volume} is full: 1314816 bytes wanted"):
        archive_session(source, volume)
    with SessionReader(source) as reader:
        assert all(reader.read("cam", k).kind is RecordKind.FRAME for k in range(60))
    assert not (source / "cameras" / "cam" / "archive.mark").exists()  # nothing was marked archived
