"""Pre-flight of one host before arming: every check passes or fails with its fix named.

Checks (``PreflightCheck.name``): ``receive_buffer`` (net.core.rmem_max against the
largest frame burst of the host's GigE streams), ``mtu`` (jumbo frames where a camera's
packet size needs them), ``free_space`` (against the planned duration at the measured
write rate), ``write_bandwidth`` (a short O_DIRECT-or-fsync write probe of the volume
against the host's stream), ``camera`` (each camera present, configured, and its own
pre-flight), ``clock_sync`` (chrony, else systemd-timesyncd; "unknown" passes with a
note, since the trigger index does not depend on wall-clock sync).
"""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import psutil

from acquisition.cameras.pixels import image_size_bytes
from acquisition.cameras.protocol import Camera, CameraError
from acquisition.rig_model import CameraBackendKind, Encoding, RigCamera
from global_server.protocol.messages import PreflightCheck

RMEM_MAX = pathlib.Path("/proc/sys/net/core/rmem_max")
SYSCTL_FILE = "deploy/sysctl/60-oms-camera-network.conf"
JPEG_SHARE = 0.3  # a JPEG q90 frame of the studio is ~0.2-0.4 of its raw size
PROBE_BYTES = 64 << 20
HEADROOM = 1.5  # the volume must take the stream this many times over
GIGE = (CameraBackendKind.ARAVIS, CameraBackendKind.HARVESTERS)


@dataclass(frozen=True)
class HostLoad:
    """What the host must write: its cameras at the trigger rate, encoded as the rig says."""

    frames_per_s: float
    raw_bytes_per_s: float
    bytes_per_s: float  # after encoding (JPEG estimated)
    largest_frame: int

    @classmethod
    def of(cls, cameras: Sequence[RigCamera], rate_hz: float, encoding: Encoding) -> HostLoad:
        sizes = [image_size_bytes(c.settings) for c in cameras]
        raw = sum(sizes) * rate_hz
        share = {Encoding.RAW: 1.0, Encoding.JPEG: JPEG_SHARE, Encoding.LOSSLESS: 0.5}[encoding]
        return cls(len(cameras) * rate_hz, raw, raw * share, max(sizes))


def receive_buffer_check(load: HostLoad, cameras: Sequence[RigCamera], rmem_path: pathlib.Path = RMEM_MAX) -> PreflightCheck:
    if not any(c.backend in GIGE for c in cameras):
        return PreflightCheck("receive_buffer", True, "no network cameras on this host (sim): not needed")
    needed = 2 * load.largest_frame  # a frame arrives as one burst at wire speed: hold two
    try:
        have = int(rmem_path.read_text().split()[0])
    except (OSError, ValueError) as exc:
        return PreflightCheck("receive_buffer", False, f"cannot read {rmem_path}: {exc}",
                              f"apply {SYSCTL_FILE} with 'sysctl -p {SYSCTL_FILE}'")
    detail = f"net.core.rmem_max = {have} bytes; two {load.largest_frame}-byte frames need {needed}"
    if have >= needed:
        return PreflightCheck("receive_buffer", True, detail)
    return PreflightCheck("receive_buffer", False, detail,
                          f"raise it: 'sysctl -p {SYSCTL_FILE}' (rmem_max = 67108864), persistent in /etc/sysctl.d")


def mtu_check(cameras: Sequence[RigCamera], mtus: dict[str, int] | None = None) -> PreflightCheck:
    wanted = max((c.settings.packet_size or 1500 for c in cameras if c.backend in GIGE), default=None)
    if wanted is None:
        return PreflightCheck("mtu", True, "no network cameras on this host (sim): not needed")
    if mtus is None:
        mtus = {name: s.mtu for name, s in psutil.net_if_stats().items() if s.isup and name != "lo"}
    need = wanted  # GevSCPSPacketSize counts the IP and UDP headers: the whole IP packet fits the MTU
    best = max(mtus.items(), key=lambda kv: kv[1], default=(None, 0))
    detail = f"packet size {wanted} needs MTU >= {need}; interfaces up: " + (
        ", ".join(f"{n} {m}" for n, m in sorted(mtus.items())) or "none")
    if best[1] >= need:
        return PreflightCheck("mtu", True, detail)
    return PreflightCheck("mtu", False, detail,
                          f"enable jumbo frames on the camera NIC ('ip link set dev IFACE mtu 9000', deploy/nic-settings.sh) "
                          f"or lower packet_size in the rig file to {max(576, best[1])}")


def write_probe(folder: pathlib.Path, size: int = PROBE_BYTES) -> float:
    """Write ``size`` bytes to a scratch file on the volume, synced; bytes per second."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f".oms-write-probe-{os.getpid()}"
    block = os.urandom(1 << 20)
    start = time.perf_counter()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        for _ in range(max(1, size >> 20)):
            os.write(fd, block)
        os.fdatasync(fd)
    finally:
        os.close(fd)
        path.unlink(missing_ok=True)
    return max(1, size >> 20) * (1 << 20) / max(time.perf_counter() - start, 1e-9)


def bandwidth_check(load: HostLoad, measured_bps: float) -> PreflightCheck:
    need = load.bytes_per_s * HEADROOM
    detail = f"wrote {measured_bps / 1e6:.0f} MB/s; the stream needs {load.bytes_per_s / 1e6:.1f} MB/s ({HEADROOM}x headroom: {need / 1e6:.1f})"
    if measured_bps >= need:
        return PreflightCheck("write_bandwidth", True, detail)
    return PreflightCheck("write_bandwidth", False, detail,
                          "record to a faster volume (NVMe), use JPEG encoding, or fewer cameras on this host")


def free_space_check(volume: pathlib.Path, load: HostLoad, planned_duration_s: float | None,
                     measured_bps: float) -> PreflightCheck:
    free = shutil.disk_usage(_existing(volume)).free
    rate = min(load.bytes_per_s, measured_bps)  # the volume cannot take more than it measured
    if planned_duration_s is None:
        hours = free / load.bytes_per_s / 3600
        return PreflightCheck("free_space", True, f"{free / 1e9:.1f} GB free: {hours:.1f} h at {load.bytes_per_s / 1e6:.1f} MB/s "
                              "(no planned duration given)")
    need = load.bytes_per_s * planned_duration_s
    detail = (f"{free / 1e9:.2f} GB free on {volume}; {planned_duration_s:g} s at {load.bytes_per_s / 1e6:.1f} MB/s "
              f"needs {need / 1e9:.2f} GB (the probe measured {rate / 1e6:.0f} MB/s)")
    if free >= need:
        return PreflightCheck("free_space", True, detail)
    return PreflightCheck("free_space", False, detail,
                          f"free {((need - free) / 1e9):.2f} GB (archive and delete old sessions: oms archive), "
                          f"or plan at most {free / load.bytes_per_s:.0f} s")


def _existing(path: pathlib.Path) -> pathlib.Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def camera_checks(cameras: Sequence[RigCamera], opened: dict[str, Camera], rate_hz: float) -> list[PreflightCheck]:
    out = []
    for rig_camera in cameras:
        camera = opened.get(rig_camera.name)
        if camera is None:
            out.append(PreflightCheck("camera", False, f"{rig_camera.serial!r} is not open (not found or lost)",
                                      "check its cable and power, then 'oms cameras list'", rig_camera.name))
            continue
        try:
            report = camera.preflight(rate_hz)
        except CameraError as exc:
            out.append(PreflightCheck("camera", False, f"pre-flight failed: {exc}", "reopen the camera (power-cycle it)",
                                      rig_camera.name))
            continue
        notes = "; ".join(report.notes)
        if report.ok:
            out.append(PreflightCheck("camera", True, f"{rig_camera.serial} configured" + (f"; {notes}" if notes else ""),
                                      camera=rig_camera.name))
        else:
            out.append(PreflightCheck("camera", False, "; ".join(report.problems),
                                      "fix the rig file's settings for this camera (oms rig check) or the device",
                                      rig_camera.name))
    return out


Runner = Callable[[list[str]], str | None]


def _run(argv: list[str]) -> str | None:
    if shutil.which(argv[0]) is None:
        return None
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=3, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout if done.returncode == 0 else None


def clock_sync_state(run: Runner = _run) -> str:
    """"synchronised (SOURCE ...)", "unsynchronised (SOURCE ...)" or "unknown (...)"."""
    out = run(["chronyc", "-n", "tracking"])
    if out is not None:
        fields = {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in out.splitlines() if ":" in line)}
        leap, offset = fields.get("Leap status", ""), fields.get("System time", "")
        state = "synchronised" if leap == "Normal" else "unsynchronised"
        return f"{state} (chrony: leap status {leap or '?'}, {offset or 'offset unknown'})"
    out = run(["timedatectl", "show", "-p", "NTPSynchronized", "--value"])
    if out is not None and out.strip() in ("yes", "no"):
        return f"{'synchronised' if out.strip() == 'yes' else 'unsynchronised'} (systemd-timesyncd)"
    return "unknown (no chrony or timedatectl on this host)"


def clock_check(state: str) -> PreflightCheck:
    if state.startswith("unsynchronised"):
        return PreflightCheck("clock_sync", False, state,
                              "start chrony (or PTP: ptp4l + phc2sys) and wait until 'chronyc tracking' says Normal")
    return PreflightCheck("clock_sync", True, state + ("" if state.startswith("synchronised") else
                          "; trigger indices do not depend on it, session times do"))
