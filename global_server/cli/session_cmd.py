"""``oms session``: the verbs that act on one recording session.

    oms session verify DIR     re-read every record and checksum; exit 1 when anything is corrupt
    oms session start --rig RIG.toml --name NAME [--duration S | --pulses N] [--subject ...]
    oms session stop --rig RIG.toml
    oms session report NAME --rig RIG.toml [--json PATH] [--plot PNG]

start, stop and report ask the global server (``oms global-server``) over the control
plane, authenticated with ``--keys DIR`` (global_server/cli/operator_link.py).

The group is shared: the global server's ``start``/``stop``/``report`` join it. To add
a verb, write ``_register_NAME(verbs)`` (it adds a parser and sets ``func``) and list it
in ``VERBS``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

from acquisition.storage.format import StorageFormatError
from acquisition.storage.verify import verify_session
from global_server.cli.errors import CommandError
from global_server.cli.operator_link import GlobalServerLink, add_rig_and_keys, load_rig
from global_server.protocol import messages as m
from global_server.report_plot import write_report_png

EXIT_CORRUPT = 1


def _verify(args: argparse.Namespace) -> int:
    try:
        verdicts = verify_session(pathlib.Path(args.dir))
    except StorageFormatError as exc:
        raise CommandError(str(exc)) from None
    for verdict in verdicts:
        print(verdict.line())
    corrupt = [v.camera for v in verdicts if v.corrupt]
    print(f"{len(verdicts)} cameras, {len(corrupt)} with corrupt or torn records" + (f": {', '.join(corrupt)}" if corrupt else ""))
    return EXIT_CORRUPT if corrupt else 0


def _register_verify(verbs: argparse._SubParsersAction) -> None:
    verify = verbs.add_parser("verify", help="re-read every record and checksum of a session folder",
                              description="re-read every record and checksum; print per camera frames, gaps by "
                                          "kind, torn and corrupt records; exit status 1 when anything is corrupt.")
    verify.add_argument("dir", metavar="DIR", help="the session folder")
    verify.set_defaults(func=_verify)


FINAL_STATES = ("finalized", "failed", "aborted")


def _start(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        raise CommandError(f"--duration must be > 0 seconds, got {args.duration!r}")
    if args.pulses is not None and args.pulses < 1:
        raise CommandError(f"--pulses must be >= 1, got {args.pulses!r}")
    rig = load_rig(args)
    request = m.SessionStart(
        args.name,
        args.duration,
        args.pulses,
        args.subject,
        args.experimenter,
        args.protocol,
        args.notes,
    )
    with GlobalServerLink(args, rig) as link:
        link.request(m.Status())  # the handshake: a refused key or a dead server is told at once
        reply = link.request(request, timeout_s=args.timeout)
    assert isinstance(reply, m.SessionState)
    print(f"session {reply.name}: {reply.state}" + (f" ({reply.detail})" if reply.detail else ""))
    return 0


def _stop(args: argparse.Namespace) -> int:
    rig = load_rig(args)
    with GlobalServerLink(args, rig) as link:
        reply = link.request(m.SessionStop())
        assert isinstance(reply, m.SessionState)
        print(
            f"session {reply.name}: {reply.state} (stopping the trigger, draining, writing manifests)"
        )
        deadline = time.monotonic() + args.timeout
        state = reply.state
        while state not in FINAL_STATES:  # the stop runs on the server; follow it there
            if time.monotonic() > deadline:
                raise CommandError(
                    f"session {reply.name} still {state} after {args.timeout:g} s; see 'oms status'"
                )
            time.sleep(0.2)  # a poll of the server's state, not a wait for a device
            status = link.request(m.Status())
            assert isinstance(status, m.RigStatus)
            state = status.state if status.session == reply.name else "finalized"
        print(f"session {reply.name}: {state}")
        if state == "finalized":
            _print_summary(_report(link, reply.name))
    return 0 if state == "finalized" else 1


def _report(link: GlobalServerLink, name: str) -> dict:
    reply = link.request(m.SessionReportRequest(name))
    assert isinstance(reply, m.SessionReport)
    return dict(reply.manifest)


def _print_summary(r: dict) -> None:
    meta = r.get("metadata", {})
    print(
        f"session {r['session']}: {r['state']}, {r.get('started_utc') or '?'} to {r.get('stopped_utc') or '?'}"
    )
    if any(meta.values()):
        print("  " + ", ".join(f"{k} {v}" for k, v in meta.items() if v))
    print(f"  frames {r['frames_received']} of {r['frames_expected']} expected, {r['gaps']} gaps "
          f"({r.get('gap_indices', 0)} trigger indices)")  # fmt: skip
    sync = r.get("sync", {})
    if sync.get("spread_max_ms") is not None:
        print(
            f"  camera-to-camera spread: median {sync['spread_p50_ms']:.3f} ms, max {sync['spread_max_ms']:.3f} ms"
        )
    for host, folder in r.get("folders", {}).items():
        print(f"  {host}: {folder}")
    for name, c in r.get("cameras", {}).items():
        if c["gaps"] or c["received"] != c["expected"]:
            print(f"  {name}: {c['received']} of {c['expected']}, {c['gaps']} gaps")
    for problem in r.get("problems", []):
        print(f"  problem: {problem}")


def _report_verb(args: argparse.Namespace) -> int:
    rig = load_rig(args)
    with GlobalServerLink(args, rig) as link:
        report = _report(link, args.name)
    _print_summary(report)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    if args.plot:
        write_report_png(report, args.plot)
    return 0


def _register_start(verbs: argparse._SubParsersAction) -> None:
    p = verbs.add_parser("start", help="start a session on every host (configure, pre-flight, arm, trigger)",
                         description="start a recording session through the global server.")  # fmt: skip
    add_rig_and_keys(p)
    p.add_argument(
        "--name", required=True, help="the session's name (letters, digits, '.', '_', '-')"
    )
    length = p.add_mutually_exclusive_group()
    length.add_argument(
        "--duration", type=float, default=None, metavar="S", help="stop by itself after S seconds"
    )
    length.add_argument(
        "--pulses", type=int, default=None, metavar="N", help="stop by itself after N pulses"
    )
    for key in ("subject", "experimenter", "protocol", "notes"):
        p.add_argument(f"--{key}", default="", help=f"session metadata: {key}")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds the start may take")
    p.set_defaults(func=_start)


def _register_stop(verbs: argparse._SubParsersAction) -> None:
    p = verbs.add_parser("stop", help="stop the running session and write its manifests",
                         description="stop the trigger, drain every camera, stop them and write the manifests.")  # fmt: skip
    add_rig_and_keys(p)
    p.add_argument("--timeout", type=float, default=120.0, help="seconds the stop may take")
    p.set_defaults(func=_stop)


def _register_report(verbs: argparse._SubParsersAction) -> None:
    p = verbs.add_parser("report", help="a finished session's merged report", description="the merged manifest as a "
                         "summary; --json writes it, --plot draws per-camera frame intervals and gaps as a PNG.")  # fmt: skip
    p.add_argument("name", metavar="NAME", help="the session")
    add_rig_and_keys(p)
    p.add_argument("--json", metavar="PATH", default=None, help="write the report as JSON")
    p.add_argument("--plot", metavar="PNG", default=None, help="write the plot")
    p.set_defaults(func=_report_verb)


VERBS = (_register_verify, _register_start, _register_stop, _register_report)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "session", help="act on a recording session", description="act on a recording session."
    )
    verbs = parser.add_subparsers(dest="session_command", metavar="VERB")
    verbs.required = True
    for add in VERBS:
        add(verbs)
