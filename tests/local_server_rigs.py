"""Rig files for the local-server tests: N sim cameras on one host, small frames."""

from __future__ import annotations

import pathlib

from acquisition.rig_model import RigFile
from acquisition.rigfile import load_rig_file


def write_sim_rig(folder: pathlib.Path, n_cameras: int, *, width: int = 64, height: int = 48,
                  encoding: str = "raw", control: str = "tcp://127.0.0.1:5550", trigger: str = "sim",
                  host: str = "solo", rate_hz: float = 30.0, extra: str = "",
                  trigger_host: str | None = None) -> pathlib.Path:
    cameras = "\n".join(
        f'[[camera]]\nname = "cam_{i + 1}"\nserial = "SIM-{i + 1:04d}"\nhost = "{host}"\n' for i in range(n_cameras)
    )
    quality = 'jpeg_quality = 90\n' if encoding == "jpeg" else ""
    trigger_table = f'[[host]]\nname = "{trigger_host}"\naddress = "127.0.0.1"\n' if trigger_host else ""
    text = f"""
[defaults.camera]
backend = "sim"
width = {width}
height = {height}
exposure_us = 2000.0

[[host]]
name = "{host}"
address = "127.0.0.1"
{trigger_table}
{cameras}

[trigger]
device = "{trigger}"
host = "{trigger_host or host}"
rate_hz = {rate_hz}

[storage]
volume = "{folder / 'volume'}"
encoding = "{encoding}"
{quality}
[endpoints]
control = "{control}"
telemetry = "tcp://127.0.0.1:5551"
pose_stream = "tcp://127.0.0.1:5552"
{extra}
"""
    path = folder / "rig.toml"
    path.write_text(text)
    return path


def sim_rig(folder: pathlib.Path, n_cameras: int, **kw) -> RigFile:
    return load_rig_file(write_sim_rig(folder, n_cameras, **kw))


def record_with_pulses(server, bus, *, session: str = "s1", rate_hz: float = 50.0) -> None:
    """Configure, arm and start ``server`` (a LocalServer driven in-process, no global
    server) for ``session``, then start ``bus`` (a SimulatedTriggerBus) pulsing at ``rate_hz``."""
    from global_server.protocol.messages import Arm, Configure, Start
    from trigger.protocol import TriggerConfig

    server._configure(Configure(session, "", ""), None)
    server._arm(Arm(session), None)
    server._start(Start(session), None)
    bus.configure(TriggerConfig(rate_hz=rate_hz))
    bus.arm()
    bus.start()
