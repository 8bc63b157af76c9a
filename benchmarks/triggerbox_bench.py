"""Trigger box: command round trip through the driver, and the firmware's pulse periods.

1. ``status()`` round trips (the driver's framed request and its ACK over a real pty)
   against the emulator and against the real firmware in simavr; median and p99.
2. The firmware's pulse period, from the simulated timestamps the simavr harness prints
   for each rising edge of the pin, at a few rates (Timer1 hardware PWM: the error should
   be the rate quantisation alone, and zero jitter). Deterministic: nothing to seed.

    .venv/bin/python benchmarks/triggerbox_bench.py [--queries 300]

Needs avr-gcc and libsimavr for part 2 and the simavr half of part 1 (skipped otherwise).
"""

from __future__ import annotations

import argparse
import pathlib
import re
import shutil
import subprocess
import tempfile
import threading
import time

import numpy as np

from trigger.emulators.triggerbox import TriggerBoxEmulator
from trigger.protocol import TriggerConfig
from trigger.triggerbox import TriggerBox
from trigger.triggerbox_messages import BurstComplete

FIRMWARE = pathlib.Path(__file__).resolve().parents[1] / "deploy" / "firmware" / "triggerbox"


def round_trips_ms(port: str, queries: int) -> np.ndarray:
    with TriggerBox(port, timeout_s=2.0, boot_timeout_s=10.0) as box:
        times = np.empty(queries)
        for index in range(queries):
            start = time.perf_counter()
            box.status()
            times[index] = time.perf_counter() - start
    return times * 1e3


class Simavr:
    def __init__(self, build: pathlib.Path) -> None:
        self.process = subprocess.Popen(
            [str(build / "triggerbox-sim"), str(build / "atmega328p" / "triggerbox.elf")],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.process.stdout is not None
        self.port = ""
        for line in self.process.stdout:
            if line.startswith("PTY "):
                self.port = line.split()[1]
                break
        self.pulse_ns: list[int] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            if match := re.match(r"PULSE \d+ (\d+) ", line):
                self.pulse_ns.append(int(match[1]))

    def close(self) -> None:
        assert self.process.stdin is not None
        self.process.stdin.close()
        self.process.wait(timeout=10)
        self._reader.join()


def firmware_periods(sim: Simavr, rate_hz: float, pulses: int) -> tuple[float, float, float]:
    """(asked period µs, mean measured period µs, max |period - mean| µs)."""
    with TriggerBox(sim.port, timeout_s=2.0, boot_timeout_s=10.0) as box:
        first = len(sim.pulse_ns)
        box.configure(TriggerConfig(rate_hz=rate_hz))
        box.start(pulses=pulses)
        box.wait_event(BurstComplete, 60.0)
    edges = np.array(sim.pulse_ns[first : first + pulses], dtype=float) / 1e3
    periods = np.diff(edges)
    return 1e6 / rate_hz, float(periods.mean()), float(np.abs(periods - periods.mean()).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--queries", type=int, default=300)
    args = parser.parse_args()
    print(f"{'status() round trip':<28}{'median ms':>10}{'p99 ms':>10}{'max ms':>10}")
    with TriggerBoxEmulator() as emulator:
        times = round_trips_ms(emulator.port, args.queries)
    print(
        f"{'emulator (pty)':<28}{np.median(times):>10.3f}{np.percentile(times, 99):>10.3f}{times.max():>10.3f}"
    )
    if shutil.which("avr-gcc") is None:
        print("avr-gcc absent: firmware figures skipped")
        return
    with tempfile.TemporaryDirectory() as tmp:
        build = pathlib.Path(tmp)
        subprocess.run(["make", "-s", "-C", str(FIRMWARE), f"BUILD={build}", "all", "simavr"],
                       check=True, capture_output=True)  # fmt: skip
        sim = Simavr(build)
        try:
            times = round_trips_ms(sim.port, args.queries)
            print(f"{'firmware in simavr (pty)':<28}{np.median(times):>10.3f}"
                  f"{np.percentile(times, 99):>10.3f}{times.max():>10.3f}")  # fmt: skip
            print()
            print(f"{'firmware rate':<16}{'asked µs':>12}{'mean µs':>14}{'max dev µs':>12}")
            for rate_hz in (30.0, 100.0, 1000.0, 7000.0):
                pulses = 200 if rate_hz >= 1000 else 40
                asked, mean, deviation = firmware_periods(sim, rate_hz, pulses)
                print(f"{rate_hz:<16g}{asked:>12.3f}{mean:>14.3f}{deviation:>12.3f}")
        finally:
            sim.close()


if __name__ == "__main__":
    main()
