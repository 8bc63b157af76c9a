"""A simulated host's live tap: rendered studio frames published on a pulse schedule.

Stands in for a local server's grab threads when testing and benchmarking the live-pose
path without cameras: frames of a simulated scene (``acquisition.studio``) are rendered
once, then at each pulse ``k`` (every ``1 / rate_hz`` from the start) the process waits
for the frame's modelled exposure and transfer (``exposure_us`` plus the frame's bytes
at ``link_gbps``), stamps ``host_receive_ns`` and publishes frame ``k mod n_frames``
of every camera into the tap, as the local server would. It never waits for a reader.

``python -m inference.workers.sim_tap --calibration C.toml --prefix P --cameras a,b ...``
runs one until SIGTERM (``--epoch-wall-ns``: the same pulse 0 for every simulated host); ``--edges PATH`` writes each pulse's edge time (wall clock, ns).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Sequence

import numpy as np

from acquisition.livetap import LiveTapWriter
from inference.geometry import Rig
from inference.geometry.calibration_file import load_calibration


def render_frames(rig: Rig, n_frames: int, seed: int) -> np.ndarray:
    """(n_frames, V, H, W) uint8 Mono8 frames of a simulated scene through ``rig``."""
    from acquisition.studio import RenderedFrameSource, simulate_scene

    source = RenderedFrameSource(simulate_scene(n_frames, seed=seed), rig)
    return np.stack(
        [np.stack([source.frame(c, k) for c in range(len(rig))]) for k in range(n_frames)]
    )


class SimTap:
    """Publish ``frames`` (F, V, H, W) of ``camera_names`` under ``prefix`` at ``rate_hz``."""

    def __init__(
        self,
        frames: np.ndarray,
        camera_names: Sequence[str],
        prefix: str,
        *,
        directory: str = "/dev/shm",
        rate_hz: float = 30.0,
        exposure_us: float = 2000.0,
        link_gbps: float = 1.0,
        n_slots: int = 8,
    ) -> None:
        self.frames = frames
        self.names = list(camera_names)
        self.rate_hz = rate_hz
        height, width = frames.shape[2:4]
        self.width, self.height = width, height
        self.delay_ns = int(exposure_us * 1e3 + width * height * 8 / (link_gbps * 1e9) * 1e9)
        self.writers = [
            LiveTapWriter(
                prefix, name, slot_bytes=width * height, n_slots=n_slots, directory=directory
            )
            for name in self.names
        ]
        self.edges_wall_ns: list[int] = []
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    def run(self, n_pulses: int | None = None, epoch_wall_ns: int | None = None) -> None:
        """Publish pulse ``k`` at ``epoch_wall_ns + k / rate_hz`` (default epoch: now), from
        the first pulse still to come: taps given one epoch publish each index together,
        as hosts on one trigger line do."""
        period_ns = int(1e9 / self.rate_hz)
        offset = time.time_ns() - time.monotonic_ns()
        now = time.monotonic_ns()
        start = now if epoch_wall_ns is None else epoch_wall_ns - offset
        first_index = max(0, -(-(now - start) // period_ns))
        k = first_index
        while not self._stop.is_set() and (n_pulses is None or k - first_index < n_pulses):
            edge = start + k * period_ns
            received = edge + self.delay_ns
            wait = (received - time.monotonic_ns()) / 1e9
            if wait > 0 and self._stop.wait(wait):
                break
            self.edges_wall_ns.append(edge + offset)
            images = self.frames[k % len(self.frames)]
            host_ns = time.monotonic_ns()
            for writer, image in zip(self.writers, images, strict=True):
                writer.publish(
                    k,
                    image,
                    pixel_format="Mono8",
                    width=self.width,
                    height=self.height,
                    stride=self.width,
                    device_frame_id=k,
                    host_receive_ns=host_ns,
                )
            k += 1

    def close(self) -> None:
        for writer in self.writers:
            writer.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m inference.workers.sim_tap", description=__doc__.splitlines()[0]
    )
    add = parser.add_argument
    add("--calibration", required=True)
    add("--prefix", required=True)
    add("--cameras", required=True, help="comma-separated camera names of this host")
    add("--directory", default="/dev/shm")
    add("--rate-hz", type=float, default=30.0)
    add("--frames", type=int, default=10, help="scene frames rendered (looped)")
    add("--seed", type=int, default=0)
    add("--pulses", type=int, default=None)
    add(
        "--epoch-wall-ns",
        type=int,
        default=None,
        help="time of pulse 0 (time.time_ns()); default: now",
    )
    add("--edges", default=None, help="write the pulse edge times (wall ns), one a line")
    args = parser.parse_args(argv)
    rig = Rig(load_calibration(args.calibration)).subset(args.cameras.split(","))
    frames = render_frames(rig, args.frames, args.seed)
    tap = SimTap(frames, rig.names, args.prefix, directory=args.directory, rate_hz=args.rate_hz)
    signal.signal(signal.SIGTERM, lambda *_: tap.stop())
    print("sim-tap ready", flush=True)
    try:
        tap.run(args.pulses, args.epoch_wall_ns)
    finally:
        tap.close()
        if args.edges:
            with open(args.edges, "w", encoding="utf-8") as f:
                f.writelines(f"{e}\n" for e in tap.edges_wall_ns)
    return 0


if __name__ == "__main__":
    sys.exit(main())
