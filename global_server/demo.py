"""``oms demo``: the whole appliance on a simulated studio, every part in its own process.

What runs (one process group, ``global_server.demo_processes``):

1. the 33120A emulator on a pseudo-terminal (``oms trigger emulate --device agilent33120a
   --link DIR/trigger.pty --wire WIRE``): its output pulses go out on the simulated TTL wire;
2. the global server (``oms global-server``);
3. two local servers (``oms local-server --host local1|local2``), each with half the sim
   cameras, rendering the seeded macaque scene from its cameras' viewpoints ahead, at start;
   ``local1`` owns the trigger and drives the emulator through the real serial driver;
4. the pose server (``oms pose-server``) and one pose worker per host (``oms pose-worker``),
   reading the local servers' live taps;
5. in this process: a TTL-wire receiver (the pulse edges), a pose-stream subscriber that
   scores every pose against the scene's ground truth, and the session, started with the
   operator's own command (``oms session start --pulses N``) and reported with
   ``oms session report``.

The report (``DIR/demo-report.json``) and the picture (``DIR/demo.png``) hold figures measured
in this run only.
"""

from __future__ import annotations

import json
import math
import pathlib
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from acquisition.rig_model import SimSource, TriggerDevice
from acquisition.studio import simulate_scene
from acquisition.studio.sim_rig import host_names, write_sim_rig
from global_server.demo_picture import write_pose_picture
from global_server.demo_processes import ProcessGroup
from global_server.demo_score import DemoScorer, latency_breakdown
from global_server.protocol import messages as m
from global_server.protocol.control import ControlClient, ControlTimeout
from inference.geometry import Rig
from inference.geometry.calibration_file import load_calibration
from inference.geometry.skeleton import MACAQUE

HOSTS = 2
FINAL_STATES = ("finalized", "failed", "aborted")
REPORT_NAME = "demo-report.json"
PICTURE_NAME = "demo.png"
STATUS_TIMEOUT_S = 2.0


class DemoError(RuntimeError):
    """The demo could not run to its end: which part, and why (its log named)."""


@dataclass(frozen=True)
class DemoConfig:
    out: pathlib.Path
    cameras: int = 8
    rate_hz: float = 5.0
    duration_s: float = 10.0
    downscale: int = 2  # of the studio's 1280 x 1024 cameras: 640 x 512
    scene_seed: int = 0
    worker_threads: int = 1
    refine: bool = True  # the pose server's causal refiner
    startup_timeout_s: float = 300.0  # the local servers render the scene ahead before they register

    def __post_init__(self) -> None:
        if isinstance(self.cameras, bool) or not isinstance(self.cameras, int) or not 2 <= self.cameras <= 62:
            raise ValueError(f"--cameras must be an integer from 2 to 62, got {self.cameras!r}")
        if not (isinstance(self.rate_hz, float | int) and math.isfinite(self.rate_hz) and 0.5 <= self.rate_hz <= 100):
            raise ValueError(f"--rate must be a number of Hz from 0.5 to 100, got {self.rate_hz!r}")
        if not (isinstance(self.duration_s, float | int) and math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"--duration must be a number of seconds > 0, got {self.duration_s!r}")
        if isinstance(self.downscale, bool) or not isinstance(self.downscale, int) or self.downscale not in (1, 2, 4, 8):
            raise ValueError(f"--downscale must be 1, 2, 4 or 8, got {self.downscale!r}")
        if self.pulses < 2:
            raise ValueError(
                f"--duration {self.duration_s:g} s at --rate {self.rate_hz:g} Hz is {self.pulses} pulse(s); "
                "the demo needs at least 2"
            )

    @property
    def pulses(self) -> int:
        return round(self.duration_s * self.rate_hz)


class _Studio:
    """The running demo: its processes, its clients, and what they have seen."""

    def __init__(self, config: DemoConfig, status: Callable[[str], None]) -> None:
        self.config = config
        self.status = status
        self.out = config.out.absolute()
        self.session = time.strftime("demo-%Y%m%d-%H%M%S")
        self.group = ProcessGroup(self.out / "logs" / self.session)
        self.timings = self.out / "logs" / self.session / "pose-timings.jsonl"
        self._stop = threading.Event()
        # a live tap of its own: another studio on this machine may run hosts named local1, local2
        shm = pathlib.Path("/dev/shm")
        self.tap_dir = pathlib.Path(tempfile.mkdtemp(prefix="oms-demo-", dir=shm if shm.is_dir() else None))
        self._threads: list[threading.Thread] = []
        self.wire = None
        self.control: ControlClient | None = None
        self._last_frames = (0, 0)

    # --- the studio ----------------------------------------------------------------------
    def write_rig(self) -> None:
        c = self.config
        files = write_sim_rig(
            self.out, c.cameras, HOSTS, source=SimSource.RENDER, trigger=TriggerDevice.AGILENT_33120A,
            scene_seed=c.scene_seed, force=True, rate_hz=c.rate_hz, downscale=c.downscale,
            scene_frames=c.pulses,
        )
        # sync records travel once a second: a frame's record may reach the server ~2 s after
        # its pulse on a loaded laptop, which is not a late frame
        text = files.rig_path.read_text() + "\n[sync]\nframe_wait_ms = 3000.0\nskew_alarm_ms = 5.0\n"
        files.rig_path.write_text(text)
        self.rig_path = files.rig_path
        self.rig = files.rig
        self.link = files.trigger_link
        self.calibration = Rig(load_calibration(files.calibration_path))
        self.scene = simulate_scene(c.pulses, seed=c.scene_seed)
        self.scorer = DemoScorer(self.scene.points3d[:, 0])

    def start_processes(self) -> None:
        rig = str(self.rig_path)
        wire = self.rig.trigger.wire
        detections = f"ipc://{self.out / 'logs' / self.session / 'detections'}"
        if len(detections) > 100:
            from acquisition.studio.sim_rig import free_tcp_ports

            detections = f"tcp://127.0.0.1:{free_tcp_ports(1)[0]}"
        if self.link.exists() or self.link.is_symlink():
            self.link.unlink()
        self.group.start("trigger-emulator", "trigger", "emulate", "--device", "agilent33120a",
                         "--link", str(self.link), "--wire", wire)
        self._wait("the 33120A emulator's pseudo-terminal", lambda: self.link.exists(), 30.0)
        self.group.start("global-server", "global-server", "--rig", rig,
                         "--state-dir", str(self.out / "global"))
        for host in host_names(HOSTS):
            self.group.start(f"local-server-{host}", "local-server", "--rig", rig, "--host", host,
                             "--ring-mb", str(self._ring_mb()), "--tap-dir", str(self.tap_dir), "--index-entries", str(max(4096, 2 * self.config.pulses)))
        self.group.start("pose-server", "pose-server", "--rig", rig, "--detections", detections,
                         "--session", self.session, "--timings", str(self.timings),
                         *(() if self.config.refine else ("--no-refine",)))
        for host in host_names(HOSTS):
            self.group.start(f"pose-worker-{host}", "pose-worker", "--rig", rig, "--host", host,
                             "--detections", detections, "--threads", str(self.config.worker_threads),
                             "--tap-dir", str(self.tap_dir))

    def _ring_mb(self) -> int:
        c = self.config
        width, height = self.calibration[0].size
        per_camera = width * height * (c.pulses + 64) / 2**20
        cameras_per_host = math.ceil(c.cameras / HOSTS)
        return max(16, math.ceil(per_camera * cameras_per_host * 1.5))

    def start_clients(self) -> None:
        from inference.stream import PoseSubscriber
        from trigger.ttl_wire import TtlWireReceiver

        self.wire = TtlWireReceiver(self.rig.trigger.wire, name="demo ttl-wire")
        self.wire.subscribe(self.scorer.on_pulse)
        self.subscriber = PoseSubscriber(self.rig.endpoints.pose_stream)
        thread = threading.Thread(target=self._read_poses, name="demo pose subscriber", daemon=True)
        thread.start()
        self._threads.append(thread)
        self.control = ControlClient(self.rig.endpoints.control, name="oms-demo")

    def _read_poses(self) -> None:
        while not self._stop.is_set():
            try:
                pose = self.subscriber.receive(0.2)
            except TimeoutError:
                continue
            self.scorer.on_pose(pose)

    def wait_ready(self) -> float:
        """Until every local server has registered (each renders its views first) and the
        pose processes are up; the seconds it took."""
        started = time.monotonic()
        hosts = set(host_names(HOSTS))

        def registered() -> bool:
            up = {h.host for h in self.rig_status().hosts if h.state not in ("not connected", "lost")}
            return hosts <= up

        self._wait("the local servers to render the scene and register", registered, self.config.startup_timeout_s)
        for host in hosts:
            log = self.group.log_dir / f"pose-worker-{host}.log"
            self._wait(f"pose worker {host} to load its model",
                       lambda log=log: log.exists() and "pose-worker" in log.read_text(errors="replace"), 120.0)
        log = self.group.log_dir / "pose-server.log"
        self._wait("the pose server", lambda: log.exists() and "pose-server:" in log.read_text(errors="replace"), 120.0)
        self.subscriber.wait_for_meta(30.0)
        return time.monotonic() - started

    def rig_status(self) -> m.RigStatus:
        assert self.control is not None
        try:
            reply = self.control.request(m.Status(), STATUS_TIMEOUT_S)
        except ControlTimeout:
            return m.RigStatus((), None, "unknown")
        assert isinstance(reply, m.RigStatus)
        return reply

    def _wait(self, what: str, done: Callable[[], bool], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            self.group.check_alive()
            if time.monotonic() > deadline:
                raise DemoError(f"gave up waiting {timeout_s:g} s for {what} (logs in {self.group.log_dir})")
            self.status(f"waiting for {what} ({time.monotonic() - deadline + timeout_s:.0f} s)")
            time.sleep(0.25)  # polling other processes' state; nothing here to wait on

    # --- the session ------------------------------------------------------------------------
    def oms(self, *args: str, timeout_s: float = 120.0) -> str:
        """Run an operator command to its end; its output, or a DemoError naming it."""
        command = [sys.executable, "-m", "global_server.cli", *args]
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s, env=self.group.env)
        if done.returncode != 0:
            raise DemoError(f"'oms {' '.join(args[:2])}' failed (status {done.returncode}): "
                            f"{(done.stderr or done.stdout).strip()}")
        return done.stdout

    def run_session(self) -> dict:
        c = self.config
        rig = str(self.rig_path)
        self.oms("session", "start", "--rig", rig, "--name", self.session, "--pulses", str(c.pulses),
                 "--subject", "synthetic-macaque", "--notes", "oms demo")
        self.session_started = time.monotonic()
        deadline = self.session_started + c.duration_s + 120.0
        state = "recording"
        while state not in FINAL_STATES:
            self.group.check_alive()
            if time.monotonic() > deadline:
                raise DemoError(f"session {self.session} still {state} {c.duration_s + 120:g} s after its start")
            status = self.rig_status()
            if status.session == self.session:
                state = status.state
            self.status(self.live_line(status))
            time.sleep(0.5)  # the status line's refresh
        if state != "finalized":
            raise DemoError(f"session {self.session} ended {state}; see {self.group.log_dir / 'global-server.log'}")
        # the last poses follow the last frames by the pipeline's latency
        last = c.pulses - 1
        settle = time.monotonic() + 10.0
        while last not in self.scorer.scores and time.monotonic() < settle:
            self.status(self.live_line(None))
            time.sleep(0.2)
        report_path = self.out / "logs" / self.session / "session-report.json"
        self.oms("session", "report", self.session, "--rig", rig, "--json", str(report_path))
        return json.loads(report_path.read_text())

    def live_line(self, status: m.RigStatus | None) -> str:
        frames = gaps = 0
        if status is not None:
            for host in status.hosts:
                for camera in host.cameras:
                    frames += camera.frames
                    gaps += camera.gaps
        # a stopped host reports no cameras: keep the session's last figures on the line
        frames, gaps = max((frames, gaps), self._last_frames)
        self._last_frames = (frames, gaps)
        pulses = len(self.scorer.edges_ns)
        scores = self.scorer.scores
        newest = scores[max(scores)] if scores else None
        error = "-" if newest is None or not np.isfinite(newest.errors_m).any() else \
            f"{np.nanmedian(newest.errors_m) * 1000:.0f} mm"
        latency = "-" if newest is None or newest.latency_ns is None else f"{newest.latency_ns / 1e6:.0f} ms"
        return (f"pulses {pulses}/{self.config.pulses}  frames {frames}/{pulses * self.config.cameras}  "
                f"gaps {gaps}  poses {len(scores)}  3D error {error}  latency {latency}")

    # --- the end ------------------------------------------------------------------------------
    def close(self) -> list[str]:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        killed = self.group.stop()
        shutil.rmtree(self.tap_dir, ignore_errors=True)
        for closer in (getattr(self, "subscriber", None), self.wire, self.control):
            if closer is not None:
                closer.close()
        return killed

    def report(self, session: dict, startup_s: float) -> dict:
        c = self.config
        score = self.scorer.summary()
        pulses = len(self.scorer.edges_ns)
        first_edge = self.scorer.edge_wall_ns(0)
        last_pose = max(self.scorer.received_ns.values(), default=None)
        rtf = None
        if first_edge is not None and last_pose is not None and pulses:
            rtf = round((pulses / c.rate_hz) / ((last_pose - first_edge) / 1e9), 3)
        covered = len([k for k in self.scorer.scores if k < pulses])
        sync = session.get("sync", {})
        return {
            "session": self.session,
            "cameras": c.cameras,
            "hosts": HOSTS,
            "rate_hz": c.rate_hz,
            "duration_s": c.duration_s,
            "image_size": list(self.calibration[0].size),
            "trigger": "agilent33120a (emulated on a pseudo-terminal, real serial driver)",
            "frames_expected": session.get("frames_expected"),
            "frames_received": session.get("frames_received"),
            "gaps": session.get("gaps"),
            "trigger_indices": pulses,
            "pulses_emitted_by_trigger": session.get("pulses_emitted"),
            "poses_published": score["poses_published"],
            "pose_coverage": round(covered / pulses, 4) if pulses else None,
            "median_error_m": score["median_error_m"],
            "p90_error_m": score["p90_error_m"],
            "per_landmark_median_error_m": score["per_landmark_median_error_m"],
            "landmarks_missing": score["landmarks_missing"],
            "latency_ms": {**score["latency_ms"], "breakdown": latency_breakdown(self.timings, self.scorer)},
            "real_time_factor": rtf,
            "sync": {
                "spread_p50_ms": sync.get("spread_p50_ms"),
                "spread_p99_ms": sync.get("spread_p99_ms"),
                "spread_max_ms": sync.get("spread_max_ms"),
                "late_frames": sum(c.get("late", 0) for c in sync.get("cameras", {}).values()),
                "missing_frames": sum(c.get("missing", 0) for c in sync.get("cameras", {}).values()),
                "alarms": {k: v for k, v in (sync.get("alarms") or {}).items() if v},
                "problems": session.get("problems"),
            },
            "startup_s": round(startup_s, 1),
            "session_report": str(self.out / "logs" / self.session / "session-report.json"),
            "logs": str(self.group.log_dir),
        }

    def picture(self, path: pathlib.Path) -> pathlib.Path | None:
        scores = self.scorer.scores
        if not scores:
            return None
        # the pose nearest the middle of the session that has every landmark
        middle = self.config.pulses // 2
        complete = [k for k, s in scores.items() if np.isfinite(s.errors_m).all()] or list(scores)
        k = min(complete, key=lambda i: abs(i - middle))
        positions = scores[k].positions
        errors = scores[k].errors_m[np.isfinite(scores[k].errors_m)]
        here = f"; median 3D error here {np.median(errors) * 1000:.0f} mm" if errors.size else ""
        caption = (f"oms demo: {self.config.cameras} cameras, {self.config.rate_hz:g} Hz; green: published pose "
                   f"reprojected, red: ground truth{here}")
        return write_pose_picture(path, self.scene, self.calibration, k, positions, caption=caption)


def run_demo(config: DemoConfig, status: Callable[[str], None] = lambda line: None,
             picture: pathlib.Path | None = None) -> dict:
    """Run the demo to its end; the report (also written to ``OUT/demo-report.json``)."""
    studio = _Studio(config, status)
    studio.write_rig()
    try:
        studio.start_processes()
        studio.start_clients()
        startup_s = studio.wait_ready()
        session = studio.run_session()
    finally:
        killed = studio.close()
    report = studio.report(session, startup_s)
    report["processes_killed_at_stop"] = killed
    report["process_group"] = studio.group.pgid
    png = picture or studio.out / PICTURE_NAME
    written = studio.picture(png)
    report["picture"] = None if written is None else str(written)
    report["landmarks"] = list(MACAQUE.landmarks)
    return report
