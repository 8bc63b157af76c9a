"""The 33120A driver against its emulator, through real serial I/O on a pseudo-terminal."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator

import pytest
import serial

from trigger.agilent33120a import Agilent33120A
from trigger.agilent33120a_limits import check_burst, max_burst_pulses
from trigger.emulators.agilent33120a import Agilent33120AEmulator
from trigger.emulators.agilent33120a_state import Shape
from trigger.emulators.scpi_instrument import (
    DATA_OUT_OF_RANGE,
    QUEUE_OVERFLOW,
    TRIGGER_IGNORED,
    ErrorQueue,
)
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
from trigger.scpi import ScpiError, header_matches, parse_error_entry

TIMEOUT_S = 0.3
FAST = TriggerConfig(rate_hz=1000.0)  # ms-scale pulses keep the tests quick


@pytest.fixture(autouse=True)
def no_threads_left_behind() -> Iterator[None]:
    before = set(threading.enumerate())
    yield
    assert set(threading.enumerate()) <= before


@pytest.fixture
def emulator() -> Iterator[Agilent33120AEmulator]:
    with Agilent33120AEmulator() as served:
        yield served


@pytest.fixture
def generator(emulator: Agilent33120AEmulator) -> Iterator[Agilent33120A]:
    driver = Agilent33120A(emulator.port, timeout_s=TIMEOUT_S)
    yield driver
    driver.close()


def armed(generator: Agilent33120A, config: TriggerConfig = FAST) -> Agilent33120A:
    generator.configure(config)
    generator.arm()
    return generator


# --- pure parts ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("pattern", "header", "matches"),
    [
        ("[SOURce:]FREQuency", "FREQ", True),
        ("[SOURce:]FREQuency", "source:frequency", True),
        ("[SOURce:]FREQuency", "FREQU", False),
        ("[SOURce:]FREQuency?", "FREQ", False),
        ("SYSTem:ERRor?", "syst:err?", True),
        ("BM:NCYCles", "BM:NCYC", True),
        ("OUTPut:LOAD", "OUTP:LOAD:X", False),
        ("*IDN?", "*idn?", True),
    ],
)
def test_scpi_header_matching(pattern: str, header: str, matches: bool) -> None:
    assert header_matches(pattern, header) is matches


def test_error_entries_parse_and_bad_ones_are_named() -> None:
    assert parse_error_entry('-222,"Data out of range"') == ScpiError(-222, "Data out of range")
    assert not parse_error_entry('+0,"No error"').is_error
    with pytest.raises(ValueError, match=r"^not an SCPI error-queue entry .*: 'garbage'$"):
        parse_error_entry("garbage")


def test_error_queue_holds_twenty_with_overflow_last() -> None:
    queue = ErrorQueue()
    for _ in range(25):
        queue.push(DATA_OUT_OF_RANGE)
    entries = queue.entries()
    assert len(entries) == 20 and entries[-1] == QUEUE_OVERFLOW
    assert [queue.pop() for _ in range(21)][-1].code == 0


def test_burst_limits() -> None:
    assert max_burst_pulses(30.0) == 15_000
    assert max_burst_pulses(1.0) == 500
    assert max_burst_pulses(100.0) == 50_000
    with pytest.raises(
        TriggerConfigurationError,
        match=r"^P: a burst of 15,001 pulses at 30 Hz is beyond the 33120A \(below 100 Hz a burst lasts at most 500 s: "
        r"at most 15,000 pulses at this rate\); free-run instead \(no pulse count\) for longer sessions$",
    ):
        check_burst(15_001, 30.0, "P")
    with pytest.raises(
        TriggerConfigurationError,
        match=r"^P: a burst of 50,001 pulses at 1000 Hz is beyond the 33120A \(a burst has at most 50,000 cycles",
    ):
        check_burst(50_001, 1000.0, "P")
    with pytest.raises(
        TriggerConfigurationError,
        match=r"^P: the number of pulses must be a whole number ≥ 1 \(leave it out to free-run\), got 0$",
    ):
        check_burst(0, 30.0, "P")


# --- through the serial line ---------------------------------------------------------


@pytest.mark.system
def test_connect_goes_remote_and_identifies(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    assert isinstance(generator, TriggerGenerator)
    assert generator.identify() == "HEWLETT-PACKARD,33120A,0,7.0-5.0-1.0"
    assert emulator.remote
    assert emulator.commands()[:3] == ["SYST:REM", "*CLS", "*IDN?"]
    assert emulator.output().shape is Shape.SIN  # opening changes no output


@pytest.mark.system
def test_configure_sets_high_impedance_and_leaves_output_stopped(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    armed(generator, TriggerConfig(rate_hz=30.0, duty_cycle=0.25))
    output = emulator.output()
    assert (output.shape, output.high_v, output.high_z_load, output.duty_cycle_pct) == (
        Shape.DC,
        0.0,
        True,
        25.0,
    )
    assert not output.pulsing and emulator.pulses.pulses_emitted == 0
    assert generator.status().state is TriggerState.ARMED


@pytest.mark.system
def test_free_running_pulses_0_to_5_v_until_stop_and_close_leaves_it_running(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    armed(generator).start()
    assert emulator.pulses.wait_for_pulses(5, timeout_s=5.0)
    output = emulator.output()
    assert (output.shape, output.frequency_hz, output.low_v, output.high_v) == (
        Shape.SQU,
        1000.0,
        0.0,
        5.0,
    )
    status = generator.status()
    assert (
        status.state,
        status.rate_hz,
        status.pulses_requested,
        status.pulses_emitted,
        status.counts_pulses,
    ) == (TriggerState.RUNNING, 1000.0, None, None, False)
    assert status.detail.startswith(
        "free-running square wave at 1000 Hz, 0–5 V; the 33120A counts no pulses"
    )
    generator.close()
    assert emulator.output().pulsing
    again = Agilent33120A(emulator.port, timeout_s=TIMEOUT_S)
    try:
        assert again.status().state is TriggerState.RUNNING
        again.stop()
        assert not emulator.output().pulsing and emulator.output().shape is Shape.DC
        again.stop()  # any number of times
    finally:
        again.close()


@pytest.mark.system
def test_burst_gives_exactly_the_requested_pulses_and_none_while_setting_up(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    armed(generator).start(7)
    assert emulator.pulses.wait_until_idle(timeout_s=5.0)
    assert emulator.pulses.pulses_emitted == 7
    assert emulator.rising_edges == 7  # no stray edge while the burst was set up
    commands = emulator.commands()
    assert commands.index("VOLT 5") < commands.index("VOLT:OFFS 2.5") < commands.index("*TRG")
    assert generator.status().state in (TriggerState.RUNNING, TriggerState.CONFIGURED)
    generator.stop()
    assert emulator.output().shape is Shape.DC


@pytest.mark.system
def test_rate_out_of_range_is_refused_before_anything_is_written(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    sent = len(emulator.commands())
    with pytest.raises(
        TriggerConfigurationError,
        match=rf"^{emulator.port}: trigger rate 2e\+07 Hz is outside the 33120A's square-wave range 100 µHz – 15 MHz$",
    ):
        generator.configure(TriggerConfig(rate_hz=20e6))
    assert len(emulator.commands()) == sent


@pytest.mark.system
def test_burst_too_long_is_refused_and_output_stays_stopped(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    armed(generator, TriggerConfig(rate_hz=30.0))
    with pytest.raises(
        TriggerConfigurationError, match=rf"^{emulator.port}: a burst of 15,001 pulses at 30 Hz"
    ):
        generator.start(15_001)
    assert emulator.output().shape is Shape.DC
    generator.start(15_000)  # the longest the instrument gives at 30 Hz
    assert emulator.output().burst_cycles == 15_000
    generator.stop()
    assert not emulator.output().pulsing


@pytest.mark.system
def test_port_that_does_not_exist() -> None:
    with pytest.raises(
        TriggerError,
        match=r"^cannot open serial port '/dev/oms-no-such-port' for the 33120A: .*No such file or directory",
    ):
        Agilent33120A("/dev/oms-no-such-port")


@pytest.mark.system
def test_a_second_session_on_the_same_port_is_refused(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    with pytest.raises(
        TriggerError,
        match=rf"^cannot open serial port '{emulator.port}' for the 33120A: \[Errno 11\] Could not exclusively lock port {emulator.port}: \[Errno 11\] Resource temporarily unavailable$",
    ):
        Agilent33120A(emulator.port, timeout_s=TIMEOUT_S)
    assert generator.identify().startswith("HEWLETT-PACKARD,33120A")


@pytest.mark.system
def test_another_instrument_is_named_and_the_port_released() -> None:
    before = set(os.listdir("/proc/self/fd"))
    with Agilent33120AEmulator(identity="HEWLETT-PACKARD,34401A,0,11-5-2") as impostor:  # noqa: SIM117 (the port names the error)
        with pytest.raises(
            WrongInstrument,
            match=rf"^{impostor.port}: expected an Agilent 33120A \(\*IDN\? like 'HEWLETT-PACKARD,33120A,0,x.x-x.x-x.x'\), "
            r"but 'HEWLETT-PACKARD,34401A,0,11-5-2' answered$",
        ):
            Agilent33120A(impostor.port, timeout_s=TIMEOUT_S)
    assert set(os.listdir("/proc/self/fd")) == before


@pytest.mark.system
def test_silent_instrument_times_out(emulator: Agilent33120AEmulator) -> None:
    emulator.go_silent()
    with pytest.raises(
        TriggerTimeout,
        match=rf"^{emulator.port}: no reply to '\*IDN\?' within 0.3 s \(expected an identity like 'HEWLETT-PACKARD,33120A,0,x.x-x.x-x.x'\); "
        r"is the 33120A on, connected, and set to 9600 baud, 8 data bits, parity none, 2 stop bits\?$",
    ):
        Agilent33120A(emulator.port, timeout_s=TIMEOUT_S)


@pytest.mark.system
def test_garbled_reply_does_not_parse(emulator: Agilent33120AEmulator) -> None:
    emulator.garble_replies = True
    with pytest.raises(
        TriggerProtocolError,
        match=rf"^{emulator.port}: reply to '\*IDN\?' does not parse: b'.*' \(expected an identity",
    ):
        Agilent33120A(emulator.port, timeout_s=TIMEOUT_S)


@pytest.mark.system
def test_baud_mismatch_reads_as_garbage(emulator: Agilent33120AEmulator) -> None:
    with pytest.raises(
        TriggerProtocolError,
        match=r"check the 33120A is set to 4800 baud, 8 data bits, parity none, 2 stop bits\)$",
    ):
        Agilent33120A(emulator.port, baudrate=4800, timeout_s=TIMEOUT_S)


def test_bad_serial_settings_are_named() -> None:
    with pytest.raises(
        ValueError,
        match=r"^baud rate 19200 is not one the 33120A offers; expected one of 300, 600, 1200, 2400, 4800, 9600$",
    ):
        Agilent33120A("/dev/null", baudrate=19200)


@pytest.mark.system
def test_refused_configuration_step_is_reported_and_output_stopped(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    emulator.fail_command("OUTPut:LOAD", DATA_OUT_OF_RANGE)
    with pytest.raises(
        TriggerConfigurationError,
        match=rf'^{emulator.port}: the 33120A refused \'OUTP:LOAD INF\': -222,"Data out of range"; output forced to 0 V DC$',
    ):
        generator.configure(FAST)
    assert generator.status().state is TriggerState.FAULT
    assert emulator.output().shape is Shape.DC


@pytest.mark.system
def test_failure_while_starting_a_burst_leaves_the_output_stopped(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    armed(generator)
    emulator.fail_command("*TRG", TRIGGER_IGNORED)
    with pytest.raises(
        TriggerConfigurationError,
        match=r"refused '\*TRG': -211,\"Trigger ignored\"; output forced to 0 V DC$",
    ):
        generator.start(5)
    output = emulator.output()
    assert output.shape is Shape.DC and not output.burst_enabled and not output.pulsing
    with pytest.raises(
        TriggerError,
        match=rf"^{emulator.port}: 33120A: cannot start in state 'fault' \(arm first\); start is legal in: armed$",
    ):
        generator.start(5)


@pytest.mark.system
def test_instrument_fault_in_the_error_queue_stops_a_free_run_start(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    armed(generator)
    emulator.inject_error(ScpiError(-330, "Self-test failed"))
    with pytest.raises(
        TriggerConfigurationError,
        match=r"refused 'APPL:SQU 1000,5,2.5': -330,\"Self-test failed\"; output forced to 0 V DC$",
    ):
        generator.start()
    assert not emulator.output().pulsing


@pytest.mark.system
def test_instrument_going_silent_mid_start_is_a_timeout_and_the_stop_still_goes_out(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    armed(generator)
    emulator.go_silent()  # it still executes what it hears, but its replies are lost
    with pytest.raises(
        TriggerTimeout,
        match=r"; the output could NOT be confirmed stopped \(.*no reply to 'SYST:ERR\?'",
    ):
        generator.start()
    assert emulator.output().shape is Shape.DC
    emulator.go_silent(False)
    generator.stop()  # the session stays usable once the instrument answers again
    assert generator.status().state is TriggerState.CONFIGURED


@pytest.mark.system
def test_dropped_connection_mid_session_is_an_error_naming_the_port(
    emulator: Agilent33120AEmulator, generator: Agilent33120A
) -> None:
    armed(generator).start()
    emulator.drop_connection()
    with pytest.raises(TriggerError, match=rf"^{emulator.port}: "):
        generator.stop()
    with pytest.raises(TriggerError):
        generator.status()


@pytest.mark.system
def test_closed_generator_refuses_to_act_but_reports_closed(generator: Agilent33120A) -> None:
    generator.close()
    generator.close()
    assert generator.status().state is TriggerState.CLOSED
    with pytest.raises(
        TriggerError, match=r"^/dev/pts/\d+: cannot stop: this 33120A session is closed$"
    ):
        generator.stop()


@pytest.mark.system
def test_emulator_doubles_levels_at_high_impedance_when_load_is_left_at_50_ohm(
    emulator: Agilent33120AEmulator,
) -> None:
    with serial.Serial(emulator.port, 9600, stopbits=2, timeout=TIMEOUT_S) as line:
        line.write(b"APPL:SQU 1000,5,2.5\nSYST:ERR?\n")
        assert line.readline() == b'+0,"No error"\r\n'
        output = emulator.output()
        assert (output.low_v, output.high_v) == (0.0, 10.0)
        line.write(b"OUTP:LOAD INF\nVOLT:HIGH 5\nSYST:ERR?\nAPPL?\n")
        assert line.readline() == b'-113,"Undefined header"\r\n'
        assert line.readline() == b'"SQU +1.000000000000E+03,+1.000000E+01,+5.000000E+00"\r\n'
        line.write(b"APPL:DC DEF,DEF,0\n*OPC?\n")
        assert line.readline() == b"1\r\n"
    assert not emulator.output().pulsing


@pytest.mark.system
@pytest.mark.parametrize(
    "setup",
    [
        # a burst idling at phase 0 sits high: raising the levels lifts it through TTL
        "APPL:SQU 1000,MIN,0;TRIG:SOUR BUS;BM:SOUR EXT;BM:PHAS 0;BM:STAT ON;VOLT 5;VOLT:OFFS 2.5",
        # raising the offset before the amplitude lifts an idle-low burst through TTL
        "APPL:SQU 1000,MIN,0;TRIG:SOUR BUS;BM:SOUR EXT;BM:PHAS 180;BM:STAT ON;VOLT:OFFS 2.5;VOLT 5",
        # a DC level of 5 V is one rising edge
        "APPL:DC DEF,DEF,5",
    ],
)
def test_emulator_counts_a_stray_edge_when_a_static_level_rises_through_ttl(
    emulator: Agilent33120AEmulator, setup: str
) -> None:
    with serial.Serial(emulator.port, 9600, stopbits=2, timeout=TIMEOUT_S) as line:
        line.write(f"OUTP:LOAD INF;{setup};SYST:ERR?\n".encode())
        assert line.readline() == b'+0,"No error"\r\n'
    assert emulator.pulses.wait_until_idle(timeout_s=2.0)
    assert emulator.rising_edges == 1
