"""``oms trigger`` and the generator factory, against an emulator served by ``oms trigger emulate``."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
from collections.abc import Iterator

import pytest

from global_server import cli
from trigger.agilent33120a import Agilent33120A
from trigger.emulators.agilent33120a import Agilent33120AEmulator
from trigger.factory import generator_class, known_devices, open_generator
from trigger.protocol import TriggerGenerator, TriggerStatus
from trigger.sim_bus import SimulatedTriggerBus


def oms(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = cli.main(["trigger", *argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@contextlib.contextmanager
def oms_trigger_emulate(device: str, stop_signal: int = signal.SIGINT) -> Iterator[str]:
    """``oms trigger emulate`` in a child process; the port is its first line of output."""
    child = subprocess.Popen(
        [sys.executable, "-m", "global_server.cli", "trigger", "emulate", "--device", device],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        port = child.stdout.readline().strip()
        assert port.startswith("/dev/pts/"), child.stderr.read() if child.stderr else port
        yield port
        child.send_signal(stop_signal)
        assert child.wait(timeout=10) == 0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        for stream in (child.stdout, child.stderr):
            if stream is not None:
                stream.close()


@pytest.fixture(scope="module")
def emulated_port() -> Iterator[str]:
    with oms_trigger_emulate("agilent33120a") as port:
        yield port


def test_factory_names_the_known_devices() -> None:
    assert known_devices() == ("agilent33120a", "sim", "triggerbox")
    with pytest.raises(
        ValueError,
        match=r"^unknown trigger device 'keysight'; expected one of agilent33120a, sim, triggerbox$",
    ):
        open_generator("keysight", "/dev/ttyS0")
    with pytest.raises(
        ValueError,
        match=r"^trigger device 'agilent33120a' needs a serial port \(e\.g\. /dev/ttyUSB0\)$",
    ):
        open_generator("agilent33120a", None)
    with pytest.raises(ValueError, match=r"^trigger device 'sim' takes no port, got '/dev/ttyS0'$"):
        open_generator("sim", "/dev/ttyS0")


def test_factory_classes_meet_the_protocol() -> None:
    for device in known_devices():
        assert callable(generator_class(device).start)


@pytest.mark.system
def test_factory_opens_the_33120a_and_the_sim_bus() -> None:
    with Agilent33120AEmulator() as emulator:
        generator = open_generator("agilent33120a", emulator.port, timeout_s=0.5)
        try:
            assert isinstance(generator, Agilent33120A)
            assert isinstance(generator, TriggerGenerator)
        finally:
            generator.close()
    simulated = open_generator("sim")
    try:
        assert isinstance(simulated, TriggerGenerator)
    finally:
        simulated.close()


@pytest.mark.system
def test_identify_start_status_stop_through_the_emulator(
    capsys: pytest.CaptureFixture[str], emulated_port: str
) -> None:
    serial_args = ("--device", "agilent33120a", "--port", emulated_port, "--timeout", "1")
    assert oms(capsys, "identify", *serial_args) == (
        0,
        "HEWLETT-PACKARD,33120A,0,7.0-5.0-1.0\n",
        "",
    )
    status, out, err = oms(capsys, "start", *serial_args, "--rate", "200")
    assert (status, err) == (0, "")
    assert out.startswith(
        "started agilent33120a: running: 200 Hz, free-running, no pulse counter; free-running square wave at 200 Hz, 0–5 V"
    )
    status, out, _ = oms(capsys, "status", *serial_args)
    assert status == 0 and out.startswith(
        "running: 200 Hz, free-running, no pulse counter; free-running square wave at 200 Hz"
    )
    status, out, _ = oms(capsys, "stop", *serial_args)
    assert (status, out) == (
        0,
        "stopped: idle: rate unset, free-running, no pulse counter; output off: DC 0 V\n",
    )
    status, out, _ = oms(capsys, "start", *serial_args, "--rate", "30", "--pulses", "4")
    assert status == 0 and "burst of 4 pulses at 30 Hz" in out
    assert oms(capsys, "stop", *serial_args)[0] == 0


@pytest.mark.system
def test_errors_are_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], emulated_port: str
) -> None:
    status, out, err = oms(
        capsys, "identify", "--device", "agilent33120a", "--port", "/dev/oms-no-such-port"
    )
    assert (status, out) == (2, "")
    assert err.startswith(
        "oms trigger: error: cannot open serial port '/dev/oms-no-such-port' for the 33120A: "
    )
    assert err.count("\n") == 1
    status, _, err = oms(
        capsys, "start", "--device", "agilent33120a", "--port", emulated_port, "--rate", "2e7"
    )
    assert status == 2
    assert (
        err
        == f"oms trigger: error: {emulated_port}: trigger rate 2e+07 Hz is outside the 33120A's square-wave range 100 µHz – 15 MHz\n"
    )
    status, _, err = oms(capsys, "status", "--device", "agilent33120a")
    assert (status, err) == (
        2,
        "oms trigger: error: --device agilent33120a needs --port, e.g. /dev/ttyUSB0 or socket://host:port\n",
    )


def test_sim_start_runs_the_burst_in_the_foreground(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = oms(capsys, "start", "--device", "sim", "--rate", "1000", "--pulses", "5")
    assert (status, err) == (0, "")
    first, last = out.splitlines()
    assert first.startswith("started sim: running: 1000 Hz, 5 pulses requested")
    assert last.startswith("done: configured: 1000 Hz, ") and "5 emitted" in last


def test_sim_start_waits_on_the_burst_done_handshake_not_by_polling_status(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = {"status": 0, "wait": 0}
    status_of, wait_of = SimulatedTriggerBus.status, SimulatedTriggerBus.wait_until_stopped

    def counted_status(self: SimulatedTriggerBus) -> TriggerStatus:
        calls["status"] += 1
        return status_of(self)

    def counted_wait(self: SimulatedTriggerBus, timeout_s: float | None) -> bool:
        calls["wait"] += 1
        return wait_of(self, timeout_s)

    monkeypatch.setattr(SimulatedTriggerBus, "status", counted_status)
    monkeypatch.setattr(SimulatedTriggerBus, "wait_until_stopped", counted_wait)
    status, out, _ = oms(capsys, "start", "--device", "sim", "--rate", "50", "--pulses", "20")
    assert status == 0 and "20 emitted" in out.splitlines()[-1]
    # the two lines printed read the status; the 0.4 s burst itself is one wait
    assert calls == {"status": 2, "wait": 1}


def test_unknown_device_is_refused_by_the_parser(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["trigger", "status", "--device", "keysight"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'keysight'" in capsys.readouterr().err


def test_trigger_errors_reach_the_operator_as_command_errors(
    capsys: pytest.CaptureFixture[str],
) -> None:
    status, _, err = oms(
        capsys, "stop", "--device", "triggerbox", "--port", "/dev/oms-no-such-port"
    )
    assert status == 2 and err.startswith("oms trigger: error: ") and err.count("\n") == 1


@pytest.mark.system
def test_emulate_serves_the_trigger_box_too_and_ends_on_sigterm(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with oms_trigger_emulate("triggerbox", signal.SIGTERM) as port:
        status, out, err = oms(capsys, "identify", "--device", "triggerbox", "--port", port)
    assert (status, err) == (0, "")
    assert out.count("\n") == 1 and out.strip()
