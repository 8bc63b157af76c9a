"""The global server's folder of each session, ``state_dir/NAME/``: its files, read back.

- ``state.json``: the session's state and the reason of its last transition.
- ``report.json``: the hosts' manifests merged
  (:func:`~global_server.session_report.merge_manifests`) with what only the controller
  knows: the ``down`` gaps of a host that was away, each host's own gap records, the
  pulses emitted, the problems of the stop, sync health's summary and the frame-interval
  series. The hosts' manifests are kept beside it under ``hosts/HOST/``;
  :func:`host_manifests` gathers them at stop (each host's reply, else its volume where
  this server sees it).

The controller calls these with its session record; ``oms session`` reads them back
through the controller (``sessions_list``, ``session_report_request``).
"""

from __future__ import annotations

import json
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

from acquisition.manifest import MANIFEST_FILE, HostManifest, ManifestError, read_manifest
from acquisition.rig_model import RigFile
from global_server.protocol import messages as m
from global_server.protocol.control import CommandFailed
from global_server.session_record import INTERVAL_BIN_S, SESSION_NAME, SessionRecord
from global_server.session_report import merge_manifests
from global_server.session_state import SessionState
from inference.geometry.atomic_write import write_text_atomic

REPORT_FILE = "report.json"


def write_state(state_dir: pathlib.Path, session: SessionRecord) -> None:
    folder = state_dir / session.machine.name
    folder.mkdir(parents=True, exist_ok=True)
    snap = session.machine.snapshot()
    _write_json(
        folder / "state.json",
        {"session": snap.name, "state": snap.state.value, "reason": snap.reason},
    )


def host_manifests(
    rig: RigFile, name: str, replies: Mapping[str, m.Message | CommandFailed]
) -> tuple[list[HostManifest], list[str]]:
    """The manifests of the hosts' ``session_report`` replies, or from their volumes; and
    the problems of the hosts that gave none."""
    manifests = []
    problems = []
    for host, reply in replies.items():
        try:
            if isinstance(reply, m.SessionReport) and reply.manifest:
                manifests.append(HostManifest.from_dict(dict(reply.manifest), f"{host}'s manifest"))
                continue
            path = rig.volume_of(host) / name / host / MANIFEST_FILE
            if (
                path.is_file()
            ):  # a host that does not send it: its volume, where this server sees it
                manifests.append(read_manifest(path))
            else:
                problems.append(f"{host}: no manifest ({reply}; and none at {path})")
        except (ManifestError, OSError) as exc:
            problems.append(f"{host}: {exc}")
    return manifests, problems


def write_report(
    state_dir: pathlib.Path,
    session: SessionRecord,
    manifests: Sequence[HostManifest],
    emitted: int | None,
    problems: Sequence[str],
    state: SessionState,
) -> dict[str, Any]:
    folder = state_dir / session.machine.name
    for manifest in manifests:
        manifest.write(_mkdir(folder / "hosts" / manifest.host))
    if manifests:
        report = merge_manifests(manifests, state=state).to_dict()
    else:
        report = {"session": session.machine.name, "state": state.value, "frames_expected": 0,
                  "frames_received": 0, "gaps": 0, "gap_indices": 0, "cameras": {}, "folders": {}}  # fmt: skip
    for gap in session.down_gaps:  # the controller's own records: a host that was down
        cam = report["cameras"].get(gap.camera)
        length = gap.last_index - gap.first_index + 1
        if cam is not None:
            cam["gaps"] += 1
            cam["gap_indices"] += length
            cam.setdefault("gaps_by_kind", {})["down"] = (
                cam.get("gaps_by_kind", {}).get("down", 0) + length
            )
        report["gaps"] += 1
        report["gap_indices"] += length
    report["down_gaps"] = [
        {
            "camera": g.camera,
            "kind": g.kind,
            "first_index": g.first_index,
            "last_index": g.last_index,
            "reason": g.reason,
        }
        for g in session.down_gaps
    ]
    report["host_gaps"] = {
        mf.host: [{"camera": c.name, **g.to_dict()} for c in mf.cameras for g in c.gaps]
        for mf in manifests
    }
    report["pulses_emitted"] = emitted
    report["rate_hz"] = session.rate_hz
    report["problems"] = list(problems)
    report["rebuilt"] = session.rebuilt
    report["sync"] = sync_summary(session)
    report["intervals"] = {
        "bin_s": INTERVAL_BIN_S,
        "max_interval_ms": {
            cam: [[b, round(v, 3)] for b, v in sorted(s.items())]
            for cam, s in session.intervals.items()
        },
    }
    _write_json(folder / REPORT_FILE, report)
    return report


def sync_summary(session: SessionRecord) -> dict[str, Any]:
    if session.health is None:
        return {}
    snap = session.health.snapshot()
    # over the whole session: at stop every index has retired from the live window
    spread = snap.session_spread
    return {
        "spread_indices": spread.indices,
        "spread_p50_ms": None if spread.p50_ns is None else spread.p50_ns / 1e6,
        "spread_p99_ms": None if spread.p99_ns is None else spread.p99_ns / 1e6,
        "spread_max_ms": None if spread.max_ns is None else spread.max_ns / 1e6,
        "alarms": dict(snap.alarms),
        "cameras": {
            c.name: {
                "frames": c.frames,
                "late": c.late,
                "missing": c.missing,
                "unexplained": c.unexplained,
                "lag_ms": c.lag_ms,
                "drift_ppm": c.drift_ppm,
                "stalled": c.stalled,
            }
            for c in snap.cameras
        },
    }


def sessions(state_dir: pathlib.Path) -> tuple[str, ...]:
    """Every session ``state_dir`` has a folder of, oldest first."""
    folders = [p for p in state_dir.iterdir() if p.is_dir() and (p / "state.json").exists()]
    return tuple(p.name for p in sorted(folders, key=lambda p: p.stat().st_mtime))


def read_report(state_dir: pathlib.Path, name: str) -> dict[str, Any]:
    """The merged report of a finished session (``report.json``)."""
    path = state_dir / name / REPORT_FILE
    if not SESSION_NAME.match(name) or not path.is_file():
        known = ", ".join(sessions(state_dir)) or "none"
        raise CommandFailed(
            m.ErrorCode.FAILED, f"no report of session {name!r} (sessions with one: {known})"
        )
    return json.loads(path.read_text(encoding="utf-8"))


def report_message(state_dir: pathlib.Path, name: str) -> m.SessionReport:
    """The wire form of a session's merged report: its counts, per camera, and all of it."""
    r = read_report(state_dir, name)
    cams = {
        n: m.CameraReport(c["expected"], c["received"], c["gaps"]) for n, c in r["cameras"].items()
    }
    return m.SessionReport(
        name,
        r["state"],
        r["frames_expected"],
        r["frames_received"],
        r["gaps"],
        cams,
        dict(r["folders"]),
        r,
    )


def _mkdir(path: pathlib.Path) -> pathlib.Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


def _write_json(path: pathlib.Path, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=2) + "\n", durable=False)
