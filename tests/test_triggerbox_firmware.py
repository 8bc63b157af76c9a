"""The trigger-box firmware: built with avr-gcc, and run in simavr against the host driver.

The simavr harness (deploy/firmware/triggerbox/simavr) bridges the AVR's UART to a
pseudo-terminal and reports every rising edge of the pulse pin, so the pulses the real
firmware emits are counted outside it and compared with the count it reports.
"""

from __future__ import annotations

import pathlib
import queue
import re
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator

import pytest

from trigger.protocol import TriggerConfig, TriggerState
from trigger.triggerbox import TriggerBox
from trigger.triggerbox_messages import (
    BurstComplete,
    InputEvent,
    decode_sync_code,
    sync_code_level,
)

FIRMWARE = pathlib.Path(__file__).resolve().parents[1] / "deploy" / "firmware" / "triggerbox"
REPLY_TIMEOUT_S = 2.0  # simavr on a loaded host can lag wall-clock time
WAIT_S = 20.0

pytestmark = pytest.mark.system


def _make(build: pathlib.Path, *targets: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["make", "-C", str(FIRMWARE), f"BUILD={build}", *targets],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    if shutil.which("avr-gcc") is None:
        pytest.skip("avr-gcc is not installed (Debian: gcc-avr avr-libc)")
    if shutil.which("make") is None:
        pytest.skip("make is not installed (Debian: make)")
    build = tmp_path_factory.mktemp("triggerbox-build")
    result = _make(build, "all", "mega")
    assert result.returncode == 0, result.stdout + result.stderr
    return build


def test_firmware_builds_for_the_uno_and_the_mega(build_dir: pathlib.Path) -> None:
    for mcu, flash_bytes in (("atmega328p", 32 * 1024 - 512), ("atmega2560", 256 * 1024 - 8192)):
        elf = build_dir / mcu / "triggerbox.elf"
        hex_file = build_dir / mcu / "triggerbox.hex"
        assert elf.is_file() and hex_file.is_file()
        sizes = subprocess.run(["avr-size", str(elf)], capture_output=True, text=True, check=True)
        text, data = (int(field) for field in sizes.stdout.splitlines()[1].split()[:2])
        assert text + data < flash_bytes  # leaves room for the Arduino bootloader


class Simulator:
    """The harness process: its pty, the pulses it saw, and a way to drive input lines."""

    def __init__(self, harness: pathlib.Path, build: pathlib.Path, mcu: str) -> None:
        self._process = subprocess.Popen(
            [str(harness), str(build / mcu / "triggerbox.elf"), "-m", mcu],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self._lines: queue.Queue[str] = queue.Queue()
        self._pulses: list[tuple[int, int]] = []  # (simulated ns, sync LED level)
        self._pulses_changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, name="simavr stdout", daemon=True)
        self._reader.start()
        self.port = self._wait_for_pty()

    def _wait_for_pty(self) -> str:
        """The harness's "PTY <path>" line (simavr prints its own lines before it)."""
        seen: list[str] = []
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.1)
            except queue.Empty:
                if self._process.poll() is not None:
                    break
                continue
            if line.startswith("PTY "):
                return line.split()[1]
            seen.append(line)
        self.close()
        raise RuntimeError(f"triggerbox-sim printed no 'PTY <path>' line; it printed {seen!r}")

    def _read(self) -> None:
        assert self._process.stdout is not None
        for line in self._process.stdout:
            match = re.fullmatch(r"PULSE (\d+) (\d+) ([01])\n", line)
            if match is None:
                self._lines.put(line.strip())
                continue
            with self._pulses_changed:
                self._pulses.append((int(match[2]), int(match[3])))
                self._pulses_changed.notify_all()

    @property
    def pulses(self) -> int:
        with self._pulses_changed:
            return len(self._pulses)

    def sync_levels(self, first: int, count: int) -> list[bool]:
        with self._pulses_changed:
            return [bool(level) for _, level in self._pulses[first : first + count]]

    def wait_for_pulses(self, count: int) -> None:
        with self._pulses_changed:
            assert self._pulses_changed.wait_for(lambda: len(self._pulses) >= count, WAIT_S)

    def wait_until_quiet(self, quiet_s: float) -> None:
        """Wait until no pulse came for ``quiet_s`` of wall-clock time."""
        deadline = time.monotonic() + WAIT_S
        with self._pulses_changed:
            while True:
                count = len(self._pulses)
                self._pulses_changed.wait(quiet_s)
                if len(self._pulses) == count:
                    return
                assert time.monotonic() < deadline, "the pulses did not stop"

    def set_input(self, line: int, level: int) -> None:
        assert self._process.stdin is not None
        self._process.stdin.write(f"INPUT {line} {level}\n")
        self._process.stdin.flush()

    def close(self) -> None:
        assert self._process.stdin is not None
        self._process.stdin.close()  # end of input: the harness exits
        try:
            self._process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._reader.join()
        assert self._process.stderr is not None
        errors = self._process.stderr.read()
        self._process.stderr.close()
        self._process.stdout.close()  # type: ignore[union-attr]
        assert self._process.returncode == 0, errors


@pytest.fixture(scope="module")
def harness(build_dir: pathlib.Path) -> pathlib.Path:
    result = _make(build_dir, "simavr")
    if result.returncode != 0:
        pytest.skip(f"the simavr harness does not build here: {result.stderr.strip()[-400:]}")
    return build_dir / "triggerbox-sim"


@pytest.fixture(scope="module")
def simulator(harness: pathlib.Path, build_dir: pathlib.Path) -> Iterator[Simulator]:
    sim = Simulator(harness, build_dir, "atmega328p")
    yield sim
    sim.close()


def test_the_mega_build_runs_an_exact_burst(harness: pathlib.Path, build_dir: pathlib.Path) -> None:
    """The ATmega2560 variant: OC1A is PB5 (D11) there. (simavr's 2560 model raises no
    pin-change interrupts on port K, so its input lines are left to the 328P tests.)"""
    sim = Simulator(harness, build_dir, "atmega2560")
    try:
        with TriggerBox(sim.port, timeout_s=REPLY_TIMEOUT_S, boot_timeout_s=WAIT_S) as box:
            assert box.identify() == "OMS-TriggerBox/2560 firmware 1.0.0"
            box.configure(TriggerConfig(rate_hz=1000.0))
            box.start(pulses=10)
            box.wait_event(BurstComplete, WAIT_S)
            assert box.status().pulses_emitted == 10
            assert sim.pulses == 10
    finally:
        sim.close()


@pytest.fixture
def box(simulator: Simulator) -> Iterator[TriggerBox]:
    with TriggerBox(simulator.port, timeout_s=REPLY_TIMEOUT_S, boot_timeout_s=WAIT_S) as box:
        box.stop()
        yield box
        box.stop()


def test_identifies_with_its_firmware_version(box: TriggerBox) -> None:
    assert box.identify() == "OMS-TriggerBox/328P firmware 1.0.0"
    assert box.identity.f_cpu_hz == 16_000_000
    assert box.identity.input_lines == 4


def test_exact_burst_is_counted_by_the_box_and_on_the_pin(
    box: TriggerBox, simulator: Simulator
) -> None:
    box.configure(TriggerConfig(rate_hz=1000.0))
    assert box.status().rate_hz == 1000.0  # 16000 cycles: exact at 16 MHz
    box.arm()
    assert box.status().state is TriggerState.ARMED
    before = simulator.pulses
    box.start(pulses=25)
    done = box.wait_event(BurstComplete, WAIT_S)
    status = box.status()
    assert isinstance(done, BurstComplete) and done.pulses == 25
    assert status.state is TriggerState.CONFIGURED
    assert status.pulses_emitted == 25 and status.pulses_requested == 25
    assert simulator.pulses - before == 25
    assert status.errors == ()


def test_free_running_stop_and_count_readback(box: TriggerBox, simulator: Simulator) -> None:
    box.configure(TriggerConfig(rate_hz=2000.0, duty_cycle=0.25))
    box.arm()
    before = simulator.pulses
    box.start()
    simulator.wait_for_pulses(before + 40)
    assert box.status().state is TriggerState.RUNNING
    box.stop()
    counted = box.status().pulses_emitted
    assert counted is not None and counted >= 40
    assert simulator.pulses - before == counted
    assert box.status().state is TriggerState.CONFIGURED


def test_input_events_carry_the_pulse_index(box: TriggerBox, simulator: Simulator) -> None:
    box.configure(TriggerConfig(rate_hz=1000.0))
    box.arm()
    before = simulator.pulses
    box.start()
    simulator.wait_for_pulses(before + 20)
    simulator.set_input(1, 0)  # a lever closes to ground
    event = box.wait_event(InputEvent, WAIT_S)
    seen_after = simulator.pulses - before
    box.stop()
    assert isinstance(event, InputEvent)
    assert (event.line, event.level) == (1, False)
    assert event.pulse_index is not None and 19 <= event.pulse_index < seen_after
    # µs since START, from the box's own clock, within the pulse the index names
    window_us = (event.pulse_index * 1000 - 8, (event.pulse_index + 1) * 1000 + 8)
    assert window_us[0] <= event.us_since_start <= window_us[1]
    simulator.set_input(1, 1)
    released = box.wait_event(InputEvent, WAIT_S)
    assert isinstance(released, InputEvent)
    assert (released.line, released.level) == (1, True)


def test_sync_led_spells_the_frame_number_code(box: TriggerBox, simulator: Simulator) -> None:
    box.configure(TriggerConfig(rate_hz=5000.0))
    box.arm()
    before = simulator.pulses
    box.start(pulses=130)
    box.wait_event(BurstComplete, WAIT_S)
    levels = simulator.sync_levels(before, 130)
    assert levels == [sync_code_level(index) for index in range(130)]
    assert decode_sync_code(levels) == [(0, 0), (40, 1), (80, 2)]


def test_watchdog_stops_the_pulses_when_the_host_falls_silent(simulator: Simulator) -> None:
    with TriggerBox(simulator.port, timeout_s=REPLY_TIMEOUT_S, boot_timeout_s=WAIT_S) as box:
        box.configure(TriggerConfig(rate_hz=1000.0))
        box.enable_watchdog(0.2)
        box.arm()
        before = simulator.pulses
        box.start()
        simulator.wait_for_pulses(before + 500)  # heartbeats keep it going past the timeout
        assert box.status().state is TriggerState.RUNNING
    # Closed: the heartbeats stop and the host says nothing more, so the box trips.
    simulator.wait_until_quiet(quiet_s=0.5)
    with TriggerBox(simulator.port, timeout_s=REPLY_TIMEOUT_S, boot_timeout_s=WAIT_S) as box:
        status = box.status()
        assert status.state is TriggerState.FAULT, status
        assert "watchdog on" in status.detail
        assert simulator.pulses - before == status.pulses_emitted
        box.disable_watchdog()
        box.stop()
        assert box.status().state is TriggerState.CONFIGURED
