"""Session manifests: JSON round trip, strict reading, index-file digests, and the merged report."""

from __future__ import annotations

import json

import pytest

from acquisition.cameras.protocol import CameraSettings
from acquisition.local_server import Gap, GapKind
from acquisition.manifest import (
    MANIFEST_FILE,
    CameraManifest,
    HostManifest,
    ManifestError,
    SessionMetadata,
    TriggerRecord,
    file_digest,
    read_manifest,
    settings_dict,
    software_versions,
    verify_index_files,
)
from global_server.session_report import merge_manifests
from global_server.session_state import SessionState


def camera(name: str, received: int, gaps=(), index_files=()) -> CameraManifest:
    return CameraManifest(
        name, f"SN-{name}", "sim", settings_dict(CameraSettings()), 1000, received,
        frames_duplicate=2, gaps=tuple(gaps), index_files=tuple(index_files),
    )  # fmt: skip


def host(
    name: str, cameras, *, state: str = "finalized", session: str = "s1", folder: str | None = None
) -> HostManifest:
    return HostManifest(
        session=session, host=name, folder=folder or f"/srv/oms/ring/{session}", state=state,
        started_utc="2026-12-15T13:00:00Z", stopped_utc="2026-12-15T17:00:00Z",
        metadata=SessionMetadata("monkey-7", "A. Person", "free-roam v2", "first session"),
        rig=None, calibration=None, software=software_versions(),
        trigger=TriggerRecord("triggerbox", 30.0, 1000, True), cameras=tuple(cameras),
    )  # fmt: skip


def test_manifest_round_trips_through_its_json_file_and_verifies_index_files(tmp_path):
    index = tmp_path / "cam_1" / "index.npy"
    index.parent.mkdir()
    index.write_bytes(b"\x93NUMPY fake index")
    gaps = [
        Gap(
            "cam_1",
            GapKind.MISSED_PULSE,
            10,
            11,
            0,
            2,
            before_index=9,
            after_index=12,
            basis="timestamp",
        )
    ]
    m = host(
        "local1", [camera("cam_1", 998, gaps, [file_digest(index, tmp_path)])], folder=str(tmp_path)
    )
    path = m.write(tmp_path)
    assert path.name == MANIFEST_FILE
    back = read_manifest(tmp_path)
    assert back == m
    data = json.loads(path.read_text())
    assert (data["format"], data["version"]) == ("oms-session-manifest", 1)
    assert data["cameras"][0]["gaps"][0]["kind"] == "missed_pulse"
    assert data["cameras"][0]["settings"]["pixel_format"] == "Mono8"
    assert verify_index_files(back, tmp_path) == []
    index.write_bytes(b"changed")
    (problem,) = verify_index_files(back, tmp_path)
    assert problem.startswith("camera 'cam_1': index file cam_1/index.npy has sha256 ")


def test_reader_tolerates_unknown_fields_and_names_every_bad_one(tmp_path):
    good = host("local1", [camera("cam_1", 990)]).to_dict()
    good["future"] = {"x": 1}
    good["cameras"][0]["future"] = 3
    assert HostManifest.from_dict(good).cameras[0].frames_received == 990

    def bad(change, message):
        data = json.loads(json.dumps(good))
        change(data)
        with pytest.raises(ManifestError, match=message):
            HostManifest.from_dict(data, "m.json")

    bad(lambda d: d["cameras"][0].update(frames_received="990"),
        r"^m.json: cameras\[0\].frames_received must be an integer >= 0, got '990'$")  # fmt: skip
    bad(lambda d: d["cameras"][0].update(frames_expected=-1),
        r"^m.json: cameras\[0\].frames_expected must be an integer >= 0, got -1$")  # fmt: skip
    bad(lambda d: d.pop("host"), r"^m.json: missing field host$")
    bad(
        lambda d: d.update(version=2),
        r"^m.json: manifest version 2 is newer than this reader's 1: upgrade the appliance$",
    )
    bad(
        lambda d: d.update(format="nwb"),
        r"^m.json: format must be 'oms-session-manifest', got 'nwb'$",
    )
    bad(lambda d: d["cameras"][0]["gaps"].append({"camera": "cam_1", "kind": "lost", "first_index": 1, "last_index": 1,
                                                 "frames_lost": 1, "pulses_missed": 0}),
        r"^m.json: cameras\[0\].gaps\[0\]: gap kind must be one of .*, got 'lost'$")  # fmt: skip
    bad(lambda d: d["cameras"][0]["index_files"].append({"path": "i.npy", "sha256": "abc"}),
        r"^m.json: cameras\[0\].index_files\[0\].sha256 must be 64 lowercase hex digits, got 'abc'$")  # fmt: skip
    bad(
        lambda d: d["trigger"].update(rate_hz=0),
        r"^m.json: trigger.rate_hz must be a number > 0, got 0$",
    )
    with pytest.raises(ManifestError, match=r"session-manifest.json: no such manifest$"):
        read_manifest(tmp_path)
    (tmp_path / MANIFEST_FILE).write_text("{")
    with pytest.raises(ManifestError, match=r"session-manifest.json: not valid JSON: "):
        read_manifest(tmp_path)


def test_merge_of_host_manifests_gives_the_session_report():
    g = Gap("cam_2", GapKind.TRANSPORT_LOSS, 5, 7, 3, 0)
    m1 = host("local1", [camera("cam_1", 1000), camera("cam_2", 997, [g])], folder="/srv/a/s1")
    m2 = host(
        "local2",
        [camera("cam_3", 990, [Gap("cam_3", GapKind.DISCONNECTED, 100, 109, 0, 0)])],
        folder="/srv/b/s1",
    )
    report = merge_manifests([m1, m2])
    d = report.to_dict()
    assert (d["frames_expected"], d["frames_received"], d["gaps"], d["gap_indices"]) == (
        3000,
        2987,
        2,
        13,
    )
    assert d["cameras"]["cam_2"]["expected"] == 1000 and d["cameras"]["cam_2"]["received"] == 997
    assert (
        d["cameras"]["cam_2"]["gaps"] == 1
        and d["cameras"]["cam_3"]["gaps_by_kind"]["disconnected"] == 10
    )
    assert d["folders"] == {"local1": "/srv/a/s1", "local2": "/srv/b/s1"}
    assert d["state"] == "finalized" and d["metadata"]["subject"] == "monkey-7"
    json.dumps(d)  # plain JSON
    draining = merge_manifests([m1, host("local2", [camera("cam_3", 10)], state="draining")])
    assert draining.state is SessionState.DRAINING
    failed = merge_manifests([m1, host("local2", [camera("cam_3", 10)], state="failed")])
    assert failed.state is SessionState.FAILED
    assert merge_manifests([m1], state="recording").state is SessionState.RECORDING


def test_merge_refuses_inconsistent_manifests():
    m1 = host("local1", [camera("cam_1", 1000)])
    with pytest.raises(
        ManifestError,
        match=r"^manifests of different sessions: 's1' \(host 'local1'\) and 's2' \(host 'local2'\)$",
    ):
        merge_manifests([m1, host("local2", [], session="s2")])
    with pytest.raises(
        ManifestError,
        match=r"^camera 'cam_1' appears in the manifests of hosts 'local1' and 'local2'$",
    ):
        merge_manifests([m1, host("local2", [camera("cam_1", 3)])])
    with pytest.raises(ManifestError, match=r"^two manifests of host 'local1' for session 's1'$"):
        merge_manifests([m1, m1])
    with pytest.raises(ValueError, match=r"^unknown session state 'done' \(expected one of"):
        merge_manifests([host("local1", [], state="done")])
    with pytest.raises(ManifestError, match=r"^no manifests to merge$"):
        merge_manifests([])
