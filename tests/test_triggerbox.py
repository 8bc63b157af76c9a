"""The trigger-box driver against its emulator, through real serial I/O on a pseudo-terminal."""

from __future__ import annotations

import re
import threading
from collections.abc import Iterator

import pytest

from trigger.emulators.pty_port import LineAssembler, PtyServer
from trigger.emulators.triggerbox import Fault, TriggerBoxEmulator
from trigger.protocol import (
    TriggerConfig,
    TriggerConfigurationError,
    TriggerError,
    TriggerGenerator,
    TriggerProtocolError,
    TriggerState,
    TriggerTimeout,
    WrongInstrument,
)
from trigger.triggerbox import TriggerBox
from trigger.triggerbox_messages import (
    Boot,
    BoxEvent,
    BoxState,
    BurstComplete,
    InputEvent,
    WatchdogExpired,
)
from trigger.triggerbox_wire import ErrorCode, MessageType

pytestmark = pytest.mark.system

FAST = 0.3  # reply timeout: short, since the emulator answers at once
WAIT_S = 10.0


@pytest.fixture(autouse=True)
def no_threads_left() -> Iterator[None]:
    before = set(threading.enumerate())
    yield
    left = [
        thread for thread in threading.enumerate() if thread not in before and thread.is_alive()
    ]
    assert left == []


@pytest.fixture
def emulator() -> Iterator[TriggerBoxEmulator]:
    with TriggerBoxEmulator() as emulator:
        yield emulator


@pytest.fixture
def box(emulator: TriggerBoxEmulator) -> Iterator[TriggerBox]:
    with TriggerBox(emulator.port, timeout_s=FAST) as box:
        yield box


def test_conforms_to_the_trigger_generator_protocol(box: TriggerBox) -> None:
    assert isinstance(box, TriggerGenerator)


def test_identify_names_the_box_and_its_firmware(box: TriggerBox) -> None:
    assert box.identify() == "OMS-TriggerBox/emulator firmware 1.0.0"
    assert box.status().state is TriggerState.IDLE


def test_handshake_waits_for_a_box_that_is_still_booting() -> None:
    with (
        TriggerBoxEmulator(boot_delay_s=0.5) as emulator,
        TriggerBox(emulator.port, identify_retry_s=0.1, boot_timeout_s=WAIT_S) as box,
    ):
        assert box.identity.name == "OMS-TriggerBox/emulator"
        assert emulator.commands.count(MessageType.IDENTIFY) == 1  # earlier tries were lost


def test_handshake_retries_past_garbled_answers(emulator: TriggerBoxEmulator) -> None:
    emulator.misbehave(Fault.GARBLED_REPLY, on=MessageType.IDENTIFY, times=2)
    with TriggerBox(emulator.port, identify_retry_s=0.1, boot_timeout_s=WAIT_S) as box:
        assert box.identity.firmware == "1.0.0"
    assert emulator.commands.count(MessageType.IDENTIFY) == 3


def test_a_box_of_another_protocol_version_is_the_wrong_instrument() -> None:
    with (
        TriggerBoxEmulator(protocol_version=2) as emulator,
        pytest.raises(
            WrongInstrument,
            match=rf"^trigger box on {re.escape(emulator.port)}: OMS-TriggerBox/emulator speaks "
            r"protocol 2 with firmware 1.0.0; expected protocol 1 and firmware >= 1.0.0$",
        ),
    ):
        TriggerBox(emulator.port, timeout_s=FAST)


def test_rate_is_quantised_like_the_firmware_timer(box: TriggerBox) -> None:
    box.configure(TriggerConfig(rate_hz=30.0))
    # 16 MHz / 64 = 250 kHz timer clock; 8333 ticks a period
    assert box.status().rate_hz == pytest.approx(250_000 / 8333, rel=1e-12)
    assert box.status().state is TriggerState.CONFIGURED


def test_arm_then_an_exact_burst(box: TriggerBox, emulator: TriggerBoxEmulator) -> None:
    seen: list[int] = []
    emulator.subscribe(lambda pulse: seen.append(pulse.index))
    box.configure(TriggerConfig(rate_hz=500.0))
    box.arm()
    assert box.status().state is TriggerState.ARMED
    assert seen == []
    box.start(pulses=12)
    done = box.wait_event(BurstComplete, WAIT_S)
    assert done == BurstComplete(pulses=12, us_since_start=done.us_since_start)
    status = box.status()
    assert (status.state, status.pulses_requested, status.pulses_emitted) == (
        TriggerState.CONFIGURED, 12, 12
    )  # fmt: skip
    assert seen == list(range(12)) and status.errors == ()


def test_a_box_that_overshoots_a_burst_is_reported(
    box: TriggerBox, emulator: TriggerBoxEmulator
) -> None:
    emulator.overshoot_bursts(3)
    box.configure(TriggerConfig(rate_hz=500.0))
    box.start(pulses=5)  # from CONFIGURED: start arms first
    box.wait_event(BurstComplete, WAIT_S)
    status = box.status()
    assert status.pulses_emitted == 8
    assert status.errors == ("burst of 5 asked, the box counted 8",)


def test_free_running_start_stop_and_count(box: TriggerBox, emulator: TriggerBoxEmulator) -> None:
    box.configure(TriggerConfig(rate_hz=1000.0))
    box.start()
    assert emulator.pulses.wait_for_pulses(20, WAIT_S)
    assert box.status().state is TriggerState.RUNNING
    box.stop()
    box.stop()  # idempotent
    status = box.status()
    assert status.state is TriggerState.CONFIGURED and not emulator.running
    assert status.pulses_requested is None
    assert status.pulses_emitted == emulator.pulses.pulses_emitted >= 20


def test_input_events_line_up_with_pulses(emulator: TriggerBoxEmulator) -> None:
    received: list[BoxEvent] = []
    with TriggerBox(emulator.port, timeout_s=FAST) as box, box.subscribe(received.append):
        box.configure(TriggerConfig(rate_hz=1000.0))
        box.arm()
        emulator.set_input(0, True)  # before the first pulse
        box.start()
        assert emulator.pulses.wait_for_pulses(10, WAIT_S)
        emulator.set_input(3, False)
        box.wait_event(InputEvent, WAIT_S)
        second = box.wait_event(InputEvent, WAIT_S)
        box.stop()
        assert isinstance(second, InputEvent)
        assert (second.line, second.level) == (3, False)
        assert second.pulse_index is not None and second.pulse_index >= 9
        inputs = [event for event in received if isinstance(event, InputEvent)]
        assert inputs[0] == InputEvent(0, True, None, 0)
        assert inputs[1] == second
        assert [e for e in box.events() if isinstance(e, InputEvent)] == []  # taken by waits


def test_watchdog_keeps_running_with_heartbeats_and_stops_a_silent_host(
    emulator: TriggerBoxEmulator,
) -> None:
    with TriggerBox(emulator.port, timeout_s=FAST, watchdog_s=0.15) as box:
        box.configure(TriggerConfig(rate_hz=1000.0))
        box.start()
        assert emulator.pulses.wait_for_pulses(400, WAIT_S)  # well past the timeout
        assert box.status().state is TriggerState.RUNNING
    assert emulator.pulses.wait_until_idle(WAIT_S)  # closed: no heartbeats, the box trips
    assert emulator.state is BoxState.TRIPPED
    with TriggerBox(emulator.port, timeout_s=FAST) as box:
        assert box.status().state is TriggerState.FAULT
        box.stop()
        assert box.status().state is TriggerState.CONFIGURED


def test_watchdog_off_by_default(box: TriggerBox, emulator: TriggerBoxEmulator) -> None:
    box.configure(TriggerConfig(rate_hz=1000.0))
    box.start()
    assert "watchdog off" in box.status().detail
    assert emulator.pulses.wait_for_pulses(300, WAIT_S)
    assert emulator.running
    assert not any(isinstance(event, WatchdogExpired) for event in box.events())
    box.stop()


def test_a_box_that_resets_mid_session_is_a_fault(
    box: TriggerBox, emulator: TriggerBoxEmulator
) -> None:
    box.configure(TriggerConfig(rate_hz=1000.0))
    box.start()
    emulator.reset()
    box.wait_event(Boot, WAIT_S)
    status = box.status()
    assert (status.state, status.pulses_emitted) == (TriggerState.FAULT, 0)
    assert status.errors == ("the box reset mid-session (reset flags 0x02)",)
    box.configure(TriggerConfig(rate_hz=1000.0))  # a new configure starts over
    assert box.status().state is TriggerState.CONFIGURED


def test_wrong_port() -> None:
    with pytest.raises(
        TriggerError,
        match=r"^cannot open serial port '/dev/no-such-box' for the trigger box: .*No such file.*$",
    ):
        TriggerBox("/dev/no-such-box")


def test_silent_device_times_out(emulator: TriggerBoxEmulator) -> None:
    emulator.go_silent()
    with pytest.raises(
        TriggerTimeout,
        match=rf"^trigger box on {re.escape(emulator.port)}: no reply to IDENTIFY within 0.5 s "
        r"\(\d+ tries\); expected an OMS-TriggerBox$",
    ):
        TriggerBox(emulator.port, boot_timeout_s=0.5, identify_retry_s=0.1)


def test_wrong_instrument_by_name() -> None:
    with (
        TriggerBoxEmulator(name="Blinky") as emulator,
        pytest.raises(
            WrongInstrument,
            match=rf"^trigger box on {re.escape(emulator.port)}: the device identifies as 'Blinky'; "
            r"expected a name starting with 'OMS-TriggerBox'$",
        ),
    ):
        TriggerBox(emulator.port, timeout_s=FAST)


def test_wrong_instrument_that_speaks_text() -> None:
    """An SCPI-like instrument answers every line with text: no frame decodes."""
    expected = (
        r"the device answered IDENTIFY with \d+ bytes in 0.5 s, not one a valid frame; expected "
        r"an OMS-TriggerBox \(another instrument, or a baud rate mismatch\?\)$"
    )
    other = PtyServer(LineAssembler(lambda line: "-113,Undefined header", b"\x00"))
    with (
        other,
        pytest.raises(
            WrongInstrument, match=rf"^trigger box on {re.escape(other.port)}: {expected}"
        ),
    ):
        TriggerBox(other.port, boot_timeout_s=0.5, identify_retry_s=0.1)


def test_rate_out_of_range_names_port_and_range(
    box: TriggerBox, emulator: TriggerBoxEmulator
) -> None:
    with pytest.raises(
        TriggerConfigurationError,
        match=rf"^trigger box on {re.escape(box.port)}: rate_hz 20000.0 is out of range; "
        r"the firmware's timer reaches 0.239..10000 Hz; the output was stopped$",
    ):
        box.configure(TriggerConfig(rate_hz=20000.0))
    assert box.status().state is TriggerState.FAULT
    assert emulator.commands[-2:] == [MessageType.STOP, MessageType.STATUS]


def test_levels_other_than_ttl_are_refused(box: TriggerBox) -> None:
    with pytest.raises(
        TriggerConfigurationError,
        match=r"^trigger box on .*: the output is fixed 0/5 V TTL; got low_v=0.0, high_v=3.3; "
        r"the output was stopped$",
    ):
        box.configure(TriggerConfig(rate_hz=30.0, high_v=3.3))


def test_garbled_reply_while_starting_leaves_the_output_stopped(
    box: TriggerBox, emulator: TriggerBoxEmulator
) -> None:
    box.configure(TriggerConfig(rate_hz=1000.0))
    box.arm()
    emulator.misbehave(Fault.GARBLED_REPLY, on=MessageType.START)
    with pytest.raises(
        TriggerProtocolError,
        match=rf"^trigger box on {re.escape(box.port)}: the reply to START was garbled "
        r"\(frame CRC 0x[0-9A-F]{4} does not match its contents \(computed 0x[0-9A-F]{4}\)\); "
        r"expected an ACK with sequence number \d+; the output was stopped$",
    ):
        box.start()
    assert not emulator.running and emulator.pulse_count > 0  # it had started, then stopped
    assert box.status().state is TriggerState.FAULT
    box.arm()  # a fresh arm clears the fault
    assert box.status().state is TriggerState.ARMED


def test_lost_reply_while_starting_times_out_and_stops(
    box: TriggerBox, emulator: TriggerBoxEmulator
) -> None:
    box.configure(TriggerConfig(rate_hz=1000.0))
    box.arm()
    emulator.misbehave(Fault.NO_REPLY, on=MessageType.START)
    with pytest.raises(
        TriggerTimeout,
        match=rf"^trigger box on {re.escape(box.port)}: no reply to START within 0.3 s; "
        r"the output was stopped$",
    ):
        box.start(pulses=100_000)
    assert not emulator.running


def test_error_reply_is_reported_with_its_code(
    box: TriggerBox, emulator: TriggerBoxEmulator
) -> None:
    emulator.misbehave(Fault.ERROR_REPLY, on=MessageType.SET_RATE, code=ErrorCode.OUT_OF_RANGE)
    with pytest.raises(
        TriggerConfigurationError,
        match=rf"^trigger box on {re.escape(box.port)} refused SET_RATE: OUT_OF_RANGE "
        r"\(value out of the box's range\); the output was stopped$",
    ):
        box.configure(TriggerConfig(rate_hz=30.0))
    emulator.misbehave(Fault.ERROR_REPLY, on=MessageType.ARM)
    box.configure(TriggerConfig(rate_hz=30.0))
    with pytest.raises(
        TriggerProtocolError,
        match=r"^trigger box on .* refused ARM: BAD_STATE \(command not allowed in the box's "
        r"present state\); the output was stopped$",
    ):
        box.arm()


def test_dropped_connection_mid_session(emulator: TriggerBoxEmulator) -> None:
    with TriggerBox(emulator.port, timeout_s=FAST, watchdog_s=0.1) as box:
        box.configure(TriggerConfig(rate_hz=1000.0))
        box.start()
        emulator.misbehave(Fault.DROP_CONNECTION, on=MessageType.STATUS)
        with pytest.raises(
            TriggerError,
            match=rf"^trigger box on {re.escape(box.port)}: connection lost \(.*\) while waiting for the reply to STATUS$",
        ):
            box.status()
        with pytest.raises(
            TriggerError, match=r"^trigger box on .*: connection lost \(.*\); cannot send STOP$"
        ):
            box.stop()
    # the host is gone; the box's watchdog stops the pulses on its own
    assert emulator.pulses.wait_until_idle(WAIT_S)
    assert emulator.state is BoxState.TRIPPED


def test_closed_session(emulator: TriggerBoxEmulator) -> None:
    box = TriggerBox(emulator.port, timeout_s=FAST)
    box.close()
    box.close()
    box.stop()  # safe in any state
    assert box.status().state is TriggerState.CLOSED
    with pytest.raises(
        TriggerError, match=r"^trigger box on .*: cannot configure: this session is closed$"
    ):
        box.configure(TriggerConfig())


def test_bad_burst_length_is_refused_before_anything_is_sent(box: TriggerBox) -> None:
    box.configure(TriggerConfig(rate_hz=30.0))
    with pytest.raises(
        TriggerConfigurationError,
        match=(
            r"^trigger box on .*: the number of pulses must be a whole number within "
            r"1\.\.4294967295 \(leave it out to free-run\), got 0$"
        ),
    ):
        box.start(pulses=0)
    assert box.status().state is TriggerState.CONFIGURED


def test_an_illegal_verb_names_the_box_state(box: TriggerBox) -> None:
    with pytest.raises(
        TriggerError,
        match=(
            r"^trigger box on .*: cannot arm in state 'idle' \(configure first\); "
            r"arm is legal in: armed, configured, fault$"
        ),
    ):
        box.arm()
    box.configure(TriggerConfig(rate_hz=100.0))
    box.start()
    with pytest.raises(
        TriggerError,
        match=(
            r"^trigger box on .*: cannot start in state 'running'; start is legal in: armed, configured$"
        ),
    ):
        box.start()
    box.configure(TriggerConfig(rate_hz=200.0))  # a running box is stopped, then reconfigured
    assert box.status().state is TriggerState.CONFIGURED
