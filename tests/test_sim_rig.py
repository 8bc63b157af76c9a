"""``oms sim rig``: a simulated studio's rig and calibration, and the rig keys it needs."""

from __future__ import annotations

import contextlib
import pathlib
import subprocess
import sys
from collections.abc import Iterator

import pytest

from acquisition.rig_model import CameraBackendKind, SimSource, TriggerDevice
from acquisition.rigfile import ConfigError, load_rig_file
from acquisition.studio.sim_rig import camera_blocks, write_sim_rig
from global_server.cli import main
from inference.geometry.calibration_file import load_calibration
from trigger.factory import open_generator
from trigger.protocol import TriggerConfig
from trigger.ttl_wire import TtlWireReceiver


def test_blocks_are_contiguous_and_even_like_the_paper_rig() -> None:
    assert [len(b) for b in camera_blocks(62, 6)] == [11, 11, 10, 10, 10, 10]
    assert [list(b) for b in camera_blocks(5, 2)] == [[0, 1, 2], [3, 4]]


def test_oms_sim_rig_writes_a_rig_that_loads_and_passes_rig_check(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "studio"
    assert main(["sim", "rig", "--cameras", "7", "--hosts", "3", "--out", str(out), "--source", "render"]) == 0
    rig = load_rig_file(out / "RIG.toml")
    assert rig.camera_names == [f"cam_{i}" for i in range(1, 8)]
    assert [c.serial for c in rig.cameras] == [f"SIM-{i:04d}" for i in range(1, 8)]
    assert [h.name for h in rig.hosts] == ["local1", "local2", "local3"]
    assert {h.address for h in rig.hosts} == {"127.0.0.1"}
    assert [len(rig.cameras_on(h.name)) for h in rig.hosts] == [3, 2, 2]
    assert {(c.backend, c.source, c.scene_seed) for c in rig.cameras} == {(CameraBackendKind.SIM, SimSource.RENDER, 0)}
    assert [rig.volume_of(h.name) for h in rig.hosts] == [out / "volume" / f"local{i}" for i in (1, 2, 3)]
    assert all(rig.volume_of(h.name).is_dir() for h in rig.hosts)
    assert (rig.trigger.device, rig.trigger.host, rig.trigger.wire) == (TriggerDevice.SIM, "local1", f"ipc://{out}/ttl-wire")
    ports = [int(e.rsplit(":", 1)[1]) for e in (rig.endpoints.control, rig.endpoints.telemetry, rig.endpoints.pose_stream)]
    assert len(set(ports)) == 3
    assert [c.name for c in load_calibration(rig.calibration)] == rig.camera_names
    capsys.readouterr()
    assert main(["rig", "check", str(out / "RIG.toml")]) == 0
    assert "calibration: " in capsys.readouterr().out


def test_an_existing_rig_is_kept_unless_forced(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "rig", "--cameras", "2", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert main(["sim", "rig", "--cameras", "2", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"oms sim: error: {tmp_path}/RIG.toml and {tmp_path}/calibration.toml already exist; pass --force to overwrite"
    )
    assert main(["sim", "rig", "--cameras", "3", "--out", str(tmp_path), "--force"]) == 0
    assert len(load_rig_file(tmp_path / "RIG.toml").cameras) == 3


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--cameras", "1"], "--cameras must be an integer within 2..512, got 1"),
        (["--cameras", str(10**18)], f"--cameras must be an integer within 2..512, got {10**18}"),
        (["--cameras", "x"], "--cameras must be an integer within 2..512, got 'x'"),
        (["--cameras", "3", "--hosts", "0"], "--hosts must be an integer >= 1, got 0"),
        (["--cameras", "3", "--hosts", "4"], "--hosts must be at most --cameras (3), got 4"),
        (["--cameras", "3", "--seed", "-1"], "--seed must be an integer >= 0, got -1"),
    ],
)
def test_bad_arguments_are_named(
    argv: list[str], message: str, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", "rig", "--out", str(tmp_path), *argv]) == 2
    assert capsys.readouterr().err.strip() == f"oms sim: error: {message}"


def _rig_text(tmp_path: pathlib.Path) -> str:
    write_sim_rig(tmp_path, 2, 1)
    return (tmp_path / "RIG.toml").read_text()


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('serial = "SIM-0001"', 'serial = "SIM-0001"\nbackend = "aravis"\nscene_seed = 3', r"camera\[0\] 'cam_1': key 'scene_seed' applies to backend 'sim' only, this camera uses 'aravis'$"),
        ('source = "pattern"', 'source = "video"', r"\[defaults.camera\]: key 'source' must be one of 'pattern', 'render'"),
        ('address = "127.0.0.1"\nvolume = "/', 'address = "127.0.0.1"\nvolume = "relative/', r"host\[0\] 'local1': key 'volume' must be an absolute path"),
        ("wire = \"ipc://", "wire = \"udp://", r"\[trigger\]: key 'wire' must be a ZeroMQ address"),
    ],
)
def test_the_new_rig_keys_are_checked(tmp_path: pathlib.Path, old: str, new: str, message: str) -> None:
    text = _rig_text(tmp_path)
    assert old in text
    (tmp_path / "RIG.toml").write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError, match=message):
        load_rig_file(tmp_path / "RIG.toml")


def test_a_non_sim_camera_has_no_sim_settings(tmp_path: pathlib.Path) -> None:
    text = _rig_text(tmp_path).replace('serial = "SIM-0002"', 'serial = "SIM-0002"\nbackend = "aravis"')
    (tmp_path / "RIG.toml").write_text(text)
    rig = load_rig_file(tmp_path / "RIG.toml")
    assert (rig.cameras[1].source, rig.cameras[1].scene_seed) == (None, None)
    assert rig.cameras[0].source is SimSource.PATTERN


@contextlib.contextmanager
def emulator_for(rig_path: pathlib.Path) -> Iterator[None]:
    """What the rig's header says to run: the emulator, linked at the rig's port, on its wire."""
    rig = load_rig_file(rig_path)
    child = subprocess.Popen(
        [sys.executable, "-m", "global_server.cli", "trigger", "emulate", "--device", rig.trigger.device.value,
         "--link", rig.trigger.port, "--wire", rig.trigger.wire],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert child.stdout is not None
        port = child.stdout.readline().strip()
        assert port.startswith("/dev/pts/"), child.stderr.read() if child.stderr else port
        yield
    finally:
        child.terminate()
        assert child.wait(timeout=10) == 0
        for stream in (child.stdout, child.stderr):
            if stream is not None:
                stream.close()
    assert not pathlib.Path(rig.trigger.port).exists()  # the link goes with the emulator


@pytest.mark.system
def test_the_rigs_serial_trigger_drives_shutters_on_the_rigs_wire(tmp_path: pathlib.Path) -> None:
    files = write_sim_rig(tmp_path, 4, 2, trigger=TriggerDevice.TRIGGERBOX)
    trigger = files.rig.trigger
    with emulator_for(files.rig_path), TtlWireReceiver(trigger.wire) as camera_line:
        assert camera_line.wait_connected(10.0)
        generator = open_generator(trigger.device.value, trigger.port)
        try:
            generator.configure(TriggerConfig(rate_hz=100.0))
            generator.arm()
            generator.start(10)
            assert camera_line.wait_for_pulses(10, 10.0)
        finally:
            generator.close()
    stats = camera_line.stats()
    assert (stats.received, stats.missed, stats.last_index) == (10, 0, 9)
