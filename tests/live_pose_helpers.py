"""A small simulated studio for the live-pose tests: rig file, calibration, model."""

from __future__ import annotations

import pathlib
import socket
from collections.abc import Mapping, Sequence

from acquisition.studio.render import scaled_rig
from inference.geometry import Rig, studio_rig
from inference.geometry.calibration_file import save_calibration
from tests.model_onnx_helpers import bright_spot_model

DOWNSCALE = 8  # 160 x 128 px frames: quick to render, crop and run


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def small_rig(n_cameras: int = 8) -> Rig:
    return scaled_rig(studio_rig(n_cameras), DOWNSCALE)


def write_rig(
    folder: pathlib.Path, hosts: Mapping[str, Sequence[str]], rig: Rig, pose_stream: str
) -> pathlib.Path:
    """RIG.toml + calibration.toml in ``folder``: ``hosts`` maps host -> camera names."""
    save_calibration(list(rig), folder / "calibration.toml")
    lines = ['calibration = "calibration.toml"', "", "[defaults.camera]", 'backend = "sim"', ""]
    for host in hosts:
        lines += ["[[host]]", f'name = "{host}"', 'address = "127.0.0.1"', ""]
    for host, names in hosts.items():
        for name in names:
            lines += [
                "[[camera]]",
                f'name = "{name}"',
                f'serial = "SIM-{name}"',
                f'host = "{host}"',
                "",
            ]
    first = next(iter(hosts))
    control, telemetry = free_tcp_port(), free_tcp_port()
    lines += [
        "[trigger]", 'device = "sim"', f'host = "{first}"', "",
        "[storage]", f'volume = "{folder / "ring"}"', 'encoding = "raw"', "",
        "[endpoints]", f'control = "tcp://127.0.0.1:{control}"',
        f'telemetry = "tcp://127.0.0.1:{telemetry}"', f'pose_stream = "{pose_stream}"', "",
    ]  # fmt: skip
    path = folder / "RIG.toml"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def write_model(folder: pathlib.Path, size: int = 32, **kwargs) -> pathlib.Path:
    path = folder / "model.onnx"
    path.write_bytes(bright_spot_model(size, **kwargs))
    return path
