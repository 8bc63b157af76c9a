"""The rig file loader: typed values, defaults, the example rig and every rejected input."""

from __future__ import annotations

import pathlib
import re

import numpy as np
import pytest

from acquisition.cameras.protocol import PixelFormat, TriggerActivation, TriggerMode, TriggerSource
from acquisition.config_schema import ConfigError
from acquisition.rigfile import (
    CameraBackendKind,
    Encoding,
    StorageMode,
    TriggerDevice,
    backend_counts,
    load_rig_file,
    resolve_cti,
)
from inference.geometry import studio_rig
from inference.geometry.calibration_file import load_calibration

REPO = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE_RIG = REPO / "deploy" / "rigs" / "paper-62cam-6host.toml"
EXAMPLE_CALIBRATION = REPO / "deploy" / "rigs" / "paper-62cam.calibration.toml"

HEADER = """\
[[host]]
name = "local1"
address = "10.0.1.1"

[[host]]
name = "local2"
address = "local2.studio"

[trigger]
device = "triggerbox"
host = "local2"
port = "/dev/ttyACM0"
{trigger}
[storage]
volume = "/srv/oms/ring"
{storage}
[endpoints]
control = "tcp://10.0.0.1:5550"
telemetry = "tcp://10.0.0.1:5551"
pose_stream = "ipc:///run/oms/poses"
{endpoints}
[defaults.camera]
backend = "aravis"
exposure_us = 4000.0
{defaults}
"""

CAMERAS = """\
[[camera]]
name = "cam_1"
serial = "1001"
host = "local1"
{cam_1}
[[camera]]
name = "cam_2"
serial = "1002"
host = "local1"
backend = "harvesters"
cti = "/opt/gentl/producer.cti"
{cam_2}
[[camera]]
name = "cam_3"
serial = "1003"
host = "local2"
backend = "sim"
{cam_3}
[[camera]]
name = "cam_4"
serial = "1004"
host = "local2"
{cam_4}
"""


def _rig_text(**parts: str) -> str:
    keys = ("trigger", "storage", "endpoints", "defaults", "cam_1", "cam_2", "cam_3", "cam_4")
    fill = {k: parts.get(k, "") for k in keys}
    return HEADER.format(**fill) + "\n" + CAMERAS.format(**fill)


def _write(tmp_path: pathlib.Path, text: str) -> pathlib.Path:
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def _expect_error(tmp_path: pathlib.Path, message: str, text: str | None = None, **parts: str) -> None:
    path = _write(tmp_path, text if text is not None else _rig_text(**parts))
    with pytest.raises(ConfigError, match=f"^{re.escape(f'{path}: {message}')}$"):
        load_rig_file(path)


def test_values_defaults_and_inheritance(tmp_path: pathlib.Path) -> None:
    rig = load_rig_file(_write(tmp_path, _rig_text(
        cam_4='pixel_format = "BayerRG8"\ngain_db = 3\naddress = "192.168.1.14"\nexposure_us = 2500\n',
        defaults='cti = "/opt/default.cti"\npacket_size = 9000\n',
    )))
    assert rig.camera_names == ["cam_1", "cam_2", "cam_3", "cam_4"]
    cam1, cam2, cam3, cam4 = rig.cameras
    assert cam1.backend is CameraBackendKind.ARAVIS and cam1.settings.exposure_us == 4000.0
    assert cam1.address is None and cam1.cti is None  # a harvesters default skips aravis cameras
    assert cam2.backend is CameraBackendKind.HARVESTERS and cam2.cti == pathlib.Path("/opt/gentl/producer.cti")
    assert cam3.backend is CameraBackendKind.SIM
    assert cam4.address == "192.168.1.14"
    s = cam4.settings
    assert (s.pixel_format, s.gain_db, s.exposure_us, s.packet_size) == (PixelFormat.BAYER_RG8, 3.0, 2500.0, 9000)
    assert isinstance(s.gain_db, float)
    assert (s.width, s.height, s.trigger_mode, s.trigger_source, s.trigger_activation) == (
        1280, 1024, TriggerMode.ON, TriggerSource.LINE0, TriggerActivation.RISING_EDGE,
    )
    assert [c.name for c in rig.cameras_on("local2")] == ["cam_3", "cam_4"]
    assert backend_counts(rig) == {CameraBackendKind.ARAVIS: 2, CameraBackendKind.HARVESTERS: 1, CameraBackendKind.SIM: 1}
    assert rig.trigger.device is TriggerDevice.TRIGGERBOX and rig.trigger.host == "local2"
    assert rig.trigger.config.rate_hz == 30.0 and rig.trigger.config.duty_cycle == 0.5
    assert rig.storage.mode is StorageMode.RECORD and rig.storage.encoding is Encoding.JPEG
    assert rig.storage.jpeg_quality == 90 and rig.storage.volume == pathlib.Path("/srv/oms/ring")
    assert rig.endpoints.pose_stream == "ipc:///run/oms/poses"
    assert rig.calibration is None
    assert rig.camera("cam_3") is cam3


def test_calibration_path_is_relative_to_the_rig_file(tmp_path: pathlib.Path) -> None:
    path = _write(tmp_path, 'calibration = "cal/studio.toml"\n' + _rig_text())
    assert load_rig_file(path).calibration == tmp_path / "cal" / "studio.toml"


def test_resolve_cti_from_the_environment(tmp_path: pathlib.Path) -> None:
    rig = load_rig_file(_write(tmp_path, _rig_text(cam_1='backend = "harvesters"\n')))
    (tmp_path / "gentl").mkdir()
    (tmp_path / "gentl" / "b.cti").write_bytes(b"")
    (tmp_path / "gentl" / "a.cti").write_bytes(b"")
    env = {"GENICAM_GENTL64_PATH": f"{tmp_path / 'empty'}:{tmp_path / 'gentl'}"}
    assert resolve_cti(rig.cameras[0], env) == tmp_path / "gentl" / "a.cti"
    assert resolve_cti(rig.cameras[1], env) == pathlib.Path("/opt/gentl/producer.cti")
    with pytest.raises(ConfigError, match=r"^camera 'cam_1': no 'cti' in the rig file and no \.cti file on GENICAM_GENTL64_PATH=''$"):
        resolve_cti(rig.cameras[0], {})


def test_example_rig_loads_and_matches_its_calibration() -> None:
    rig = load_rig_file(EXAMPLE_RIG)
    assert len(rig.cameras) == 62 and len(rig.hosts) == 6
    per_host = [len(rig.cameras_on(h.name)) for h in rig.hosts]
    assert sum(per_host) == 62 and all(10 <= n <= 11 for n in per_host)
    assert rig.trigger.host in {h.name for h in rig.hosts}
    assert rig.calibration == EXAMPLE_CALIBRATION
    calibration = load_calibration(EXAMPLE_CALIBRATION)
    assert [c.name for c in calibration] == rig.camera_names
    rig.check_calibration_names([c.name for c in calibration], "the example calibration")
    # the calibration is what studio_rig(62) writes (regenerate with
    # `python -c "from inference.geometry import studio_rig; studio_rig(62).save('deploy/rigs/paper-62cam.calibration.toml')"`)
    np.testing.assert_allclose(np.stack([c.extrinsics for c in calibration]), studio_rig(62).extrinsics, atol=1e-12)


def test_calibration_name_mismatch(tmp_path: pathlib.Path) -> None:
    rig = load_rig_file(_write(tmp_path, _rig_text()))
    many = [f"x{i}" for i in range(8)]
    with pytest.raises(ConfigError, match=(
        f"^{re.escape(str(rig.path))}: camera names differ from cal.toml: not in the calibration: 'cam_4'; "
        r"not in the rig: 'x0', 'x1', 'x2', 'x3', 'x4', 'x5', \.\.\. \(8 in all\)$"
    )):
        rig.check_calibration_names(["cam_3", "cam_1", "cam_2", *many], "cal.toml")
    rig.check_calibration_names(["cam_4", "cam_3", "cam_2", "cam_1"], "cal.toml")  # order is free


@pytest.mark.parametrize(
    ("parts", "message"),
    [
        ({"cam_4": "exposure = 100.0\n"}, "camera[3] 'cam_4': unknown key 'exposure' (did you mean 'exposure_us'?)"),
        ({"cam_1": "colour = 1\n"}, "camera[0] 'cam_1': unknown key 'colour' (expected one of name, serial, host, backend, width, height, offset_x, offset_y, pixel_format, exposure_us, gain_db, frame_rate_hz, trigger_mode, trigger_source, trigger_activation, n_buffers, packet_size, inter_packet_delay, cti, address, source, scene_seed, scene_frames)"),
        ({"cam_2": 'width = "1280"\n'}, "camera[1] 'cam_2': key 'width' must be an integer, got the string '1280'"),
        ({"cam_2": "width = 1280.0\n"}, "camera[1] 'cam_2': key 'width' must be an integer, got the number 1280.0"),
        ({"cam_2": "gain_db = true\n"}, "camera[1] 'cam_2': key 'gain_db' must be a number, got the boolean true"),
        ({"cam_2": "exposure_us = -5.0\n"}, "camera[1] 'cam_2': camera setting exposure_us must be > 0, got -5.0"),
        ({"cam_3": 'pixel_format = "mono8"\n'}, "camera[2] 'cam_3': key 'pixel_format' must be one of 'Mono8', 'BayerRG8', 'RGB8', 'Mono12p', 'BayerRG12p', got the string 'mono8' (did you mean 'Mono8'?)"),
        ({"cam_3": 'trigger_source = "Line3"\n'}, "camera[2] 'cam_3': key 'trigger_source' must be one of 'Line0', 'Line1', 'Software', got the string 'Line3' (did you mean 'Line1'?)"),
        ({"cam_4": 'backend = "spinnaker"\n'}, "camera[3] 'cam_4': key 'backend' must be one of 'harvesters', 'aravis', 'sim', got the string 'spinnaker'"),
        ({"cam_3": 'cti = "/x.cti"\n'}, "camera[2] 'cam_3': key 'cti' applies to backend 'harvesters' only, this camera uses 'sim'"),
        ({"cam_2": 'address = "10.0.0.9"\n'}, "camera[1] 'cam_2': key 'address' applies to backend 'aravis' only, this camera uses 'harvesters'"),
        ({"cam_1": 'address = "10.0.0"\n'}, "camera[0] 'cam_1': key 'address' must be an IP address, got the string '10.0.0'"),
        ({"cam_4": "packet_size = 100\n"}, "camera[3] 'cam_4': camera setting packet_size must be within 576..16384 bytes, got 100"),
        ({"trigger": "rate_hz = 0\n"}, "[trigger]: trigger rate_hz must be > 0, got 0.0"),
        ({"trigger": "duty_cycle = 1.5\n"}, "[trigger]: trigger duty_cycle must be within (0, 1), got 1.5"),
        ({"trigger": 'rate = 30\n'}, "[trigger]: unknown key 'rate' (did you mean 'rate_hz'?)"),
        ({"storage": 'mode = "loop"\n'}, "[storage]: key 'mode' must be one of 'record', 'ring', got the string 'loop'"),
        ({"storage": 'encoding = "raw"\njpeg_quality = 80\n'}, "[storage]: key 'jpeg_quality' applies to encoding 'jpeg' only, this rig stores 'raw'"),
        ({"storage": "jpeg_quality = 101\n"}, "[storage]: key 'jpeg_quality' must be <= 100, got 101"),
        ({"storage": "jpeg_quality = 0\n"}, "[storage]: key 'jpeg_quality' must be >= 1, got 0"),
        ({"endpoints": 'extra = "tcp://a:1"\n'}, "[endpoints]: unknown key 'extra' (expected one of control, telemetry, pose_stream)"),
        ({"defaults": "exposure = 1.0\n"}, "[defaults.camera]: unknown key 'exposure' (did you mean 'exposure_us'?)"),
        ({"defaults": 'serial = "1"\n'}, "[defaults.camera]: key 'serial' cannot have a default (it is unique to each camera)"),
        ({"defaults": "n_buffers = 1\n"}, "[defaults.camera]: camera setting n_buffers must be an integer >= 2, got 1"),
        ({"defaults": "n_buffers = 1.5\n"}, "[defaults.camera]: key 'n_buffers' must be an integer, got the number 1.5"),
    ],
)
def test_bad_values_name_the_file_the_table_and_the_key(tmp_path: pathlib.Path, parts: dict[str, str], message: str) -> None:
    _expect_error(tmp_path, message, **parts)


def _replace(old: str, new: str) -> str:
    text = _rig_text()
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (_replace('serial = "1003"', 'serial = "1001"'), "camera[2] 'cam_3': serial '1001' is already used by camera[0] 'cam_1'"),
        (_replace('name = "cam_4"', 'name = "cam_2"'), "camera[3] 'cam_2': name 'cam_2' is already used by camera[1] 'cam_2'"),
        (_replace('serial = "1002"', "serial = 1002"), "camera[1] 'cam_2': key 'serial' must be a non-empty string, got the number 1002 (write it in quotes)"),
        (_replace('name = "cam_3"\n', ""), "camera[2]: missing key 'name'"),
        (_replace('name = "cam_3"', 'name = ""'), "camera[2]: key 'name' must be a non-empty string, got the string ''"),
        (_replace('host = "local2"\nbackend = "sim"', 'host = "local9"\nbackend = "sim"'), "camera[2] 'cam_3': host 'local9' is not declared in a [[host]] table (hosts: 'local1', 'local2')"),
        (_replace('backend = "aravis"\n', ""), "camera[0] 'cam_1': missing key 'backend' (set it here or in [defaults.camera])"),
        (_replace('name = "local2"', 'name = "local1"'), "host[1] 'local1': host name 'local1' appears twice"),
        (_replace('address = "local2.studio"', 'address = "local 2"'), "host[1] 'local2': key 'address' must be an IP address or host name, got the string 'local 2'"),
        (_replace('host = "local2"\nport', 'host = "gpu1"\nport'), "[trigger]: host 'gpu1' is not declared in a [[host]] table (hosts: 'local1', 'local2')"),
        (_replace('port = "/dev/ttyACM0"\n', ""), "[trigger]: missing key 'port' (required for device 'triggerbox')"),
        (_replace('volume = "/srv/oms/ring"', 'volume = "ring"'), "[storage]: key 'volume' must be an absolute path (it names a folder on every host), got the string 'ring'"),
        (_replace('control = "tcp://10.0.0.1:5550"', 'control = "10.0.0.1:5550"'), "[endpoints]: key 'control' must be a ZeroMQ address such as 'tcp://10.0.0.1:5550' or 'ipc:///run/oms/control', got the string '10.0.0.1:5550'"),
        (_replace('telemetry = "tcp://10.0.0.1:5551"', 'telemetry = "tcp://10.0.0.1:70000"'), "[endpoints]: key 'telemetry' must be a ZeroMQ address such as 'tcp://10.0.0.1:5550' or 'ipc:///run/oms/control', got the string 'tcp://10.0.0.1:70000'"),
        (_replace('telemetry = "tcp://10.0.0.1:5551"\n', ""), "[endpoints]: missing key 'telemetry'"),
        # "$" alone accepted a trailing newline; the whole string must match.
        (_replace('control = "tcp://10.0.0.1:5550"', 'control = "tcp://10.0.0.1:5550\\n"'), "[endpoints]: key 'control' must be a ZeroMQ address such as 'tcp://10.0.0.1:5550' or 'ipc:///run/oms/control', got the string 'tcp://10.0.0.1:5550\\n'"),
        (_replace('address = "local2.studio"', 'address = "local2.studio\\n"'), "host[1] 'local2': key 'address' must be an IP address or host name, got the string 'local2.studio\\n'"),
        (_replace('telemetry = "tcp://10.0.0.1:5551"', 'telemetry = "tcp://10.0.0.1:5550"'), "[endpoints]: key 'telemetry': address 'tcp://10.0.0.1:5550' is already used by 'control' ('tcp://10.0.0.1:5550'); every endpoint needs its own"),
        (_replace('telemetry = "tcp://10.0.0.1:5551"', 'telemetry = "tcp://*:5550"'), "[endpoints]: key 'telemetry': address 'tcp://*:5550' is already used by 'control' ('tcp://10.0.0.1:5550'); every endpoint needs its own"),
        (_replace('pose_stream = "ipc:///run/oms/poses"', 'pose_stream = "ipc:///run/oms/poses"').replace('telemetry = "tcp://10.0.0.1:5551"', 'telemetry = "ipc:///run/oms/poses"'), "[endpoints]: key 'pose_stream': address 'ipc:///run/oms/poses' is already used by 'telemetry' ('ipc:///run/oms/poses'); every endpoint needs its own"),
        ("cameras = []\n" + _rig_text(), "top level: unknown key 'cameras' (did you mean 'camera'?)"),
        ("calibration = 3\n" + _rig_text(), "top level: key 'calibration' must be a path (a non-empty string), got the number 3"),
        (_replace('[trigger]\ndevice = "triggerbox"\nhost = "local2"\nport = "/dev/ttyACM0"\n', ""), "missing [trigger]"),
        (_rig_text().split("[[camera]]")[0], "missing [[camera]]"),
        ("camera = 3\n" + _rig_text().split("[[camera]]")[0], "key 'camera' must be an array of tables ([[camera]]), got the number 3"),
        (_replace("[defaults.camera]", "[defaults.cameras]"), "[defaults]: unknown key 'cameras' (did you mean 'camera'?)"),
        (_rig_text().replace("[trigger]", "[triggers]"), "top level: unknown key 'triggers' (did you mean 'trigger'?)"),
        ("[trigger\n", "not a valid TOML file: Expected ']' at the end of a table declaration (at line 1, column 9)"),
    ],
)
def test_bad_structure(tmp_path: pathlib.Path, text: str, message: str) -> None:
    _expect_error(tmp_path, message, text=text)


def test_trigger_not_a_table(tmp_path: pathlib.Path) -> None:
    text = _rig_text().replace('[trigger]\ndevice = "triggerbox"\nhost = "local2"\nport = "/dev/ttyACM0"\n', "")
    _expect_error(tmp_path, "[trigger]: must be a table, got the number 5", text="trigger = 5\n" + text)


def test_sim_trigger_needs_no_port(tmp_path: pathlib.Path) -> None:
    text = _replace('device = "triggerbox"', 'device = "sim"').replace('port = "/dev/ttyACM0"\n', "")
    rig = load_rig_file(_write(tmp_path, text))
    assert rig.trigger.device is TriggerDevice.SIM and rig.trigger.port is None


def test_same_port_on_different_hosts_is_fine(tmp_path: pathlib.Path) -> None:
    rig = load_rig_file(_write(tmp_path, _replace('telemetry = "tcp://10.0.0.1:5551"', 'telemetry = "tcp://10.0.0.2:5550"')))
    assert rig.endpoints.telemetry == "tcp://10.0.0.2:5550"


def test_deeply_nested_rig_file_is_one_error(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "rig.toml"
    path.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ConfigError, match=f"^{re.escape(str(path))}: not a valid rig file: arrays or tables nested too deeply$"):
        load_rig_file(path)


def test_a_device_is_not_read_as_a_rig_file() -> None:
    with pytest.raises(ConfigError, match=r"^/dev/zero: not a regular file \(a rig file is read from a file, not a device or pipe\)$"):
        load_rig_file("/dev/zero")


def test_missing_file(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError, match=f"^{re.escape(str(path))}: no such rig file$"):
        load_rig_file(path)


DOCS = REPO / "docs" / "rig.md"


def test_docs_document_every_key() -> None:
    from acquisition import rigfile

    text = DOCS.read_text()
    schemas = [rigfile.CAMERA_SCHEMA, rigfile.HOST_SCHEMA, rigfile.TRIGGER_SCHEMA, rigfile.STORAGE_SCHEMA, rigfile.ENDPOINTS_SCHEMA]
    keys = {key for schema in schemas for key in schema} | {"calibration"}
    undocumented = sorted(k for k in keys if f"| `{k}` |" not in text)
    assert not undocumented


def test_docs_minimal_rig_loads(tmp_path: pathlib.Path) -> None:
    blocks = re.findall(r"```toml\n(.*?)```", DOCS.read_text(), flags=re.DOTALL)
    rig = load_rig_file(_write(tmp_path, blocks[-1]))
    assert rig.camera_names == ["cam_1", "cam_2"]
    assert rig.storage.encoding is Encoding.RAW
