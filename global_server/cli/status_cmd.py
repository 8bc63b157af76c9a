"""``oms status --rig RIG.toml [--watch]`` and ``oms sessions list --rig RIG.toml``.

``status`` asks the global server for every host's state: its cameras' frames, frames/s,
gaps, queue depth, last trigger index and health, the host's alarms (lost, disk nearly
full, clock unsynchronised) and the recent alerts. ``--watch`` redraws the table in
place every ``--interval`` seconds until Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
import time

from global_server.cli.errors import CommandError
from global_server.cli.operator_link import GlobalServerLink, add_rig_and_keys, load_rig
from global_server.protocol import messages as m


def register(subparsers: argparse._SubParsersAction) -> None:
    status = subparsers.add_parser("status", help="hosts, cameras, frames/s, gaps, alarms of the running rig",
                                   description="the global server's view of every host and camera.")  # fmt: skip
    add_rig_and_keys(status)
    status.add_argument("--watch", action="store_true", help="redraw in place until Ctrl-C")
    status.add_argument(
        "--interval", type=float, default=1.0, help="--watch: seconds between redraws"
    )
    status.set_defaults(func=run_status)
    sessions = subparsers.add_parser("sessions", help="the sessions the global server knows",
                                     description="the sessions the global server has reports or state of.")  # fmt: skip
    verbs = sessions.add_subparsers(dest="sessions_command", metavar="VERB")
    verbs.required = True
    listing = verbs.add_parser("list", help="list the sessions, oldest first")
    add_rig_and_keys(listing)
    listing.set_defaults(func=run_sessions_list)


def render(status: m.RigStatus) -> str:
    lines = [f"session: {status.session or '-'} ({status.state})", ""]
    head = f"{'host':<8} {'state':<13} {'camera':<10} {'frames':>8} {'fps':>6} {'gaps':>5} {'lost':>5} {'queue':>5} {'last idx':>8}  health"
    lines += [head, "-" * len(head)]
    for host in status.hosts:
        if not host.cameras:
            lines.append(f"{host.host:<8} {host.state:<13} {'-':<10}")
        for i, c in enumerate(host.cameras):
            name, state = (host.host, host.state) if i == 0 else ("", "")
            last = "-" if c.last_trigger_index is None else str(c.last_trigger_index)
            lines.append(
                f"{name:<8} {state:<13} {c.camera:<10} {c.frames:>8} {c.frames_per_s:>6.1f} {c.gaps:>5} {c.lost:>5} "
                f"{c.queue_depth:>5} {last:>8}  {c.health}"
            )
        for alarm in host.alarms:
            lines.append(f"{'':<8} ALARM {alarm}")
    if status.alarms:
        lines += ["", "recent alerts:"] + [f"  {a}" for a in status.alarms]
    return "\n".join(lines)


def run_status(args: argparse.Namespace) -> int:
    if not args.interval > 0:
        raise CommandError(f"--interval must be > 0 seconds, got {args.interval!r}")
    rig = load_rig(args)
    with GlobalServerLink(args, rig) as link:
        if not args.watch:
            print(render(link.request(m.Status())))  # type: ignore[arg-type]
            return 0
        try:
            while True:
                text = render(link.request(m.Status()))  # type: ignore[arg-type]
                # home the cursor and clear to the end: the table redraws in place
                sys.stdout.write(
                    "\x1b[H\x1b[J" + text + f"\n\n{time.strftime('%H:%M:%S')}  (Ctrl-C to quit)\n"
                )
                sys.stdout.flush()
                time.sleep(args.interval)  # the redraw period the operator asked for
        except KeyboardInterrupt:
            return 0


def run_sessions_list(args: argparse.Namespace) -> int:
    rig = load_rig(args)
    with GlobalServerLink(args, rig) as link:
        reply = link.request(m.SessionsList())
    names = reply.names if isinstance(reply, m.Sessions) else ()
    for name in names:
        print(name)
    if not names:
        print("no sessions yet", file=sys.stderr)
    return 0
