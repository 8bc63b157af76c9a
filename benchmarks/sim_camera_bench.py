"""Simulated studio benchmark: pattern-mode frame cost, pull rate, real-time bus accuracy.

    .venv/bin/python benchmarks/sim_camera_bench.py [--cameras 1 10 62] [--bus-seconds 10]

1. Cost per frame in pattern mode (manual clock, 1280×1024 Mono8): the pulse handling
   in the camera, and fetch + release; plus what a full pattern check would add.
2. Frames/s one process pulls from N cameras: at 30 Hz on the real-time bus (should
   equal 30·N with nothing lost), and at full rate on the manual clock (as fast as it goes).
3. The real-time bus at 30 Hz: mean period error, p99 jitter of the pulse callbacks
   against their absolute deadlines, and the time from ``start()`` to the first pulse.
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from acquisition.cameras.frame_source import PatternSource
from acquisition.cameras.protocol import CameraSettings, PixelFormat
from acquisition.cameras.sim import SimBackend, SimCamera
from acquisition.cameras.sim_device import SimDeviceModel
from trigger.observe import Pulse
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus

SETTINGS = CameraSettings(exposure_us=2000.0, n_buffers=16)
FAST_MODEL = SimDeviceModel(readout_us=0.0, transfer_latency_us=0.0)  # no busy time: any rate
FAST_SETTINGS = CameraSettings(exposure_us=10.0, n_buffers=16)
PULSE_PERIOD_NS = 1_000_000  # the manual clock's rate (1 kHz); wall time is what the loop takes


def _studio(
    bus: SimulatedTriggerBus, n_cameras: int, model: SimDeviceModel | None, settings: CameraSettings
) -> list[SimCamera]:
    backend = SimBackend(n_cameras, bus=bus, model=model, clock_seed=0)
    cameras = [backend.open(info.serial) for info in backend.discover()]
    for camera in cameras:
        camera.configure(settings)
        camera.start()
    return cameras


def _close(cameras: list[SimCamera], bus: SimulatedTriggerBus) -> None:
    for camera in cameras:
        camera.stop()
        camera.close()
    bus.close()


def pattern_cost(n_cameras: int, n_pulses: int) -> tuple[float, float, float]:
    """µs per frame: pulse handling, fetch + release, full pattern check."""
    bus = SimulatedTriggerBus(clock="manual")
    bus.configure(TriggerConfig(rate_hz=1e9 / PULSE_PERIOD_NS))
    cameras = _studio(bus, n_cameras, FAST_MODEL, FAST_SETTINGS)
    bus.arm()
    bus.start()
    pulse_s = fetch_s = 0.0
    for _ in range(n_pulses):
        t = time.perf_counter()
        bus.advance_time_ns(PULSE_PERIOD_NS)  # one pulse, and the frame of the one before arrives
        pulse_s += time.perf_counter() - t
        t = time.perf_counter()
        for camera in cameras:
            camera.fetch(0.0).release()
        fetch_s += time.perf_counter() - t
    source = PatternSource(1280, 1024, PixelFormat.MONO8, n_cameras)
    t = time.perf_counter()
    checks = 20
    for k in range(checks):
        assert source.verify_pattern(source.frame(0, k), 0, k)
    verify_us = (time.perf_counter() - t) / checks * 1e6
    _close(cameras, bus)
    frames = n_cameras * n_pulses
    return pulse_s / frames * 1e6, fetch_s / frames * 1e6, verify_us


def full_rate_pull(n_cameras: int, seconds: float) -> float:
    """Frames/s pulled with the manual clock advancing as fast as the loop runs."""
    bus = SimulatedTriggerBus(clock="manual")
    bus.configure(TriggerConfig(rate_hz=1e9 / PULSE_PERIOD_NS))
    cameras = _studio(bus, n_cameras, FAST_MODEL, FAST_SETTINGS)
    bus.arm()
    bus.start()
    frames = 0
    end = time.perf_counter() + seconds
    start = time.perf_counter()
    while time.perf_counter() < end:
        bus.advance_time_ns(PULSE_PERIOD_NS)
        for camera in cameras:
            with camera.fetch(0.0) as frame:
                frames += frame.pixels.shape[0] > 0
    elapsed = time.perf_counter() - start
    _close(cameras, bus)
    return frames / elapsed


def realtime_pull(n_cameras: int, rate_hz: float, seconds: float) -> tuple[float, int, int]:
    """(frames/s pulled, frames pulled, frames lost) from N cameras on the real-time bus."""
    bus = SimulatedTriggerBus()
    bus.configure(TriggerConfig(rate_hz=rate_hz))
    cameras = _studio(bus, n_cameras, None, SETTINGS)
    bus.arm()
    n_pulses = round(rate_hz * seconds)
    frames = 0
    start = time.perf_counter()
    bus.start(pulses=n_pulses)
    for _ in range(n_pulses):
        for camera in cameras:
            frame = camera.try_fetch(1.0)
            if frame is None:
                continue
            with frame:
                frames += 1
    elapsed = time.perf_counter() - start
    bus.wait_until_stopped(5.0)
    lost = sum(
        c.device_counters().lost_no_buffer + c.device_counters().missed_pulses for c in cameras
    )
    _close(cameras, bus)
    return frames / elapsed, frames, lost


def bus_accuracy(rate_hz: float, seconds: float) -> dict[str, float]:
    bus = SimulatedTriggerBus()
    bus.configure(TriggerConfig(rate_hz=rate_hz))
    n_pulses = round(rate_hz * seconds)
    actual = np.zeros(n_pulses, dtype=np.int64)
    scheduled = np.zeros(n_pulses, dtype=np.int64)
    first = threading.Event()

    def record(pulse: Pulse) -> None:
        actual[pulse.index] = time.monotonic_ns()
        scheduled[pulse.index] = pulse.edge_time_ns
        first.set()

    bus.subscribe(record)
    bus.arm()
    t_start = time.monotonic_ns()
    bus.start(pulses=n_pulses)
    bus.wait_until_stopped(seconds * 2 + 5)
    bus.close()
    nominal_ns = 1e9 / rate_hz
    # the first pulse carries the thread's start-up: it is reported apart, not as jitter
    lateness = (actual - scheduled)[1:]
    periods = np.diff(actual[1:])
    index = np.arange(1, n_pulses)
    fitted_period_ns = float(np.polyfit(index, actual[1:] - actual[1], 1)[0])
    return {
        "pulses emitted": float(bus.status().pulses_emitted or 0),
        "mean period error, fit (ns)": fitted_period_ns - nominal_ns,
        "mean period error, diffs (ns)": float(periods.mean() - nominal_ns),
        "p99 |period - nominal| (µs)": float(np.percentile(np.abs(periods - nominal_ns), 99) / 1e3),
        "median lateness vs deadline (µs)": float(np.median(lateness) / 1e3),
        "p99 lateness vs deadline (µs)": float(np.percentile(lateness, 99) / 1e3),
        "max lateness (µs)": float(lateness.max() / 1e3),
        "start() → first pulse (µs)": float((actual[0] - t_start) / 1e3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", type=int, nargs="+", default=[1, 10, 62])
    parser.add_argument("--pulses", type=int, default=200, help="pulses for the cost measurement")
    parser.add_argument("--pull-seconds", type=float, default=3.0)
    parser.add_argument("--bus-seconds", type=float, default=10.0)
    args = parser.parse_args()

    print("pattern mode, 1280x1024 Mono8, manual clock")
    print(
        f"{'cameras':>8} {'pulse µs/frame':>15} {'fetch+release µs/frame':>23} {'full rate frames/s':>19}"
    )
    for n in args.cameras:
        pulse_us, fetch_us, verify_us = pattern_cost(n, args.pulses)
        rate = full_rate_pull(n, args.pull_seconds)
        print(f"{n:>8} {pulse_us:>15.1f} {fetch_us:>23.1f} {rate:>19.0f}")
    print(f"full pattern check (verify_pattern) of one frame: {verify_us:.0f} µs")
    print()
    print("real-time bus at 30 Hz, one process pulling every camera")
    n_pulses = round(30.0 * args.pull_seconds)
    print(f"{'cameras':>8} {'frames/s':>10} {'pulled':>7} {'of':>6} {'lost':>5}")
    for n in args.cameras:
        rate, pulled, lost = realtime_pull(n, 30.0, args.pull_seconds)
        print(f"{n:>8} {rate:>10.0f} {pulled:>7} {n * n_pulses:>6} {lost:>5}")
    print()
    print(f"real-time bus accuracy, 30 Hz for {args.bus_seconds:g} s")
    for key, value in bus_accuracy(30.0, args.bus_seconds).items():
        print(f"  {key:<32} {value:>10.2f}")


if __name__ == "__main__":
    main()
