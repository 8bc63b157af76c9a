"""The live tap: zero-copy frames in shared memory, seqlock slots, readers in other processes."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from acquisition.livetap import LiveTapReader, LiveTapWriter, TapState
from tests.storage_helpers import pattern


def _publish(writer: LiveTapWriter, k: int) -> None:
    writer.publish(k, pattern(k), pixel_format="Mono8", width=32, height=16, stride=32,
                   device_frame_id=k + 1, device_timestamp_ns=None, host_receive_ns=k)


def test_gather_returns_zero_copy_frames_of_one_trigger_index(tmp_path):
    with LiveTapWriter("host", "a", slot_bytes=512, n_slots=4, directory=tmp_path) as a, \
         LiveTapWriter("host", "b", slot_bytes=512, n_slots=4, directory=tmp_path) as b, \
         LiveTapReader("host", ["a", "b"], directory=tmp_path) as reader:
        for k in range(3):
            _publish(a, k)
        _publish(b, 2)
        frames = reader.gather(2, timeout_s=0.05)
        assert sorted(frames) == ["a", "b"]
        frame = frames["a"]
        assert frame.number == 3 and frame.device_frame_id == 3 and frame.device_timestamp_ns is None
        assert np.array_equal(frame.pixels, pattern(2)) and not frame.pixels.flags.writeable
        assert frame.valid()
        started = time.monotonic()
        assert list(reader.gather(3, timeout_s=0.05)) == []  # nothing arrived: empty after the timeout
        assert time.monotonic() - started >= 0.05
        for k in range(3, 7):  # slot of trigger index 2 is reused by 6
            _publish(a, k)
        assert not frame.valid()  # the zero-copy view was overwritten: the reader learns it
        assert reader.try_fetch("a", 2) == (TapState.FELL_BEHIND, None)
        assert reader.newest("a").trigger_index == 6
        assert reader.published("a") == 7


def test_a_strided_frame_is_published_exactly(tmp_path):
    wide = np.random.default_rng(3).integers(0, 256, (16, 48), dtype=np.uint8)
    image = wide[:, 5:37]  # a window of a wider buffer (as a sim camera hands out): rows not contiguous
    assert not image.flags.c_contiguous
    with LiveTapWriter("host", "a", slot_bytes=512, n_slots=2, directory=tmp_path) as writer, \
         LiveTapReader("host", ["a"], directory=tmp_path) as reader:
        writer.publish(0, image, pixel_format="Mono8", width=32, height=16, stride=32)
        frame = reader.newest("a", copy=True)
        assert frame.pixels.shape == (16, 32) and np.array_equal(frame.pixels, image)


def test_a_half_written_frame_is_never_returned(tmp_path):
    with LiveTapWriter("host", "a", slot_bytes=512, n_slots=4, directory=tmp_path) as writer, \
         LiveTapReader("host", ["a"], directory=tmp_path) as reader:
        _publish(writer, 1)
        slot = writer._slots[1]
        slot["seq"] = int(slot["seq"][0]) + 1  # as if the writer were copying right now
        assert reader.try_fetch("a", 1) == (TapState.PENDING, None)
        assert reader.gather(1, timeout_s=0.01) == {}
        slot["seq"] = int(slot["seq"][0]) + 1
        assert reader.try_fetch("a", 1, copy=True)[0] is TapState.READY
        del slot


def test_bad_taps_and_frames_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"oms-tap-host-x: no live tap of camera 'x' \(is its local server running\?\)$"):
        LiveTapReader("host", ["x"], directory=tmp_path)
    with LiveTapWriter("host", "a", slot_bytes=100, directory=tmp_path) as writer:
        with pytest.raises(ValueError, match=r"frame of 512 uint8 values does not fit a 100-byte uint8 slot$"):
            _publish(writer, 0)
        with LiveTapReader("host", ["a"], directory=tmp_path) as reader, \
             pytest.raises(ValueError, match=r"^live tap reader has no camera 'b' \(it reads a\)$"):
            reader.gather(0, ["b"], timeout_s=0)
    with pytest.raises(ValueError, match=r"^live tap n_slots must be an integer >= 2, got 1$"):
        LiveTapWriter("host", "a", slot_bytes=100, n_slots=1, directory=tmp_path)
    assert list(tmp_path.iterdir()) == []  # a closed writer removes its tap


@pytest.mark.system
def test_a_reader_in_another_process_gets_every_frame_whole(tmp_path):
    writer = LiveTapWriter("host", "a", slot_bytes=512, n_slots=8, directory=tmp_path)
    reader = LiveTapReader("host", ["a"], directory=tmp_path)
    pid = os.fork()
    if pid == 0:
        try:
            for k in range(200):
                _publish(writer, k)
                time.sleep(0.001)
            os._exit(0)
        except BaseException:
            os._exit(3)
    try:
        got = 0
        for k in range(200):
            frame = reader.gather(k, timeout_s=2.0, copy=True).get("a")
            if frame is not None:
                assert np.array_equal(frame.pixels, pattern(k))
                got += 1
        assert got >= 190  # a reader on a loaded machine may fall behind now and then
    finally:
        _, status = os.waitpid(pid, 0)
        reader.close()
        writer.close()
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, status
