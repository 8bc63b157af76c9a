"""The simulated studio on one machine: a rig of N sim cameras over H hosts, and one
simulated local-server process per host (``acquisition.local_server.sim_local_server``)
joined by the simulated TTL wire.

``oms sync-check --sim``, the global-server tests and ``benchmarks/global_server_bench.py``
stand on it; everything between the global server and the hosts is the real control
plane (ZeroMQ, the protocol, CURVE where keys are given) over ``ipc://`` in ``folder``.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
from collections.abc import Sequence

from acquisition.local_server.sim_local_server import Fault
from acquisition.rig_model import RigFile
from acquisition.rigfile import load_rig_file

WIRE_FILE = "ttl-wire"


def camera_names(cameras: int) -> list[str]:
    return [f"cam_{i}" for i in range(1, cameras + 1)]


def write_sim_rig(
    folder: str | os.PathLike[str],
    cameras: int,
    hosts: int,
    *,
    rate_hz: float = 30.0,
    skew_alarm_ms: float = 1.0,
) -> pathlib.Path:
    """``folder/rig.toml``: cameras ``cam_1..cam_N`` dealt in turn to hosts ``local1..local_H``;
    the trigger (the sim bus) on ``local1``; endpoints ``ipc://`` in ``folder``."""
    if not isinstance(cameras, int) or cameras < 1:
        raise ValueError(f"--cameras must be an integer >= 1, got {cameras!r}")
    if not isinstance(hosts, int) or not 1 <= hosts <= cameras:
        raise ValueError(
            f"--hosts must be an integer from 1 to the camera count ({cameras}), got {hosts!r}"
        )
    folder = pathlib.Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    lines = [f"# a simulated studio: {cameras} cameras on {hosts} hosts (oms sync-check --sim)", ""]
    lines += ["[trigger]", 'device = "sim"', 'host = "local1"', f"rate_hz = {float(rate_hz)}", ""]
    lines += [
        "[storage]",
        f'volume = "{folder / "volume"}"',
        'mode = "ring"',
        'encoding = "raw"',
        "",
    ]
    lines += (
        ["[endpoints]"]
        + [f'{k} = "ipc://{folder / k}"' for k in ("control", "telemetry", "pose_stream")]
        + [""]
    )
    lines += ["[sync]", f"skew_alarm_ms = {float(skew_alarm_ms)}", ""]
    for h in range(1, hosts + 1):
        lines += ["[[host]]", f'name = "local{h}"', 'address = "127.0.0.1"', ""]
    for i, name in enumerate(camera_names(cameras)):
        lines += [
            "[[camera]]",
            f'name = "{name}"',
            f'serial = "SIM-{i + 1}"',
            f'host = "local{i % hosts + 1}"',
        ]
        lines += ['backend = "sim"', ""]
    path = folder / "rig.toml"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


class SimStudio:
    """One sim local-server process per rig host, connected to ``control``; ``close()``
    ends them (SIGTERM, then SIGKILL) and waits for each."""

    def __init__(
        self,
        rig: RigFile,
        *,
        control: str | None = None,
        faults: Sequence[Fault] = (),
        keys: str | os.PathLike[str] | None = None,
        software_version: str | None = None,
    ) -> None:
        self.rig = rig
        self.control = control or rig.endpoints.control
        self.folder = rig.path.parent
        self.wire = f"ipc://{self.folder / WIRE_FILE}"
        names = set(rig.camera_names)
        unknown = sorted({f.camera for f in faults} - names)
        if unknown:
            raise ValueError(
                f"--inject names camera(s) not in the rig: {', '.join(unknown)} (cameras: cam_1..cam_{len(names)})"
            )
        self.faults = tuple(faults)
        self.keys = keys
        self.software_version = software_version
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        try:
            # the trigger host first: it binds the wire the others subscribe to
            for host in sorted(rig.hosts, key=lambda h: h.name != rig.trigger.host):
                self.spawn(host.name)
        except BaseException:
            self.close()
            raise

    def command(self, host: str) -> list[str]:
        cams = [c.name for c in self.rig.cameras_on(host)]
        cmd = [
            sys.executable,
            "-m",
            "acquisition.local_server.sim_local_server",
            "--control",
            self.control,
        ]
        cmd += ["--host", host, "--cameras", ",".join(cams), "--wire", self.wire]
        cmd += ["--folder", str(self.folder / "volume" / host)]
        if host == self.rig.trigger.host:
            cmd.append("--owns-trigger")
        for f in self.faults:
            if f.camera in cams:
                cmd += ["--inject", f.text()]
        if self.keys is not None:
            cmd += ["--keys", str(self.keys)]
        if self.software_version is not None:
            cmd += ["--software-version", self.software_version]
        return cmd

    def spawn(self, host: str) -> subprocess.Popen[bytes]:
        env = dict(os.environ)
        root = str(pathlib.Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
        process = subprocess.Popen(self.command(host), env=env, stdin=subprocess.DEVNULL)
        self.processes[host] = process
        return process

    def kill(self, host: str) -> None:
        """Kill a host's process outright (a crash, a pulled cable)."""
        process = self.processes.pop(host)
        process.kill()
        process.wait(10)

    def close(self) -> None:
        for process in self.processes.values():
            if process.poll() is None:
                process.terminate()
        for process in self.processes.values():
            try:
                process.wait(5)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(5)
        self.processes.clear()

    def __enter__(self) -> SimStudio:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def load_sim_rig(
    folder: str | os.PathLike[str], cameras: int, hosts: int, **kwargs: float
) -> RigFile:
    return load_rig_file(write_sim_rig(folder, cameras, hosts, **kwargs))
