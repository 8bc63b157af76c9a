"""Grab-path cost over real GigE Vision: fake cameras on loopback, 1280x1024 Mono8.

For 1, 2, 4 and 8 cameras free-running at ``--rate-hz`` it measures, in one process,
the frames/s received, the frames lost (frame-id gaps, incomplete frames) and the CPU
per camera (resource.getrusage: Python grab threads and Aravis's stream threads) for
  bare : a plain PyGObject loop (timeout_pop_buffer / push_buffer, reading id, status
         and timestamp), and
  grab : AravisCamera.try_fetch with the Frame's with-block (the appliance's path),
each with one grab thread per camera. Then the highest free-run rate with zero loss
(grab path, --sweep rates), how long a killed camera takes to be raised as DeviceLost,
and the device-timestamp skew between 4 cameras triggered by the same pulses on Line0.

Needs the loopback addresses of deploy/loopback-cameras.sh and the socket buffers of
deploy/sysctl/60-oms-camera-network.conf. The fake cameras run in their own processes
(their CPU is not counted), on the same cores: on a shared machine the figures are
noisy; say so when quoting them.

    .venv/bin/python benchmarks/camera_grab_bench.py [--seconds 4] [--rate-hz 30]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gi
import numpy as np

gi.require_version("Aravis", "0.8")
from gi.repository import Aravis  # noqa: E402

from acquisition.cameras.aravis_backend import AravisBackend, AravisCamera  # noqa: E402
from acquisition.cameras.aravis_fake import (  # noqa: E402
    FakeCameraProcess,
    FakeCameraSpec,
    PulseTrain,
    start_fleet,
    stop_fleet,
)
from acquisition.cameras.frame_ids import count_lost  # noqa: E402
from acquisition.cameras.protocol import (  # noqa: E402
    CameraSettings,
    DeviceLost,
    FrameStatus,
    TriggerMode,
)

WIDTH, HEIGHT, PACKET_SIZE, N_BUFFERS = 1280, 1024, 8192, 16
PACKET_SOCKET = {"use": True}  # --no-packet-socket: the UDP socket path, as without root
SEED = 0  # nothing here is random; kept for the benchmark convention


def specs(n: int) -> list[FakeCameraSpec]:
    return [FakeCameraSpec(f"127.0.0.{2 + i}", f"BENCH-{i}") for i in range(n)]


def free_run(rate_hz: float) -> CameraSettings:
    return CameraSettings(
        width=WIDTH,
        height=HEIGHT,
        exposure_us=1000.0,
        trigger_mode=TriggerMode.OFF,
        frame_rate_hz=rate_hz,
        n_buffers=N_BUFFERS,
        packet_size=PACKET_SIZE,
    )


@dataclass
class Tally:
    """Frames counted by one grab thread; ids kept to count losses at the end."""

    frames: int = 0
    incomplete: int = 0
    ids: list[int] = field(default_factory=list)

    def add(self, frame_id: int, complete: bool) -> None:
        self.ids.append(frame_id)
        self.frames += 1
        self.incomplete += not complete

    @property
    def lost(self) -> int:
        return count_lost(self.ids)  # frames may arrive late, out of order: not lost


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def measure(
    loops: list[Callable[[threading.Event, Tally], None]], seconds: float
) -> tuple[list[Tally], float, float]:
    """Run one grab thread per camera; count only the window after a 0.5 s warm-up."""
    stop = threading.Event()
    tallies = [Tally() for _ in loops]
    counting = [Tally() for _ in loops]  # swapped in when the window opens
    current = list(tallies)

    def runner(index: int, loop: Callable[[threading.Event, Tally], None]) -> None:
        loop(stop, _Forward(current, index))

    threads = [threading.Thread(target=runner, args=(i, loop)) for i, loop in enumerate(loops)]
    for thread in threads:
        thread.start()
    time.sleep(0.5)
    wall0, cpu0 = time.monotonic(), cpu_s()
    current[:] = counting
    time.sleep(seconds)
    current[:] = tallies  # the warm-up tallies again: frames after the window are not counted
    wall, cpu = time.monotonic() - wall0, cpu_s() - cpu0
    stop.set()
    for thread in threads:
        thread.join()
    return counting, wall, cpu


class _Forward:
    """Hands a grab thread's frames to whichever tally is current for its camera."""

    def __init__(self, current: list[Tally], index: int) -> None:
        self.current, self.index = current, index

    def add(self, frame_id: int, complete: bool) -> None:
        self.current[self.index].add(frame_id, complete)


def bare_loops(
    fakes: list[FakeCameraProcess], rate_hz: float
) -> tuple[list[Callable], Callable[[], None]]:
    cameras, streams = [], []
    for fake in fakes:
        camera = Aravis.Camera.new(fake.spec.address)
        camera.set_integer("Width", WIDTH)
        camera.set_integer("Height", HEIGHT)
        camera.set_pixel_format_from_string("Mono8")
        camera.set_string("TriggerMode", "Off")
        camera.set_float("AcquisitionFrameRate", rate_hz)
        camera.gv_set_packet_size(PACKET_SIZE)
        if not PACKET_SOCKET["use"]:
            camera.gv_set_stream_options(Aravis.GvStreamOption.PACKET_SOCKET_DISABLED)
        stream = camera.create_stream(None, None)
        payload = camera.get_payload()
        for _ in range(N_BUFFERS):
            stream.push_buffer(Aravis.Buffer.new_allocate(payload))
        camera.start_acquisition()
        cameras.append(camera)
        streams.append(stream)

    def loop_for(stream: Aravis.Stream) -> Callable[[threading.Event, Tally], None]:
        def loop(stop: threading.Event, tally: Tally) -> None:
            while not stop.is_set():
                buffer = stream.timeout_pop_buffer(100_000)
                if buffer is None:
                    continue
                buffer.get_timestamp()
                tally.add(buffer.get_frame_id(), buffer.get_status() == Aravis.BufferStatus.SUCCESS)
                stream.push_buffer(buffer)

        return loop

    def close() -> None:
        for camera in cameras:
            camera.stop_acquisition()
        streams.clear()
        cameras.clear()

    return [loop_for(s) for s in streams], close


def grab_loops(
    fakes: list[FakeCameraProcess], rate_hz: float
) -> tuple[list[Callable], Callable[[], None]]:
    backend = AravisBackend(packet_socket=PACKET_SOCKET["use"], interfaces=("GigEVision",))
    backend.discover()
    cameras: list[AravisCamera] = []
    for fake in fakes:
        camera = backend.open(fake.spec.serial)
        camera.configure(free_run(rate_hz))
        camera.start()
        cameras.append(camera)

    def loop_for(camera: AravisCamera) -> Callable[[threading.Event, Tally], None]:
        def loop(stop: threading.Event, tally: Tally) -> None:
            while not stop.is_set():
                frame = camera.try_fetch(0.1)
                if frame is None:
                    continue
                with frame:
                    tally.add(frame.frame_id, frame.status is FrameStatus.COMPLETE)

        return loop

    def close() -> None:
        for camera in cameras:
            camera.close()

    return [loop_for(c) for c in cameras], close


def run_path(
    path: str, fakes: list[FakeCameraProcess], rate_hz: float, seconds: float
) -> tuple[float, int, int, float]:
    """(frames/s received in all, frames lost, frames incomplete, % of a core per camera)."""
    loops, close = (bare_loops if path == "bare" else grab_loops)(fakes, rate_hz)
    try:
        tallies, wall, cpu = measure(loops, seconds)
    finally:
        close()
    frames = sum(t.frames for t in tallies)
    return (
        frames / wall,
        sum(t.lost for t in tallies),
        sum(t.incomplete for t in tallies),
        100.0 * cpu / wall / len(fakes),
    )


def interleaved(
    fakes: list[FakeCameraProcess], rate_hz: float, seconds: float, repeats: int
) -> dict[str, tuple[float, int, int, float]]:
    """bare, grab, bare, grab...: machine load drifts; alternating shares it out."""
    runs: dict[str, list[tuple[float, int, int, float]]] = {"bare": [], "grab": []}
    for _ in range(repeats):
        for path in runs:
            runs[path].append(run_path(path, fakes, rate_hz, seconds))
    return {
        path: (
            statistics.mean(r[0] for r in rs),
            sum(r[1] for r in rs),
            sum(r[2] for r in rs),
            statistics.mean(r[3] for r in rs),
        )
        for path, rs in runs.items()
    }


def disconnect_times(repeats: int) -> list[float]:
    times = []
    backend = AravisBackend(interfaces=("GigEVision",))
    for _ in range(repeats):
        fake = FakeCameraProcess(FakeCameraSpec("127.0.0.2", "BENCH-LOST"))
        fake.start()
        camera = backend.open(fake.spec.serial)
        try:
            camera.configure(free_run(30.0))
            camera.start()
            with camera.fetch(5.0):
                pass
            fake.kill()
            killed = time.monotonic()
            try:
                while time.monotonic() - killed < 30.0:
                    frame = camera.try_fetch(0.05)
                    if frame is not None:
                        frame.release()
            except DeviceLost:
                times.append(time.monotonic() - killed)
        finally:
            camera.close()
            fake.stop()
    return times


def arm_all(cameras: list[AravisCamera], fakes: list[FakeCameraProcess], pulse_hz: float) -> None:
    """Handshake: pulse until every camera delivered a frame (it is armed), then drain.

    A fake camera starts polling its trigger latch up to a frame period after
    AcquisitionStart; pulses before that would merge into one frame on that camera.
    """
    armed = [False] * len(cameras)
    with PulseTrain(fakes, pulse_hz):
        while not all(armed):
            for index, camera in enumerate(cameras):
                frame = camera.try_fetch(0.01)
                if frame is not None:
                    frame.release()
                    armed[index] = True
    for camera in cameras:  # frames of the last pulses still in flight
        while (frame := camera.try_fetch(0.1)) is not None:
            frame.release()


def trigger_skew_ms(
    n_cameras: int, pulse_hz: float, pulses: int
) -> tuple[list[float], list[float], int, int]:
    """Frames matched to the pulse whose time is nearest their device timestamp.

    Returns per-pulse skew (max - min device timestamp among the cameras that exposed on
    it, ms), every frame's delay after its pulse (ms), the pulses some camera missed, and
    frames lost or incomplete (frame-id gaps).
    """
    fakes = start_fleet(specs(n_cameras))
    backend = AravisBackend(interfaces=("GigEVision",))
    backend.discover()
    cameras = []
    try:
        settings = CameraSettings(
            width=640, height=512, exposure_us=1000.0, n_buffers=N_BUFFERS, packet_size=PACKET_SIZE
        )
        for fake in fakes:
            camera = backend.open(fake.spec.serial)
            camera.configure(settings)
            camera.start()
            cameras.append(camera)
        arm_all(cameras, fakes, pulse_hz)
        stamps: list[list[int]] = [[] for _ in cameras]
        tallies = [Tally() for _ in cameras]
        with PulseTrain(fakes, pulse_hz) as train:
            while train.count < pulses:
                for index, camera in enumerate(cameras):
                    while (frame := camera.try_fetch(0.005)) is not None:
                        with frame:
                            stamps[index].append(frame.device_timestamp_ns or 0)
                            tallies[index].add(frame.frame_id, frame.status is FrameStatus.COMPLETE)
        for index, camera in enumerate(cameras):  # the last pulses' frames
            while (frame := camera.try_fetch(0.2)) is not None:
                with frame:
                    stamps[index].append(frame.device_timestamp_ns or 0)
                    tallies[index].add(frame.frame_id, frame.status is FrameStatus.COMPLETE)
        pulse_ns = np.array(train.times_ns, dtype=np.int64)
        per_pulse: dict[int, list[int]] = {}
        delays = []
        for camera_stamps in stamps:
            stamp_ns = np.array(camera_stamps, dtype=np.int64)
            nearest = np.searchsorted(pulse_ns, stamp_ns, side="right") - 1  # the pulse before
            for pulse, stamp in zip(nearest.tolist(), stamp_ns.tolist(), strict=True):
                if pulse >= 0:
                    per_pulse.setdefault(pulse, []).append(stamp)
                    delays.append((stamp - pulse_ns[pulse]) / 1e6)
        complete = [v for v in per_pulse.values() if len(v) == n_cameras]
        skews = [(max(v) - min(v)) / 1e6 for v in complete]
        missed = len(pulse_ns) - len(complete)
        return skews, delays, missed, sum(t.lost + t.incomplete for t in tallies)
    finally:
        for camera in cameras:
            camera.close()
        stop_fleet(fakes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="measuring window per run")
    parser.add_argument("--rate-hz", type=float, default=30.0)
    parser.add_argument("--counts", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument(
        "--sweep", type=float, nargs="*", default=[60.0, 120.0], help="extra rates, grab path"
    )
    parser.add_argument(
        "--repeats", type=int, default=2, help="bare/grab alternations at --rate-hz"
    )
    parser.add_argument(
        "--no-packet-socket", action="store_true", help="receive through UDP sockets"
    )
    parser.add_argument(
        "--skip-extras", action="store_true", help="no disconnect and trigger-skew runs"
    )
    args = parser.parse_args()
    PACKET_SOCKET["use"] = not args.no_packet_socket

    receive = "packet socket where permitted" if PACKET_SOCKET["use"] else "UDP sockets"
    print(
        f"1280x1024 Mono8, {PACKET_SIZE}-byte packets, {N_BUFFERS} buffers, {receive}, {args.seconds:g} s windows, "
        f"bare/grab alternated x{args.repeats} (lost and incomplete summed over them)"
    )
    print(
        f"{'cams':>4} {'rate':>6} {'path':>5} {'fps all':>8} {'lost':>5} {'incompl':>7} {'CPU/cam %':>9} {'grab/bare':>9}"
    )
    for n in args.counts:
        fakes = start_fleet(specs(n))
        try:
            results = interleaved(fakes, args.rate_hz, args.seconds, args.repeats)
            for rate in args.sweep:
                results[f"grab@{rate:g}"] = run_path("grab", fakes, rate, args.seconds)
        finally:
            stop_fleet(fakes)
        bare_cpu = results["bare"][3]
        for key, (fps, lost, incomplete, cpu) in results.items():
            path, _, rate = key.partition("@")
            ratio = f"{cpu / bare_cpu:.2f}" if path == "grab" and not rate and bare_cpu > 0 else ""
            print(
                f"{n:>4} {float(rate or args.rate_hz):>6g} {path:>5} {fps:>8.1f} {lost:>5} {incomplete:>7} "
                f"{cpu:>9.2f} {ratio:>9}"
            )

    if args.skip_extras:
        return
    lost_after = disconnect_times(3)
    print(
        f"disconnect raised as DeviceLost after: {', '.join(f'{t * 1000:.0f} ms' for t in lost_after)}"
    )
    skews, delays, missed, bad = trigger_skew_ms(4, 30.0, 90)
    print(
        f"4 cameras triggered on Line0 at 30 Hz, 90 pulses: {bad} lost/incomplete frames, "
        f"{missed} pulses not seen by every camera; camera-to-camera skew median "
        f"{statistics.median(skews):.2f} ms, max {max(skews):.2f} ms; pulse-to-exposure delay "
        f"median {statistics.median(delays):.2f} ms, max {max(delays):.2f} ms"
    )


if __name__ == "__main__":
    main()
