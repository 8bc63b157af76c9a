"""``oms local-server --rig RIG.toml --host NAME [--keys DIR]``: one camera host's daemon.

Runs until the global server sends ``shutdown`` or the process gets SIGTERM/SIGINT (both
stop the session cleanly). ``kill -9`` leaves the session's marker on the volume: the next
start resumes it (acquisition/local_server/daemon.py).
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import signal

from acquisition.rigfile import load_rig_file
from global_server.cli.errors import CommandError
from global_server.cli.operator_link import KEYS_FOLDER, KEYS_VARIABLE, keys_folder


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "local-server",
        help="run one camera host's local-server daemon",
        description="Record the host's cameras under the global server's control (docs/protocol.md).",
    )
    parser.add_argument("--rig", type=pathlib.Path, required=True, metavar="RIG.toml")
    parser.add_argument("--host", required=True, metavar="NAME", help="the [[host]] this daemon runs")
    parser.add_argument("--keys", type=pathlib.Path, metavar="DIR",
                        help="CURVE keys (client.key_secret, server.key) from 'oms keys init' (default: "
                             f"${KEYS_VARIABLE}, else {KEYS_FOLDER}/ beside the rig file where it exists, as for "
                             "the global server and the operator's commands; else no authentication)")
    parser.add_argument("--ttl-wire", metavar="ENDPOINT",
                        help="the simulated TTL wire (sim cameras; default ipc://VOLUME/.oms-ttl-wire)")
    parser.add_argument("--ring-mb", type=_positive, default=64 << 10, metavar="MB",
                        help="ring buffer per camera, MiB, preallocated at configure (default 65536: 64 GiB)")
    parser.add_argument("--index-entries", type=_positive, default=1 << 19, metavar="N",
                        help="index entries per camera: trigger indices the ring can address (default 524288: 4.85 h at 30 Hz)")
    parser.add_argument("--tap-dir", default="/dev/shm", metavar="DIR",
                        help="folder of the live tap's shared memory (the pose worker's --tap-dir)")
    parser.set_defaults(func=run)


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def run(args: argparse.Namespace) -> int:
    from acquisition.local_server.daemon import LocalServer
    from global_server.protocol.curve import KeyFileError

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # the same key folder the global server and the operator's commands find
    keys = keys_folder(args, load_rig_file(args.rig))
    try:
        server = LocalServer(args.rig, args.host, keys_dir=keys, ttl_wire=args.ttl_wire,
                             ring_overrides={"ring_bytes": args.ring_mb << 20,
                                             "index_entries": args.index_entries},
                             tap_dir=args.tap_dir)
    except (KeyFileError, ValueError, FileNotFoundError) as exc:
        raise CommandError(str(exc)) from exc
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: server.request_shutdown())
    print(f"local server {args.host}: {len(server.rig.cameras_on(args.host))} cameras, "
          f"control {server.rig.endpoints.control}, state {server.state}", flush=True)
    try:
        while not server.wait(0.5):
            pass
    finally:
        server.close()
    return 0
