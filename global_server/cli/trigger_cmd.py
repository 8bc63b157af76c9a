"""``oms trigger``: drive the trigger generator, or serve an emulator of one.

``identify``, ``start``, ``stop`` and ``status`` open the generator, act and close it;
a serial generator keeps running after ``start`` returns, until ``stop``; ``start`` on a
running generator restarts it with the new settings (every device alike). The ``sim``
bus lives in this process, so its ``start`` runs in the foreground until the bus says
the burst is done (a handshake, not polling), or Ctrl-C (which stops it). ``emulate`` serves an emulated instrument on a pseudo-
terminal and prints the port to use, one line, until interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import pathlib
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType

from global_server.cli.errors import CommandError, operator_input
from trigger.factory import GENERATORS, known_devices, open_generator
from trigger.protocol import TriggerConfig, TriggerError, TriggerGenerator, TriggerStatus
from trigger.sim_bus import SimulatedTriggerBus
from trigger.ttl_wire import TtlWireError, TtlWirePublisher

SUBSCRIBER_WAIT_S = 10.0  # --subscribers without --timeout: how long to wait for receivers

EMULATORS = {
    "agilent33120a": "trigger.emulators.agilent33120a:Agilent33120AEmulator",
    "triggerbox": "trigger.emulators.triggerbox:TriggerBoxEmulator",
}
_INTERRUPT_CHECK_S = 1.0  # how often the foreground wait lets Ctrl-C through


def _finite_positive(what: str, finite: str) -> Callable[[str], float]:
    """An argparse type: a finite float > 0 (inf would overflow the serial timeout),
    its errors naming the quantity: "must be {what}", "must be {finite} > 0"."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be {finite} > 0, got {text!r}")
        return value

    return parse


_seconds = _finite_positive("a number of seconds", "a finite number of seconds")  # --timeout
_positive_hz = _finite_positive("a rate in Hz", "a finite rate in Hz")  # --rate


def _pulse_count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number of pulses >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number of pulses >= 1, got {text!r}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "trigger",
        help="drive the trigger generator",
        description="drive the trigger generator (or serve an emulator of one).",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    for name, text in (
        ("identify", "print the generator's identity"),
        ("start", "configure and start the pulse train (serial devices keep running)"),
        ("stop", "stop the pulse train"),
        ("status", "print what the generator is doing"),
    ):
        action = actions.add_parser(name, help=text, description=text + ".")
        action.add_argument("--device", required=True, choices=known_devices())
        action.add_argument("--port", help="serial port (not for sim), e.g. /dev/ttyUSB0")
        action.add_argument(
            "--timeout",
            type=_seconds,
            default=None,
            help="seconds to wait for the device, its first answer included (serial devices; "
            "default: the driver's, 2 s for the 33120A, 0.5 s a reply and 3 s at boot for the box)",
        )
        if name == "start":
            action.add_argument(
                "--rate", type=_positive_hz, default=30.0, help="pulse rate in Hz (default 30)"
            )
            action.add_argument(
                "--pulses", type=_pulse_count, help="exact number of pulses (default: free-running)"
            )
            action.add_argument(
                "--duty", type=float, default=0.5, help="fraction of the period high (default 0.5)"
            )
            action.add_argument(
                "--wire",
                metavar="ENDPOINT",
                help="sim only: publish the pulses on the simulated TTL wire at ENDPOINT "
                "(ipc://PATH or tcp://127.0.0.1:PORT) for cameras in other processes",
            )
            action.add_argument(
                "--subscribers",
                type=int,
                default=0,
                metavar="N",
                help="with --wire: wait until N receivers are connected before the first pulse",
            )
    emulate = actions.add_parser(
        "emulate",
        help="serve an emulated generator on a pseudo-terminal",
        description="serve an emulated generator on a pseudo-terminal; prints the port, serves until interrupted.",
    )
    emulate.add_argument("--device", required=True, choices=sorted(EMULATORS))
    emulate.add_argument(
        "--wire",
        metavar="ENDPOINT",
        help="publish the emulator's output pulses on the simulated TTL wire at ENDPOINT "
        "(ipc://PATH or tcp://127.0.0.1:PORT), so cameras in other processes expose on them",
    )
    emulate.add_argument(
        "--link",
        type=pathlib.Path,
        metavar="PATH",
        help="also make PATH a symbolic link to the pseudo-terminal (the port a rig file "
        "written by 'oms sim rig' names); removed on exit",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        if args.action == "emulate":
            return _emulate(args.device, args.wire, args.link)
        return _ACTIONS[args.action](args)
    except (TriggerError, TtlWireError) as exc:
        raise CommandError(str(exc)) from exc


def _open(args: argparse.Namespace) -> TriggerGenerator:
    serial = GENERATORS[args.device].needs_port
    if not serial and args.port:
        raise CommandError(f"--device {args.device} takes no --port (it runs in this process)")
    if serial and not args.port:
        raise CommandError(f"--device {args.device} needs --port, e.g. /dev/ttyUSB0 or socket://host:port")
    if not serial and args.timeout is not None and not getattr(args, "subscribers", 0):
        raise CommandError(
            f"--device {args.device} takes no --timeout (it answers at once) unless --subscribers waits for receivers"
        )
    with operator_input():  # e.g. a port that cannot be opened as given
        # the sim bus answers at once: a --timeout there bounds only the wait for --subscribers
        return open_generator(args.device, args.port, timeout_s=args.timeout if serial else None)


def _describe(status: TriggerStatus) -> str:
    rate = f"{status.rate_hz:g} Hz" if status.rate_hz is not None else "rate unset"
    requested = (
        "free-running"
        if status.pulses_requested is None
        else f"{status.pulses_requested} pulses requested"
    )
    emitted = f"{status.pulses_emitted} emitted" if status.counts_pulses else "no pulse counter"
    errors = f"; errors: {'; '.join(status.errors)}" if status.errors else ""
    detail = f"; {status.detail}" if status.detail else ""
    return f"{status.state.value}: {rate}, {requested}, {emitted}{errors}{detail}"


def _identify(args: argparse.Namespace) -> int:
    generator = _open(args)
    try:
        print(generator.identify())
    finally:
        generator.close()
    return 0


def _start(args: argparse.Namespace) -> int:
    with operator_input():
        config = TriggerConfig(rate_hz=args.rate, duty_cycle=args.duty)
    if args.wire is not None and GENERATORS[args.device].needs_port:
        raise CommandError(
            f"--wire publishes the in-process sim bus only; for {args.device!r} give "
            f"'oms trigger emulate --device {args.device} --wire {args.wire}' instead"
        )
    generator = _open(args)
    wire = None if args.wire is None else TtlWirePublisher(args.wire)
    try:
        if wire is not None:
            wire.attach(generator)
            wait_s = SUBSCRIBER_WAIT_S if args.timeout is None else args.timeout
            if args.subscribers > 0 and not wire.wait_for_subscribers(args.subscribers, wait_s):
                raise CommandError(
                    f"--subscribers {args.subscribers}: only {wire.subscribers} receiver(s) "
                    f"connected to {wire.endpoint} within {wait_s:g} s"
                )
        # configure stops a running generator first: start while running is a restart
        generator.configure(config)
        generator.arm()
        generator.start(args.pulses)
        print(f"started {args.device}: " + _describe(generator.status()), flush=True)
        if isinstance(generator, SimulatedTriggerBus):
            _run_in_foreground(generator)
    finally:
        generator.close()
        if wire is not None:
            wire.close()
    return 0


def _run_in_foreground(generator: SimulatedTriggerBus) -> None:
    """The in-process bus: wait on its "burst done" handshake, or for Ctrl-C, then stop it."""
    try:
        # waits on the bus's condition; the timeout only lets Ctrl-C through now and then
        while not generator.wait_until_stopped(_INTERRUPT_CHECK_S):
            pass
    except KeyboardInterrupt:
        generator.stop()
        print("stopped: " + _describe(generator.status()), flush=True)
        raise
    generator.stop()
    print("done: " + _describe(generator.status()), flush=True)


def _stop(args: argparse.Namespace) -> int:
    generator = _open(args)
    try:
        generator.stop()
        print("stopped: " + _describe(generator.status()))
    finally:
        generator.close()
    return 0


def _status(args: argparse.Namespace) -> int:
    generator = _open(args)
    try:
        print(_describe(generator.status()))
    finally:
        generator.close()
    return 0


_ACTIONS: dict[str, Callable[[argparse.Namespace], int]] = {
    "identify": _identify,
    "start": _start,
    "stop": _stop,
    "status": _status,
}


@contextlib.contextmanager
def _linked(link: pathlib.Path | None, port: str) -> Iterator[None]:
    """``link`` -> ``port`` while serving; an existing file other than a link is not replaced."""
    if link is None:
        yield
        return
    if link.exists() and not link.is_symlink():
        raise CommandError(f"--link {link}: exists and is not a symbolic link; refusing to replace it")
    if link.is_symlink():
        link.unlink()  # a stale link of an emulator that was killed
    link.symlink_to(port)
    try:
        yield
    finally:
        link.unlink(missing_ok=True)


def _emulate(device: str, wire_endpoint: str | None, link: pathlib.Path | None) -> int:
    module_name, _, class_name = EMULATORS[device].partition(":")
    try:
        emulator_class = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as exc:
        raise CommandError(
            f"no emulator for {device!r} yet: cannot load {EMULATORS[device]} ({exc})"
        ) from exc
    done = threading.Event()

    def on_terminate(signum: int, frame: FrameType | None) -> None:
        done.set()

    previous = signal.signal(signal.SIGTERM, on_terminate)
    wire = None if wire_endpoint is None else TtlWirePublisher(wire_endpoint)
    try:
        with emulator_class() as emulator:  # entering starts serving
            if wire is not None:
                wire.attach(emulator)  # the output line's pulses go out on the wire
            with _linked(link, emulator.port):
                print(emulator.port, flush=True)
                done.wait()
    except KeyboardInterrupt:
        pass  # Ctrl-C is how an operator ends the emulator: a normal exit
    finally:
        signal.signal(signal.SIGTERM, previous)
        if wire is not None:
            wire.close()
    return 0
