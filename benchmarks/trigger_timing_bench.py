"""Pulse-rate accuracy, jitter and start latency of the trigger generators' stand-ins.

For each device (the 33120A emulator and the trigger-box emulator on real pseudo-
terminals, driven by their real drivers; the simulated bus in-process), it free-runs
for ``--seconds`` at ``--rate`` and records when an observer is called for each pulse
(``time.monotonic_ns()`` inside the listener), then times ``start`` → first pulse over
``--starts`` free-running starts and ``--starts`` 3-pulse bursts. Reported: mean period
error, p99 and max |period − nominal|, and the start latencies (median and max).
Emulators pulse on host threads, so these figures measure the host (and how loaded it
is), not an instrument: a real 33120A's period is crystal-stable. No random input, so nothing to seed.

    .venv/bin/python benchmarks/trigger_timing_bench.py --seconds 60 --rate 30
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from trigger.factory import open_generator
from trigger.observe import Pulse
from trigger.protocol import TriggerConfig, TriggerGenerator

DEVICES = ("agilent33120a", "triggerbox", "sim")


@dataclass
class Observed:
    """Pulse times as an observer saw them."""

    times_ns: list[int]
    first: threading.Event

    def __call__(self, pulse: Pulse) -> None:
        self.times_ns.append(time.monotonic_ns())
        self.first.set()

    def reset(self) -> None:
        self.times_ns.clear()
        self.first.clear()


@contextlib.contextmanager
def rig(device: str, observer: Observed) -> Iterator[TriggerGenerator]:
    """The generator for ``device``, with ``observer`` hearing every pulse."""
    if device == "sim":
        bus = open_generator("sim")
        bus.subscribe(observer)  # type: ignore[attr-defined]
        try:
            yield bus
        finally:
            bus.close()
        return
    module, cls = {
        "agilent33120a": ("trigger.emulators.agilent33120a", "Agilent33120AEmulator"),
        "triggerbox": ("trigger.emulators.triggerbox", "TriggerBoxEmulator"),
    }[device]
    with getattr(importlib.import_module(module), cls)() as emulator:
        emulator.subscribe(observer)
        generator = open_generator(device, emulator.port)
        try:
            yield generator
        finally:
            generator.stop()
            generator.close()


def wait(seconds: float, until: Callable[[], bool] | None = None) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not (until and until()):
        threading.Event().wait(min(0.05, max(0.0, deadline - time.monotonic())))


def first_pulse_latency_s(
    device: str, generator: TriggerGenerator, observer: Observed, pulses: int | None
) -> float:
    """Seconds from calling ``start(pulses)`` to the observer seeing the first pulse."""
    generator.arm()
    observer.reset()
    t0 = time.monotonic_ns()
    generator.start(pulses)
    if not observer.first.wait(timeout=5.0):
        raise RuntimeError(f"{device}: no pulse within 5 s of start({pulses})")
    latency_s = (observer.times_ns[0] - t0) / 1e9
    if pulses is not None:
        wait(5.0, until=lambda: not generator.status().running)
    generator.stop()
    return latency_s


def measure(device: str, rate_hz: float, seconds: float, starts: int) -> dict[str, float]:
    observer = Observed([], threading.Event())
    with rig(device, observer) as generator:
        generator.configure(TriggerConfig(rate_hz=rate_hz))
        generator.arm()
        generator.start()
        wait(seconds)
        generator.stop()
        periods_s = np.diff(np.asarray(observer.times_ns, dtype=np.int64)) / 1e9
        free_s = [first_pulse_latency_s(device, generator, observer, None) for _ in range(starts)]
        burst_s = [first_pulse_latency_s(device, generator, observer, 3) for _ in range(starts)]
    nominal_s = 1.0 / rate_hz
    deviation_s = np.abs(periods_s - nominal_s)
    return {
        "pulses": float(len(periods_s) + 1),
        "mean_period_error_us": float(periods_s.mean() - nominal_s) * 1e6,
        "p99_jitter_us": float(np.percentile(deviation_s, 99)) * 1e6,
        "max_jitter_us": float(deviation_s.max()) * 1e6,
        "free_start_ms": float(np.median(free_s)) * 1e3,
        "free_start_max_ms": float(np.max(free_s)) * 1e3,
        "burst_start_ms": float(np.median(burst_s)) * 1e3,
        "burst_start_max_ms": float(np.max(burst_s)) * 1e3,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", choices=(*DEVICES, "all"), default="all")
    parser.add_argument("--rate", type=float, default=30.0, help="Hz")
    parser.add_argument(
        "--seconds", type=float, default=60.0, help="free-running duration per device"
    )
    parser.add_argument("--starts", type=int, default=10, help="start-latency trials per device")
    args = parser.parse_args()
    devices = DEVICES if args.device == "all" else (args.device,)
    print(
        f"{args.rate:g} Hz, free-running {args.seconds:g} s per device, {args.starts} starts of each kind; "
        "times as an observer sees them (time.monotonic_ns in the pulse listener)"
    )
    print(
        f"{'device':<14}{'pulses':>7}{'mean period err µs':>20}{'p99 jitter µs':>15}{'max jitter µs':>15}"
        f"{'start→1st free-run ms':>24}{'start→1st burst ms':>22}"
    )
    print(f"{'':<71}{'(median / max)':>24}{'(median / max)':>22}")
    for device in devices:
        try:
            r = measure(device, args.rate, args.seconds, args.starts)
        except ImportError as exc:
            print(f"{device:<14}not available: {exc}")
            continue
        print(
            f"{device:<14}{r['pulses']:>7.0f}{r['mean_period_error_us']:>20.2f}{r['p99_jitter_us']:>15.1f}"
            f"{r['max_jitter_us']:>15.1f}{r['free_start_ms']:>15.2f} / {r['free_start_max_ms']:<6.2f}"
            f"{r['burst_start_ms']:>13.2f} / {r['burst_start_max_ms']:<6.2f}"
        )


if __name__ == "__main__":
    main()
