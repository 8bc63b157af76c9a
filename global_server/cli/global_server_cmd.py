"""``oms global-server --rig RIG.toml [--keys DIR] [--state-dir DIR]``: run the session
controller (global_server/controller.py) until SIGINT or SIGTERM.

Local servers and operator commands connect to the rig's ``[endpoints] control``. Every
operator alert (a host lost or back, a sync alarm, a failed session) is a line on stderr.
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import signal
import sys
import threading

import zmq

from global_server.cli.errors import CommandError
from global_server.cli.operator_link import add_rig_and_keys, load_rig, server_keys
from global_server.controller import SessionController

GLOBAL_FOLDER = "global"  # under the rig's storage volume: the global server's session reports


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "global-server", help="run the global server (sessions, sync health, reports)",
        description="run the session controller on the rig's control endpoint until SIGINT/SIGTERM.",
    )  # fmt: skip
    add_rig_and_keys(parser)
    parser.add_argument("--state-dir", metavar="DIR", default=None,
                        help=f"where session reports go (default: {GLOBAL_FOLDER}/ in the rig's storage volume)")  # fmt: skip
    parser.set_defaults(func=run)


def state_dir(args: argparse.Namespace, rig) -> pathlib.Path:
    return (
        pathlib.Path(args.state_dir)
        if getattr(args, "state_dir", None)
        else rig.storage.volume / GLOBAL_FOLDER
    )


def run(args: argparse.Namespace) -> int:
    rig = load_rig(args)
    keys = server_keys(args, rig)
    stop = threading.Event()
    try:
        controller = SessionController(rig, state_dir(args, rig), keys=keys)
    except zmq.ZMQError as exc:
        raise CommandError(
            f"cannot bind the control endpoint {rig.endpoints.control}: {exc}"
        ) from None
    logging.getLogger("global_server.controller").setLevel(
        logging.ERROR
    )  # alerts are printed below
    controller.subscribe_alerts(lambda text: print(f"ALERT {text}", file=sys.stderr, flush=True))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"global server on {controller.endpoint} ({'CURVE' if keys else 'no authentication'}), "
          f"{len(rig.hosts)} hosts, {len(rig.cameras)} cameras; reports in {controller.state_dir}", flush=True)  # fmt: skip
    try:
        while not stop.wait(0.5):
            pass
    finally:
        controller.close()
    return 0
