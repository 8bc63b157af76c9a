"""Payloads of the trigger-box protocol (docs/triggerbox-protocol.md), the firmware's timer
plan and the optical sync code: pure functions shared by the driver and the emulator.

Every multi-byte field is little-endian. A receiver accepts payloads longer than it
expects (later minor versions append fields) and refuses shorter ones. Every value read
from the box is checked like user input (a broken or hostile box must give a clear
error, never a ZeroDivisionError deep in the driver): ``unpack`` raises WireError
naming the field and the value.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from trigger.triggerbox_wire import MessageType, WireError

NO_PULSE_YET = 0xFFFF_FFFF  # pulse index of an input event before the first pulse
DUTY_SCALE = 65536  # duty cycle travels as a fraction of 65536
PRESCALERS = (1, 8, 64, 256, 1024)  # what the AVR's 16-bit Timer1 offers
TIMER_MAX_TICKS = 65536
MIN_EDGE_CYCLES = 640  # shortest high or low phase: 40 µs at 16 MHz, time for the burst-stop ISR
MAX_RATE_MILLIHERTZ = 10_000_000  # 10 kHz: one interrupt a pulse leaves the UART time to work
SYNC_BLOCK_PULSES = 40
SYNC_MARKER = (True, True, True, False)
SYNC_BITS = 16


class BoxState(enum.IntEnum):
    IDLE = 0  # no rate set
    CONFIGURED = 1  # rate set, output off
    ARMED = 2  # timer loaded, counter cleared: START pulses at once
    RUNNING = 3
    TRIPPED = 4  # the watchdog stopped the output; STOP or ARM clears it


class StatusFlag(enum.IntFlag):
    WATCHDOG_ENABLED = 0x01
    WATCHDOG_TRIPPED = 0x02
    SYNC_CODE_ENABLED = 0x04


_IDENTITY = struct.Struct("<BBBBIIIB")
_RATE = struct.Struct("<IH")
_TIMING = struct.Struct("<II")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
_U8 = struct.Struct("<B")
_STATUS = struct.Struct("<BBIIIIIHH")
_NAK = struct.Struct("<BB")
_INPUT = struct.Struct("<BBII")
_COUNT_TIME = struct.Struct("<II")
NAME_MAX = 24


def _unpack(layout: struct.Struct, payload: bytes, what: str) -> tuple[int, ...]:
    if len(payload) < layout.size:
        raise WireError(f"{what} payload of {len(payload)} bytes, expected at least {layout.size}")
    return layout.unpack_from(payload)


@dataclass(frozen=True)
class Identity:
    protocol_version: int
    firmware_version: tuple[int, int, int]
    f_cpu_hz: int
    min_rate_millihertz: int  # millihertz
    max_rate_millihertz: int
    input_lines: int
    name: str

    def pack(self) -> bytes:
        major, minor, patch = self.firmware_version
        fixed = _IDENTITY.pack(
            self.protocol_version, major, minor, patch, self.f_cpu_hz,
            self.min_rate_millihertz, self.max_rate_millihertz, self.input_lines,
        )  # fmt: skip
        return fixed + self.name.encode("ascii")[:NAME_MAX]

    @classmethod
    def unpack(cls, payload: bytes) -> Identity:
        proto, major, minor, patch, f_cpu, low, high, lines = _unpack(
            _IDENTITY, payload, "IDENTITY"
        )
        name = payload[_IDENTITY.size :].decode("ascii", errors="replace")
        if f_cpu <= 0:
            raise WireError(f"IDENTITY f_cpu_hz is {f_cpu}, expected > 0")
        if not 0 < low <= high:
            raise WireError(
                f"IDENTITY rate range is {low}..{high} mHz, expected 0 < min_rate_millihertz <= max_rate_millihertz"
            )
        if not name.isprintable():
            raise WireError(f"IDENTITY name {name!r} is not printable ASCII")
        return cls(proto, (major, minor, patch), f_cpu, low, high, lines, name)

    @property
    def firmware(self) -> str:
        return ".".join(str(part) for part in self.firmware_version)


@dataclass(frozen=True)
class RateRequest:
    rate_millihertz: int
    duty: int  # fraction of DUTY_SCALE

    def pack(self) -> bytes:
        return _RATE.pack(self.rate_millihertz, self.duty)

    @classmethod
    def unpack(cls, payload: bytes) -> RateRequest:
        return cls(*_unpack(_RATE, payload, "SET_RATE"))

    @classmethod
    def from_hz(cls, rate_hz: float, duty_cycle: float) -> RateRequest:
        return cls(
            round(rate_hz * 1000), min(DUTY_SCALE - 1, max(1, round(duty_cycle * DUTY_SCALE)))
        )


@dataclass(frozen=True)
class Timing:
    """What a SET_RATE reached, in CPU cycles (the ACK of SET_RATE carries it)."""

    period_cycles: int
    high_cycles: int

    def pack(self) -> bytes:
        return _TIMING.pack(self.period_cycles, self.high_cycles)

    @classmethod
    def unpack(cls, payload: bytes) -> Timing:
        period, high = _unpack(_TIMING, payload, "SET_RATE acknowledgement")
        check_phases(period, high, "SET_RATE acknowledgement")
        return cls(period, high)


def check_phases(period_cycles: int, high_cycles: int, what: str) -> None:
    """A pulse period the box reports must have a high and a low phase."""
    if period_cycles <= 0:
        raise WireError(f"{what} period_cycles is {period_cycles}, expected > 0")
    if not 0 < high_cycles < period_cycles:
        raise WireError(
            f"{what} high_cycles is {high_cycles}, expected within 1..{period_cycles - 1} "
            f"(period_cycles {period_cycles})"
        )


@dataclass(frozen=True)
class BoxStatus:
    state: BoxState
    flags: StatusFlag
    pulses: int  # pulses completed since ARM
    target: int  # burst length; 0 free-running
    period_cycles: int
    high_cycles: int
    us_since_start: int
    events_dropped: int
    rx_errors: int  # frames the box discarded (bad CRC, bad COBS, overlong)

    def pack(self) -> bytes:
        return _STATUS.pack(
            self.state, self.flags, self.pulses, self.target, self.period_cycles,
            self.high_cycles, self.us_since_start, self.events_dropped, self.rx_errors,
        )  # fmt: skip

    @classmethod
    def unpack(cls, payload: bytes) -> BoxStatus:
        state, flags, *rest = _unpack(_STATUS, payload, "STATUS acknowledgement")
        try:
            box_state = BoxState(state)
        except ValueError:
            raise WireError(f"STATUS reports unknown box state {state}") from None
        status = cls(box_state, StatusFlag(flags), *rest)
        if box_state is not BoxState.IDLE:  # an idle box has no rate yet: its period is 0
            check_phases(status.period_cycles, status.high_cycles, "STATUS acknowledgement")
        return status


@dataclass(frozen=True)
class Nak:
    refused_type: int
    code: int

    def pack(self) -> bytes:
        return _NAK.pack(self.refused_type, self.code)

    @classmethod
    def unpack(cls, payload: bytes) -> Nak:
        return cls(*_unpack(_NAK, payload, "NAK"))


@dataclass(frozen=True)
class InputEvent:
    """An input line changed level: which pulse it fell in and when, since START."""

    line: int
    level: bool
    pulse_index: int | None  # None: before the first pulse
    us_since_start: int

    def pack(self) -> bytes:
        index = NO_PULSE_YET if self.pulse_index is None else self.pulse_index
        return _INPUT.pack(self.line, int(self.level), index, self.us_since_start)

    @classmethod
    def unpack(cls, payload: bytes) -> InputEvent:
        line, level, index, us = _unpack(_INPUT, payload, "EVENT_INPUT")
        return cls(line, bool(level), None if index == NO_PULSE_YET else index, us)


@dataclass(frozen=True)
class BurstComplete:
    pulses: int
    us_since_start: int

    def pack(self) -> bytes:
        return _COUNT_TIME.pack(self.pulses, self.us_since_start)

    @classmethod
    def unpack(cls, payload: bytes) -> BurstComplete:
        return cls(*_unpack(_COUNT_TIME, payload, "EVENT_BURST_COMPLETE"))


@dataclass(frozen=True)
class WatchdogExpired:
    pulses: int
    us_since_start: int

    def pack(self) -> bytes:
        return _COUNT_TIME.pack(self.pulses, self.us_since_start)

    @classmethod
    def unpack(cls, payload: bytes) -> WatchdogExpired:
        return cls(*_unpack(_COUNT_TIME, payload, "EVENT_WATCHDOG"))


@dataclass(frozen=True)
class Boot:
    reset_flags: int  # the AVR's MCUSR: 1 power-on, 2 external, 4 brown-out, 8 watchdog

    def pack(self) -> bytes:
        return _U8.pack(self.reset_flags)

    @classmethod
    def unpack(cls, payload: bytes) -> Boot:
        return cls(*_unpack(_U8, payload, "EVENT_BOOT"))


US_WRAP = 1 << 32  # the box's microsecond clock is 32 bits: it wraps every 71.6 min


def unwrap_us(event: InputEvent, period_s: float) -> InputEvent:
    """The event with its time since START unwrapped, using its pulse index to tell
    which 2^32 µs wrap it is in (the pulse index is exact, the clock is not wide enough)."""
    if event.pulse_index is None:
        return event
    expected_us = event.pulse_index * period_s * 1e6
    wraps = round((expected_us - event.us_since_start) / US_WRAP)
    if wraps <= 0:
        return event
    return InputEvent(
        event.line, event.level, event.pulse_index, event.us_since_start + wraps * US_WRAP
    )


BoxEvent = InputEvent | BurstComplete | WatchdogExpired | Boot

EVENT_TYPES: dict[
    int, type[InputEvent] | type[BurstComplete] | type[WatchdogExpired] | type[Boot]
] = {
    MessageType.EVENT_INPUT: InputEvent,
    MessageType.EVENT_BURST_COMPLETE: BurstComplete,
    MessageType.EVENT_WATCHDOG: WatchdogExpired,
    MessageType.EVENT_BOOT: Boot,
}


def pack_u32(value: int) -> bytes:
    return _U32.pack(value)


def unpack_u32(payload: bytes, what: str) -> int:
    return _unpack(_U32, payload, what)[0]


def pack_u16(value: int) -> bytes:
    return _U16.pack(value)


def unpack_u16(payload: bytes, what: str) -> int:
    return _unpack(_U16, payload, what)[0]


def unpack_u8(payload: bytes, what: str) -> int:
    return _unpack(_U8, payload, what)[0]


@dataclass(frozen=True)
class TimerPlan:
    prescaler: int
    ticks: int  # timer ticks a period (ICR1 = ticks - 1)
    high_ticks: int  # ticks the output is high (OCR1A = high_ticks - 1)

    @property
    def period_cycles(self) -> int:
        return self.prescaler * self.ticks

    @property
    def high_cycles(self) -> int:
        return self.prescaler * self.high_ticks


def min_rate_millihertz(f_cpu_hz: int) -> int:
    """The slowest rate Timer1 reaches: 65536 ticks of the largest prescaler, rounded up."""
    return math.ceil(f_cpu_hz * 1000 / (TIMER_MAX_TICKS * PRESCALERS[-1]))


def plan_timer(rate_millihertz: int, duty: int, f_cpu_hz: int) -> TimerPlan | None:
    """The firmware's choice of prescaler and compare values, or None when out of reach.

    The smallest prescaler that fits the period in 16 bits gives the finest resolution;
    both phases must last MIN_EDGE_CYCLES. Mirrors ``plan_timer`` in the firmware.
    """
    if not (min_rate_millihertz(f_cpu_hz) <= rate_millihertz <= MAX_RATE_MILLIHERTZ and 0 < duty < DUTY_SCALE):
        return None
    for prescaler in PRESCALERS:
        divisor = rate_millihertz * prescaler
        ticks = (f_cpu_hz * 1000 + divisor // 2) // divisor
        if ticks <= TIMER_MAX_TICKS:
            break
    else:
        return None
    high = min(ticks - 1, max(1, (ticks * duty + DUTY_SCALE // 2) // DUTY_SCALE))
    if min(high, ticks - high) * prescaler < MIN_EDGE_CYCLES:
        return None
    return TimerPlan(prescaler, ticks, high)


def sync_code_level(pulse_index: int) -> bool:
    """The sync LED during pulse ``pulse_index``: blocks of 40 pulses that spell the block number.

    A block starts at every multiple of 40: marker on,on,on,off; then the block number
    (16 bits, most significant first) Manchester-coded, bit 1 = on,off and bit 0 =
    off,on; then four offs. Manchester never holds a level three times, so the only
    three ons in a row open a block, and the block at index 40·n carries n mod 65536.
    """
    position = pulse_index % SYNC_BLOCK_PULSES
    block = (pulse_index // SYNC_BLOCK_PULSES) % (1 << SYNC_BITS)
    if position < len(SYNC_MARKER):
        return SYNC_MARKER[position]
    symbol = position - len(SYNC_MARKER)
    if symbol >= 2 * SYNC_BITS:
        return False
    bit = (block >> (SYNC_BITS - 1 - symbol // 2)) & 1
    return bool(bit) if symbol % 2 == 0 else not bit


def decode_sync_code(levels: Sequence[bool]) -> list[tuple[int, int]]:
    """(offset in ``levels``, block number) for each complete block seen, e.g. by a camera.

    ``levels`` is the LED as seen in consecutive frames; the pulse index of the frame at
    the offset is 40·block (mod 40·65536). Blocks whose Manchester pairs break are skipped.
    """
    found: list[tuple[int, int]] = []
    marker = list(SYNC_MARKER)
    for offset in range(max(0, len(levels) - len(marker) - 2 * SYNC_BITS + 1)):
        if list(levels[offset : offset + len(marker)]) != marker:
            continue
        block = 0
        for bit in range(SYNC_BITS):
            first = offset + len(marker) + 2 * bit
            if levels[first] == levels[first + 1]:
                break
            block = (block << 1) | int(levels[first])
        else:
            found.append((offset, block))
    return found
