"""``oms sync-check``: the hardware-in-loop sync check an operator runs before a session.

    oms sync-check --rig RIG.toml --pulses N [--keys DIR]
    oms sync-check --sim --cameras N --pulses P [--hosts H] [--inject KIND:CAMERA:INDEX]...

Both run the global server's session controller in this process on the rig's control
endpoint (so ``oms global-server`` must not be running), wait for every local server to
register, arm every camera, emit exactly N pulses, stop, and judge every camera
(global_server/sync_check.py): a table per camera, exit status 0 on pass, 1 on failure
with one line per failure naming the camera and the trigger index. ``--sim`` first
writes a simulated studio (a rig in a temporary folder) and starts its simulated
local-server processes, joined by the simulated TTL wire; ``--inject`` puts a fault in
one of them: ``drop`` (the frame of that index is lost in transport), ``miss`` (the
camera misses that pulse), ``late`` (its frame arrives after the index is final),
``drift`` (its clock runs INDEX ppm fast).
"""

from __future__ import annotations

import argparse
import logging
import math
import pathlib
import sys
import tempfile
import time

import zmq

from acquisition.local_server.sim_local_server import Fault, FaultKind
from global_server.cli.errors import CommandError, operator_input
from global_server.cli.global_server_cmd import state_dir
from global_server.cli.operator_link import add_rig_and_keys, keys_folder, load_rig, server_keys
from global_server.controller import SessionController
from global_server.protocol import messages as m
from global_server.protocol.control import CommandFailed
from global_server.session_state import SessionState
from global_server.sim_studio import SimStudio, load_sim_rig
from global_server.sync_check import CheckSettings, SyncCheck, table

EXIT_FAILED = 1
SIM_CAMERAS_PER_HOST = 11
SIM_SKEW_ALARM_MS = 3.0  # loose, as for the fake GigE cameras (1.6-2.5 ms camera to camera)
CLI_FAULTS = (FaultKind.DROP, FaultKind.MISS, FaultKind.LATE, FaultKind.DRIFT)


def _positive_int(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {n}")
    return n


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sync-check", help="emit exactly N pulses and check every camera delivered N frames in time",
        description="arm every camera, emit exactly --pulses pulses, and check that every camera delivered exactly "
        "that many frames with intervals and clock within tolerance. Exit 0 on pass, 1 on failure.",
    )  # fmt: skip
    add_rig_and_keys(parser, rig_required=False)
    parser.add_argument("--sim", action="store_true", help="on the simulated studio (no --rig)")
    parser.add_argument(
        "--cameras", type=_positive_int, default=None, help="--sim: the number of cameras"
    )
    parser.add_argument("--hosts", type=_positive_int, default=None,
                        help=f"--sim: local servers (default: one per {SIM_CAMERAS_PER_HOST} cameras)")  # fmt: skip
    parser.add_argument("--pulses", type=_positive_int, required=True, help="the burst length")
    parser.add_argument("--rate", type=float, default=30.0, help="--sim: the pulse rate, Hz")
    parser.add_argument("--inject", action="append", default=[], metavar="KIND:CAMERA:INDEX",
                        help="--sim: a fault (drop, miss, late, drift; INDEX read as ppm for drift); repeatable")  # fmt: skip
    parser.add_argument("--interval-tolerance-us", type=float, default=500.0)
    parser.add_argument("--drift-tolerance-ppm", type=float, default=100.0)
    parser.add_argument(
        "--wait",
        type=float,
        default=30.0,
        help="seconds to wait for every local server to register",
    )
    parser.add_argument("--state-dir", metavar="DIR", default=None,
                        help="where the check's session report goes (default: a temporary folder with --sim, "
                        "else global/ in the rig's storage volume)")  # fmt: skip
    parser.set_defaults(func=run)


def _faults(args: argparse.Namespace) -> list[Fault]:
    faults = []
    for text in args.inject:
        with operator_input():
            fault = Fault.parse(text)
        if fault.kind not in CLI_FAULTS:
            raise CommandError(
                f"--inject {text!r}: KIND must be one of {', '.join(k.value for k in CLI_FAULTS)}"
            )
        faults.append(fault)
    return faults


def run(args: argparse.Namespace) -> int:
    if args.sim == (args.rig is not None):
        raise CommandError(
            "give --sim (the simulated studio) or --rig RIG.toml (a real rig), not both or neither"
        )
    if args.sim and args.cameras is None:
        raise CommandError("--sim needs --cameras N")
    if not args.sim and (args.cameras is not None or args.hosts is not None or args.inject):
        raise CommandError("--cameras, --hosts and --inject are for --sim only")
    if args.pulses < 2:
        raise CommandError(f"--pulses must be >= 2 (intervals need two frames), got {args.pulses}")
    if args.sim:
        faults = _faults(args)
        with tempfile.TemporaryDirectory(prefix="oms-sync-check-") as folder:
            hosts = args.hosts or math.ceil(args.cameras / SIM_CAMERAS_PER_HOST)
            with operator_input():
                rig = load_sim_rig(
                    folder, args.cameras, hosts, rate_hz=args.rate, skew_alarm_ms=SIM_SKEW_ALARM_MS
                )
            keys = keys_folder(args, None)
            with operator_input():
                studio = SimStudio(rig, faults=faults, keys=keys)
            with studio:
                return _check(args, rig, pathlib.Path(folder) / "global", server_keys(args, None))
    rig = load_rig(args)
    return _check(args, rig, state_dir(args, rig), server_keys(args, rig))


def _check(args: argparse.Namespace, rig, folder: pathlib.Path, keys) -> int:
    rate = rig.trigger.config.rate_hz
    with operator_input():
        settings = CheckSettings(
            args.pulses,
            rate,
            rig.sync.frame_wait_ms,
            args.interval_tolerance_us,
            args.drift_tolerance_ppm,
        )
    check = SyncCheck(rig.camera_names, settings)
    try:
        controller = SessionController(
            rig, folder, keys=keys, drain_timeout_s=max(5.0, settings.frame_wait_ms / 1e3 * 4)
        )
    except zmq.ZMQError as exc:
        raise CommandError(
            f"cannot bind {rig.endpoints.control}: {exc} (is 'oms global-server' running? stop it for the check)"
        ) from None
    with controller:
        controller.subscribe_records(check.add)
        logging.getLogger("global_server.controller").setLevel(
            logging.ERROR
        )  # alerts are printed here
        controller.subscribe_alerts(
            lambda text: print(f"alert: {text}", file=sys.stderr, flush=True)
        )
        if not controller.wait_for_hosts(args.wait):
            missing = [
                h.name
                for h in rig.hosts
                if h.name not in {x.name for x in controller.hosts() if x.alive}
            ]
            raise CommandError(
                f"local server(s) {', '.join(missing)} did not register within {args.wait:g} s"
            )
        name = time.strftime("sync-check-%Y%m%dT%H%M%S")
        try:
            controller.start(m.SessionStart(name, pulses=args.pulses, notes="oms sync-check"))
        except CommandFailed as exc:
            raise CommandError(f"the check could not start: {exc}") from None
        budget = args.pulses / rate + 30.0
        if not controller.wait_for_state([SessionState.FINALIZED, SessionState.FAILED], budget):
            raise CommandError(
                f"the burst of {args.pulses} pulses did not finish within {budget:g} s"
            )
        report = (
            controller.report(name) if controller.session_state is SessionState.FINALIZED else {}
        )
    verdicts = check.verdicts()
    hosts = {c.name: c.host for c in rig.cameras}
    print(table(verdicts, hosts))
    failures = [line for v in verdicts for line in v.failures]
    emitted = report.get("pulses_emitted")
    if emitted is not None and emitted != args.pulses:
        failures.insert(0, f"the trigger emitted {emitted} pulses, not {args.pulses}")
    for line in failures:
        print(f"FAIL {line}", file=sys.stderr)
    passed = sum(v.passed for v in verdicts)
    print(
        f"{passed} of {len(verdicts)} cameras passed: {args.pulses} pulses at {rate:g} Hz"
        + ("" if failures else ", every frame in time")
    )
    return EXIT_FAILED if failures else 0
