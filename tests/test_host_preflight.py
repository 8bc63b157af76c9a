"""Host pre-flight checks: each passes or fails with its fix named."""

from __future__ import annotations

import dataclasses

from acquisition.local_server import host_preflight as pf
from acquisition.rig_model import CameraBackendKind, Encoding
from tests.local_server_rigs import sim_rig


def gige(cameras, packet_size=9000):
    return [dataclasses.replace(c, backend=CameraBackendKind.ARAVIS,
                                settings=dataclasses.replace(c.settings, packet_size=packet_size)) for c in cameras]


def test_receive_buffer_against_two_frames(tmp_path):
    cams = gige(sim_rig(tmp_path, 2, width=1280, height=1024).cameras)
    load = pf.HostLoad.of(cams, 30.0, Encoding.RAW)
    assert load.largest_frame == 1280 * 1024 and load.raw_bytes_per_s == 2 * 1280 * 1024 * 30
    rmem = tmp_path / "rmem_max"
    rmem.write_text("212992\n")
    check = pf.receive_buffer_check(load, cams, rmem)
    assert not check.passed and "sysctl -p deploy/sysctl/60-oms-camera-network.conf" in check.fix
    assert check.detail == "net.core.rmem_max = 212992 bytes; two 1310720-byte frames need 2621440"
    rmem.write_text("67108864\n")
    assert pf.receive_buffer_check(load, cams, rmem).passed
    assert pf.receive_buffer_check(load, sim_rig(tmp_path, 1).cameras, rmem).detail.startswith("no network cameras")


def test_mtu_for_jumbo_packets(tmp_path):
    cams = gige(sim_rig(tmp_path, 1).cameras)
    bad = pf.mtu_check(cams, {"eth1": 1500})
    assert not bad.passed and "mtu 9000" in bad.fix and "packet_size in the rig file to 1500" in bad.fix
    assert pf.mtu_check(cams, {"eth1": 1500, "eth2": 9000}).passed


def test_free_space_and_bandwidth(tmp_path):
    cams = sim_rig(tmp_path, 2, width=1280, height=1024).cameras
    load = pf.HostLoad.of(cams, 30.0, Encoding.RAW)
    assert pf.bandwidth_check(load, 1e9).passed
    slow = pf.bandwidth_check(load, 50e6)
    assert not slow.passed and slow.detail.startswith("wrote 50 MB/s; the stream needs 78.6 MB/s")
    assert pf.free_space_check(tmp_path, load, 1.0, 1e9).passed
    years = pf.free_space_check(tmp_path, load, 3.0e8, 1e9)
    assert not years.passed and "or plan at most" in years.fix
    assert pf.write_probe(tmp_path / "vol", 2 << 20) > 0 and not list((tmp_path / "vol").iterdir())


def test_clock_sync_from_chrony_timesyncd_or_unknown():
    chrony = "Reference ID    : 0A000001\nLeap status     : Normal\nSystem time     : 0.000012 seconds fast of NTP time\n"
    state = pf.clock_sync_state(lambda argv: chrony if argv[0] == "chronyc" else None)
    assert state == "synchronised (chrony: leap status Normal, 0.000012 seconds fast of NTP time)"
    assert pf.clock_check(state).passed
    unsynced = pf.clock_sync_state(lambda argv: chrony.replace("Normal", "Not synchronised") if argv[0] == "chronyc" else None)
    assert not pf.clock_check(unsynced).passed and "chronyc tracking" in pf.clock_check(unsynced).fix
    timesyncd = pf.clock_sync_state(lambda argv: "no\n" if argv[0] == "timedatectl" else None)
    assert timesyncd == "unsynchronised (systemd-timesyncd)"
    unknown = pf.clock_sync_state(lambda argv: None)
    assert unknown.startswith("unknown") and pf.clock_check(unknown).passed
