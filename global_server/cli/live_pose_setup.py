"""What ``oms pose-worker`` and ``oms pose-server`` share: the rig, its calibration, the
endpoints, numeric options, stopping on SIGTERM/SIGINT and the closing summary."""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Callable, Iterator

from acquisition.rig_model import RigFile
from acquisition.rigfile import load_rig_file
from global_server.cli.errors import CommandError
from inference.geometry import Rig
from inference.geometry.calibration_file import load_calibration


def load_rig_and_calibration(path) -> tuple[RigFile, Rig]:
    """The rig file and its calibration (the rig's ``calibration`` key), names checked."""
    rig_file = load_rig_file(path)
    if rig_file.calibration is None:
        raise CommandError(
            f"{rig_file.path}: live pose needs the rig's calibration: set 'calibration' in the rig file"
        )
    cameras = load_calibration(rig_file.calibration)
    rig_file.check_calibration_names([c.name for c in cameras], str(rig_file.calibration))
    return rig_file, Rig(cameras)


def number(value: str, option: str, *, minimum: float, integer: bool = False) -> float | int:
    try:
        parsed = int(value) if integer else float(value)
    except ValueError:
        parsed = None
    if parsed is None or not parsed >= minimum:
        kind = "an integer" if integer else "a number"
        raise CommandError(f"{option} must be {kind} >= {minimum:g}, got {value!r}")
    return parsed


@contextlib.contextmanager
def stop_on_signals(stop: Callable[[], None]) -> Iterator[None]:
    """Call ``stop`` on SIGTERM or SIGINT while inside (the loop then ends cleanly)."""
    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    for s in previous:
        signal.signal(s, lambda *_: stop())
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def run_then_report(service, run: Callable[[], None], summary: Callable[[object], str]) -> None:
    """``run()`` until done or SIGTERM/SIGINT (``service.stop``); then, whatever happened,
    take ``service.status()``, close the service and print ``summary(status)`` on stderr."""
    try:
        with stop_on_signals(service.stop):
            run()
    finally:
        status = service.status()
        service.close()
        print(summary(status), file=sys.stderr, flush=True)
