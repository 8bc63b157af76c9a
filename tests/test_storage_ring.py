"""The ring buffer: round trips, record kinds, record/ring modes, bad input, bad files."""

from __future__ import annotations

import errno
import logging
import os
import pathlib
import sys

import numpy as np
import pytest

from acquisition.rig_model import Encoding, StorageMode
from acquisition.storage import (
    CameraReader,
    CameraWriter,
    GapKind,
    RecordingFull,
    RecordKind,
    SessionReader,
    SessionWriter,
    StorageFormatError,
    WriterClosed,
)
from acquisition.storage.archive import archive_session
from acquisition.storage.codecs import Encoder, decode, row_delta, undo_row_delta
from acquisition.storage.format import BLOCK, EncodingCode
from acquisition.storage.session_folder import camera_folder
from tests.storage_helpers import meta, pattern, small_config

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "acquisition" / "storage"))
import numpy_reader


@pytest.mark.parametrize("encoding", list(Encoding))
def test_round_trip_every_encoding_and_numpy_reader_agrees(tmp_path, encoding):
    config = small_config(encoding=encoding, ring_bytes=1 << 20, block=BLOCK)
    images = {k: np.tile(np.arange(64, dtype=np.uint8), (48, 1)) + np.uint8(k) for k in range(10)}
    with SessionWriter.create(tmp_path / "s", ["left", "right"], config) as session:
        for k, image in images.items():
            if k == 3:
                session.write_gap("left", k, GapKind.TRANSPORT_LOSS, 123)
                continue
            commit = session.write_frame(meta("left", k, 64, 48), image)
            assert commit.seq == k + 1 and commit.trigger_index == k
    with SessionReader(tmp_path / "s") as reader:
        for k, image in images.items():
            record = reader.read("left", k)
            if k == 3:
                assert record.kind is RecordKind.TRANSPORT_LOSS and record.is_gap and record.host_receive_ns == 123
                continue
            assert record.kind is RecordKind.FRAME and record.device_frame_id == k + 1
            assert record.encoding == encoding.value and record.pixel_format == "Mono8"
            decoded = record.image()
            if encoding is Encoding.JPEG:
                assert np.abs(decoded.astype(int) - image).max() <= 8
            else:
                assert np.array_equal(decoded, image)
            assert np.array_equal(numpy_reader.read_frame(tmp_path / "s", "left", k), decoded)
        assert reader.read("left", 10).kind is RecordKind.NOT_WRITTEN
        assert reader.read("right", 0).kind is RecordKind.NOT_WRITTEN
    table = numpy_reader.frame_table(tmp_path / "s", "left")
    assert table["trigger_index"].tolist() == list(range(10))
    assert table["kind"].tolist() == [1, 1, 1, 3, 1, 1, 1, 1, 1, 1]
    with pytest.raises(ValueError, match=r"^camera left: trigger index 3 is a transport_loss gap$"):
        numpy_reader.read_frame(tmp_path / "s", "left", 3)


def test_numpy_reader_dtypes_match_the_package():
    from acquisition.storage import format as fmt

    assert numpy_reader.RECORD_HEADER == fmt.RECORD_HEADER_DTYPE
    assert numpy_reader.ENTRY == fmt.ENTRY_DTYPE
    assert numpy_reader.DATA_HEADER == fmt.DATA_HEADER_DTYPE
    assert numpy_reader.INDEX_HEADER == fmt.INDEX_HEADER_DTYPE
    assert numpy_reader.LIVE == fmt.LIVE_DTYPE
    assert numpy_reader.VERSION == fmt.FORMAT_VERSION
    assert {v: k for k, v in fmt.PIXEL_FORMAT_CODES.items()} == numpy_reader.PIXEL_FORMATS


@pytest.mark.parametrize(
    ("pixel_format", "shape", "rows"),
    [("Mono8", (16, 32), 1), ("BayerRG8", (16, 32), 2), ("RGB8", (16, 32, 3), 1), ("Mono12p", (768,), 0)],
)
def test_lossless_codec_is_exact(pixel_format, shape, rows):
    image = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
    payload, filter_rows = Encoder(EncodingCode.ZSTD_ROWDELTA).encode(image, pixel_format)
    assert filter_rows == rows
    assert np.array_equal(decode(payload, EncodingCode.ZSTD_ROWDELTA, shape, filter_rows), image)
    if rows:
        assert np.array_equal(undo_row_delta(row_delta(image, rows), rows), image)


def test_ring_mode_keeps_the_newest_and_reports_overwritten(tmp_path):
    config = small_config(ring_bytes=256 * 3 * 8, index_entries=64)  # 8 records of 3 blocks
    with SessionWriter.create(tmp_path / "s", ["cam"], config) as session:
        for k in range(20):
            session.write_frame(meta("cam", k), pattern(k))
    with CameraReader(camera_folder(tmp_path / "s", "cam")) as reader:
        kinds = [reader.read(k).kind for k in range(20)]
        assert kinds[:12] == [RecordKind.OVERWRITTEN] * 12
        assert kinds[12:] == [RecordKind.FRAME] * 8
        assert np.array_equal(reader.read(19).image(), pattern(19))
        assert reader.newest_trigger() == 19


def test_index_slot_reuse_reports_overwritten(tmp_path):
    with SessionWriter.create(tmp_path / "s", ["cam"], small_config(ring_bytes=1 << 20, index_entries=4)) as session:
        for k in range(6):
            session.write_frame(meta("cam", k), pattern(k))
    with CameraReader(camera_folder(tmp_path / "s", "cam")) as reader:
        record = reader.read(1)
        assert record.kind is RecordKind.OVERWRITTEN
        assert record.detail == "index slot now holds trigger index 5"


def test_record_mode_warns_stops_full_and_archive_frees_space(tmp_path, caplog):
    config = small_config(mode=StorageMode.RECORD, ring_bytes=256 * 3 * 10, index_entries=64, warn_fill=0.8)
    session = SessionWriter.create(tmp_path / "s", ["cam"], config)
    writer = session.camera("cam")
    with caplog.at_level(logging.WARNING, logger="acquisition.storage.writer"):
        for k in range(10):
            writer.write_frame(meta("cam", k), pattern(k))
    assert any("80 % full of unarchived frames" in r.getMessage() for r in caplog.records)
    with pytest.raises(RecordingFull, match=r"^\[Errno 28\] camera cam: ring .*frames\.omsr on volume .* is full in record mode .* free on the volume\); recording of this camera stopped"):
        writer.write_frame(meta("cam", 10), pattern(10))
    with pytest.raises(WriterClosed, match="recording of this camera stopped"):
        writer.write_frame(meta("cam", 11), pattern(11))
    assert writer.status().state.value == "stopped_full"
    session.close()
    with CameraReader(camera_folder(tmp_path / "s", "cam")) as reader:  # nothing was overwritten
        assert [reader.read(k).kind for k in range(10)] == [RecordKind.FRAME] * 10
    archive_session(tmp_path / "s", tmp_path / "archive")
    with CameraWriter.open(tmp_path / "s", "cam", config) as writer:
        for k in range(10, 18):
            writer.write_frame(meta("cam", k), pattern(k))
    with SessionReader(tmp_path / "archive" / "s") as archived:
        assert all(np.array_equal(archived.read("cam", k).image(), pattern(k)) for k in range(10))


def test_bad_frames_are_refused_by_name(tmp_path):
    with SessionWriter.create(tmp_path / "s", ["cam"], small_config()) as session:
        writer = session.camera("cam")
        with pytest.raises(ValueError, match=r"^camera cam: a 32x16 Mono8 frame must be a \(16, 32\) uint8 array, got \(16, 31\) uint8$"):
            writer.write_frame(meta("cam", 0), pattern(0)[:, :31])
        with pytest.raises(ValueError, match=r"^camera cam: unknown pixel format 'Mono16', expected one of"):
            writer.write_frame(meta("cam", 0, pixel_format="Mono16"), pattern(0))
        with pytest.raises(ValueError, match=r"^frame of camera 'other' given to the writer of camera 'cam'$"):
            writer.write_frame(meta("other", 0), pattern(0))
        with pytest.raises(ValueError, match=r"^camera cam: trigger index must be an integer >= 0, got -1$"):
            writer.write_gap(-1, GapKind.MISSED_PULSE, 0)
        writer.write_frame(meta("cam", 0), pattern(0))
        with pytest.raises(ValueError, match=r"^camera cam: trigger index 0 is already written \(seq 1\)$"):
            writer.write_gap(0, GapKind.MISSED_PULSE, 0)
        with pytest.raises(ValueError, match=r"^session .* has no camera 'nope' \(it has \['cam'\]\)$"):
            session.write_gap("nope", 1, GapKind.MISSED_PULSE, 0)
    with pytest.raises(FileExistsError, match=r"not empty \(a new session needs a new folder\)$"):
        SessionWriter.create(tmp_path / "s", ["cam"], small_config())


def _session(tmp_path) -> pathlib.Path:
    with SessionWriter.create(tmp_path / "s", ["cam"], small_config()) as session:
        session.write_frame(meta("cam", 0), pattern(0))
    return camera_folder(tmp_path / "s", "cam")


def test_truncated_foreign_future_and_missing_files_are_named(tmp_path):
    folder = _session(tmp_path)
    data = folder / "frames.omsr"
    original = data.read_bytes()
    data.write_bytes(original[:5000])
    with pytest.raises(StorageFormatError, match=rf"^{data}: truncated \(5000 bytes; the header says {4096 + 256 * 64}\)$"):
        CameraReader(folder)
    data.write_bytes(b"PK\x03\x04" + original[4:])
    with pytest.raises(StorageFormatError, match=rf"^{data}: not an OMS file \(expected magic b'OMSRING\\x00'\)$"):
        CameraReader(folder)
    future = bytearray(original)
    future[8:12] = (2).to_bytes(4, "little")
    data.write_bytes(bytes(future))
    with pytest.raises(StorageFormatError, match=rf"^{data}: format version 2 is newer than this reader \(it reads 1..1\)$"):
        CameraReader(folder)
    data.write_bytes(original)
    (folder / "index.omsi").unlink()
    with pytest.raises(StorageFormatError, match=rf"^{folder / 'index.omsi'}: missing \(expected the camera's ring and index files\)$"):
        SessionReader(tmp_path / "s")
    (tmp_path / "s" / "manifest.json").unlink()
    with pytest.raises(StorageFormatError, match=r"manifest.json: missing \(expected the session manifest of a session folder\)$"):
        SessionReader(tmp_path / "s")


def test_a_garbled_payload_reads_as_corrupt(tmp_path):
    folder = _session(tmp_path)
    with open(folder / "frames.omsr", "r+b") as handle:
        handle.seek(4096 + 300)  # inside the payload (it starts one 256-byte block in)
        handle.write(b"\xff\x00\xff")
    with CameraReader(folder) as reader:
        record = reader.read(0)
        assert record.kind is RecordKind.CORRUPT and record.detail == "payload checksum mismatch"


def test_a_file_system_without_o_direct_falls_back_and_says_so(tmp_path, monkeypatch, caplog):
    real_open = os.open

    def no_direct(path, flags, *args):
        if flags & os.O_DIRECT:
            raise OSError(errno.EINVAL, "Invalid argument")
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", no_direct)
    with SessionWriter.create(tmp_path / "s", ["cam"], small_config(block=BLOCK, ring_bytes=1 << 20, direct_io=True)) as session:
        assert session.camera("cam").status().direct_io is False
        session.write_frame(meta("cam", 0), pattern(0))
    assert any(r.getMessage().startswith("O_DIRECT is not supported on volume") for r in caplog.records)
    with SessionReader(tmp_path / "s") as reader:
        assert np.array_equal(reader.read("cam", 0).image(), pattern(0))


def test_the_rig_file_takes_the_lossless_encoding(tmp_path):
    import re

    from acquisition.rigfile import load_rig_file

    docs = pathlib.Path(__file__).resolve().parents[1] / "docs" / "rig.md"
    minimal = re.findall(r"```toml\n(.*?)```", docs.read_text(), flags=re.DOTALL)[-1]
    path = tmp_path / "rig.toml"
    path.write_text(minimal.replace('encoding = "raw"', 'encoding = "lossless"'))
    assert load_rig_file(path).storage.encoding is Encoding.LOSSLESS


def test_the_format_doc_matches_the_code():
    from acquisition.storage import format as fmt

    text = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "storage.md").read_text()
    assert f"(format version {fmt.FORMAT_VERSION})" in text.splitlines()[0]
    assert f"Record header ({fmt.RECORD_HEADER_BYTES} bytes)" in text
    assert f"Entry ({fmt.ENTRY_BYTES} bytes)" in text
    for name in fmt.RECORD_HEADER_DTYPE.names + fmt.ENTRY_DTYPE.names + fmt.LIVE_DTYPE.names:
        assert f"| {name} |" in text or f"| {name}," in text or f", {name} |" in text, name
    assert "`OMSRING\\0`" in text and "`OMSINDEX`" in text and "0x46534D4F" in text


def test_the_writers_struct_packing_is_the_formats_numpy_layout():
    """The writer packs record headers and index entries with ``struct`` (cheap per frame);
    readers and recovery decode them with the dtypes: the bytes must be the same."""
    from acquisition.storage import format as fmt
    from acquisition.storage.frame_records import (
        frame_header_fields,
        pack_entry,
        pack_frame_header,
        read_entry,
    )

    m = meta("cam_1", 2**40 + 7)
    m = type(m)(m.camera, m.trigger_index, None, -5, m.host_receive_ns, 32, 16, "Mono8", 32, "incomplete")
    fields = frame_header_fields(m, "Mono8", "incomplete", EncodingCode.JPEG, 0, 1234, 2**64 - 3, b"S" * 16, b"cam_1")
    block = bytearray(BLOCK)
    pack_frame_header(block, fields, seq=99)
    expected = np.zeros(1, fmt.RECORD_HEADER_DTYPE)
    expected[0] = (fmt.RECORD_MAGIC, fmt.FORMAT_VERSION, fmt.RECORD_HEADER_BYTES, 99, 2**40 + 7, fmt.NONE_I64, -5,
                   m.host_receive_ns, 32, 16, 32, 1, 1, 1, 0, 1234, 2**64 - 3, b"S" * 16, b"cam_1", b"", 0)
    assert bytes(block[: fmt.RECORD_HEADER_BYTES]) == fmt.seal(expected).tobytes()
    assert not any(block[fmt.RECORD_HEADER_BYTES :])

    index = memoryview(bytearray(2 * fmt.ENTRY_BYTES))
    pack_entry(index, fmt.ENTRY_BYTES, 7, 2**40 + 7, int(fmt.EntryKind.FRAME), 4096, 8192, 2**62, 2**63 + 1)
    entry = np.zeros(1, fmt.ENTRY_DTYPE)
    entry[0] = (7, 2**40 + 7, 1, 4096, 8192, 2**62, 2**63 + 1, 0)
    assert bytes(index[fmt.ENTRY_BYTES :]) == fmt.seal(entry).tobytes()
    assert read_entry(index, fmt.ENTRY_BYTES) == (7, 2**40 + 7)
    assert read_entry(index, 0) is None  # empty
    index[fmt.ENTRY_BYTES + 20] ^= 0xFF  # torn: the fold check fails
    assert read_entry(index, fmt.ENTRY_BYTES) is None
