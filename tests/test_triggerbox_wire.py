"""Framing, payloads, timer plan and sync code of the trigger-box protocol; and their
agreement with the firmware sources and the written spec."""

from __future__ import annotations

import pathlib
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from trigger.triggerbox_messages import (
    MAX_RATE_MILLIHERTZ,
    MIN_EDGE_CYCLES,
    US_WRAP,
    BoxState,
    BoxStatus,
    Identity,
    InputEvent,
    RateRequest,
    StatusFlag,
    decode_sync_code,
    min_rate_millihertz,
    plan_timer,
    sync_code_level,
    unwrap_us,
)
from trigger.triggerbox_wire import (
    MAX_PAYLOAD,
    PROTOCOL_VERSION,
    CrcMismatch,
    ErrorCode,
    Frame,
    FrameSplitter,
    MessageType,
    WireError,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
    decode_frame,
    encode_frame,
)

REPO = pathlib.Path(__file__).resolve().parents[1]
FIRMWARE_SRC = REPO / "deploy" / "firmware" / "triggerbox" / "src"
SPEC = REPO / "docs" / "triggerbox-protocol.md"
F_CPU = 16_000_000


def test_crc_is_ccitt_false() -> None:
    assert crc16_ccitt_false(b"123456789") == 0x29B1  # the catalogued check value
    assert crc16_ccitt_false(b"") == 0xFFFF


@pytest.mark.parametrize(
    ("raw", "encoded"),
    [  # the examples of Cheshire & Baker's COBS paper, as Wikipedia lists them
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x01"),
        (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255)) + b"\x01"),
        (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    ],
)
def test_cobs_reference_examples(raw: bytes, encoded: bytes) -> None:
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


@given(st.binary(max_size=600))
def test_cobs_round_trip_has_no_zero(raw: bytes) -> None:
    encoded = cobs_encode(raw)
    assert 0 not in encoded
    assert cobs_decode(encoded) == raw


def test_cobs_rejects_bad_codes() -> None:
    with pytest.raises(WireError, match=r"^COBS code 5 at offset 0 runs past the end of 3 bytes$"):
        cobs_decode(b"\x05\x11\x22")
    with pytest.raises(WireError, match=r"^COBS data holds a zero byte at offset 0$"):
        cobs_decode(b"\x00")


@given(
    st.integers(0, 255),
    st.integers(0, 255),
    st.binary(max_size=MAX_PAYLOAD),
)
def test_frame_round_trip(msg_type: int, seq: int, payload: bytes) -> None:
    encoded = encode_frame(Frame(msg_type, seq, payload))
    assert encoded.endswith(b"\x00") and 0 not in encoded[:-1]
    assert decode_frame(encoded[:-1]) == Frame(msg_type, seq, payload)


def test_frame_layout() -> None:
    body = bytes([PROTOCOL_VERSION, MessageType.START, 7, 4]) + (25).to_bytes(4, "little")
    crc = crc16_ccitt_false(body).to_bytes(2, "little")
    encoded = encode_frame(Frame(MessageType.START, 7, (25).to_bytes(4, "little")))
    assert cobs_decode(encoded[:-1]) == body + crc


def test_corrupt_frames_are_refused() -> None:
    good = bytearray(encode_frame(Frame(MessageType.STATUS, 3))[:-1])
    good[2] ^= 0x40
    with pytest.raises(
        CrcMismatch,
        match=r"^frame CRC 0x[0-9A-F]{4} does not match its contents \(computed 0x[0-9A-F]{4}\)$",
    ):
        decode_frame(bytes(good))
    with pytest.raises(
        WireError, match=r"^frame of 3 bytes is shorter than header and CRC \(6 bytes\)$"
    ):
        decode_frame(cobs_encode(b"\x01\x02\x03"))
    body = bytes([1, MessageType.STOP, 1, 9])
    with pytest.raises(
        WireError, match=r"^frame header announces 9 payload bytes, the frame holds 0$"
    ):
        decode_frame(cobs_encode(body + crc16_ccitt_false(body).to_bytes(2, "little")))
    with pytest.raises(ValueError, match=r"^frame payload must be at most 48 bytes, got 49$"):
        Frame(MessageType.ACK, 0, bytes(49))
    with pytest.raises(ValueError, match=r"^frame sequence number must be within 0..255, got 256$"):
        Frame(MessageType.ACK, 256)


def test_splitter_joins_chunks_and_drops_noise() -> None:
    frames = [encode_frame(Frame(MessageType.ACK, seq, bytes([seq, 0, 1]))) for seq in range(3)]
    stream = b"\x00\x00" + b"".join(frames)
    splitter = FrameSplitter()
    found = [
        decode_frame(e) for i in range(0, len(stream), 3) for e in splitter.feed(stream[i : i + 3])
    ]
    assert [frame.seq for frame in found] == [0, 1, 2]
    noise = bytes([0x55]) * 500  # a run without delimiters: discarded, then resynchronised
    assert splitter.feed(noise) == []
    assert [decode_frame(e).seq for e in splitter.feed(b"\x00" + frames[1])] == [1]
    assert splitter.overflows == 1


def test_payloads_round_trip_and_refuse_short_input() -> None:
    identity = Identity(1, (1, 2, 3), F_CPU, 239, MAX_RATE_MILLIHERTZ, 4, "OMS-TriggerBox/328P")
    assert Identity.unpack(identity.pack()) == identity
    status = BoxStatus(
        BoxState.RUNNING, StatusFlag.WATCHDOG_ENABLED, 10, 0, 16000, 8000, 1234, 0, 1
    )
    assert BoxStatus.unpack(status.pack() + b"later fields") == status  # tolerant of additions
    event = InputEvent(2, True, None, 99)
    assert InputEvent.unpack(event.pack()) == event
    with pytest.raises(
        WireError, match=r"^STATUS acknowledgement payload of 3 bytes, expected at least 26$"
    ):
        BoxStatus.unpack(b"\x00\x00\x00")
    with pytest.raises(WireError, match=r"^STATUS reports unknown box state 9$"):
        BoxStatus.unpack(bytes([9]) + bytes(25))


def test_timer_plan_picks_the_finest_prescaler() -> None:
    # 30 Hz: 16 MHz / 8 / 30 = 66667 ticks does not fit 16 bits; /64 gives 8333.3
    plan = plan_timer(30_000, 32768, F_CPU)
    assert plan is not None
    assert (plan.prescaler, plan.ticks, plan.high_ticks) == (64, 8333, 4167)
    kilohertz = plan_timer(1_000_000, 16384, F_CPU)
    assert kilohertz is not None and (kilohertz.period_cycles, kilohertz.high_cycles) == (
        16000,
        4000,
    )


def test_timer_plan_limits() -> None:
    slowest = min_rate_millihertz(F_CPU)
    assert slowest == 239  # 65536 ticks of 1024 cycles: 0.2384 Hz, rounded up
    assert plan_timer(slowest, 32768, F_CPU) is not None
    assert plan_timer(slowest - 1, 32768, F_CPU) is None
    assert plan_timer(MAX_RATE_MILLIHERTZ, 32768, F_CPU) is not None
    assert plan_timer(MAX_RATE_MILLIHERTZ + 1, 32768, F_CPU) is None
    # at 10 kHz a period is 1600 cycles: half of it is enough, 30 % (480 cycles) is not
    assert plan_timer(MAX_RATE_MILLIHERTZ, RateRequest.from_hz(10_000, 0.5).duty, F_CPU) is not None
    assert MIN_EDGE_CYCLES > 0.3 * 1600
    assert plan_timer(MAX_RATE_MILLIHERTZ, RateRequest.from_hz(10_000, 0.3).duty, F_CPU) is None


@given(st.integers(0, 40 * 70_000))
def test_sync_code_blocks_spell_their_number(start: int) -> None:
    levels = [sync_code_level(index) for index in range(start, start + 120)]
    found = decode_sync_code(levels)
    assert len(found) >= 2
    for offset, block in found:
        index = start + offset
        assert index % 40 == 0 and block == (index // 40) % 65536


def test_sync_code_marker_is_unique() -> None:
    levels = [sync_code_level(index) for index in range(40 * 200)]
    triples = [i for i in range(len(levels) - 2) if levels[i] and levels[i + 1] and levels[i + 2]]
    assert triples == list(range(0, 40 * 200, 40))


def _c_enum(header: str, prefix: str) -> dict[str, int]:
    text = (FIRMWARE_SRC / header).read_text()
    return {
        name: int(value, 0)
        for name, value in re.findall(rf"\b{prefix}(\w+) = (0x[0-9A-F]+|\d+)", text)
    }


def test_firmware_speaks_the_same_protocol() -> None:
    """The C enums and constants of the firmware match this module's (no drift)."""
    assert _c_enum("wire.h", "MSG_") == {kind.name: kind.value for kind in MessageType}
    assert _c_enum("wire.h", "ERR_") == {code.name: code.value for code in ErrorCode}
    wire_h = (FIRMWARE_SRC / "wire.h").read_text()
    assert re.search(rf"#define PROTOCOL_VERSION {PROTOCOL_VERSION}\b", wire_h)
    assert re.search(rf"#define MAX_PAYLOAD {MAX_PAYLOAD}\b", wire_h)
    pulses_h = (FIRMWARE_SRC / "pulses.h").read_text()
    assert re.search(rf"#define PULSES_MAX_RATE_MHZ {MAX_RATE_MILLIHERTZ}UL\b", pulses_h)
    assert re.search(rf"#define PULSES_MIN_EDGE_CYCLES {MIN_EDGE_CYCLES}\b", pulses_h)
    main_c = (FIRMWARE_SRC / "main.c").read_text()
    states = dict(re.findall(r"\b(IDLE|CONFIGURED|ARMED|RUNNING|TRIPPED) = (\d)", main_c))
    assert {name: int(value) for name, value in states.items()} == {
        s.name: s.value for s in BoxState
    }


def test_spec_documents_this_version_and_every_message() -> None:
    spec = SPEC.read_text()
    assert re.search(rf"^Protocol version: {PROTOCOL_VERSION}$", spec, re.MULTILINE)
    for kind in MessageType:
        assert re.search(rf"^\| 0x{kind.value:02X} \| `{kind.name}` \|", spec, re.MULTILINE), kind
    for code in ErrorCode:
        assert re.search(rf"^\| {code.value} \| `{code.name}` \|", spec, re.MULTILINE), code


def test_input_event_time_is_unwrapped_by_its_pulse_index() -> None:
    period_s = 1 / 30
    # pulse 200000 at 30 Hz is 6666.7 s after START: the 32-bit µs clock wrapped once
    late = InputEvent(0, True, 200_000, (6_666_680_000) % US_WRAP)
    assert unwrap_us(late, period_s).us_since_start == 6_666_680_000
    early = InputEvent(0, True, 3, 100_500)
    assert unwrap_us(early, period_s) == early
    assert unwrap_us(InputEvent(1, False, None, 7), period_s) == InputEvent(1, False, None, 7)
