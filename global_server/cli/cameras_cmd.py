"""``oms cameras``: list the cameras every backend finds, and check one by grabbing frames.

    oms cameras list [--backend B]
    oms cameras check SERIAL [--backend B] [--frames N] [--width W --height H ...]

``check`` free-runs the camera at ``--rate-hz`` unless ``--trigger line0`` (then a
trigger generator must be pulsing; on ``--backend sim`` the check drives an in-process
simulated trigger bus at ``--rate-hz`` itself) and reports fps, lost and incomplete
frames and timestamp jitter; it exits 1 when frames were lost or incomplete or
pre-flight found a problem.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
from collections.abc import Iterator

from acquisition.cameras.grab_stats import FrameRecord, GrabSummary, summarize
from acquisition.cameras.protocol import (
    Camera,
    CameraBackend,
    CameraError,
    CameraNotFound,
    CameraSettings,
    DeviceInfo,
    PixelFormat,
    TriggerMode,
    TriggerSource,
)
from acquisition.cameras.registry import backend_names, create_backend
from global_server.cli.errors import CommandError, operator_input
from global_server.cli.progress import add_quiet_option, progress_bar
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus

log = logging.getLogger(__name__)

LISTED_BY_DEFAULT = ("harvesters", "aravis")  # the simulated studio only when asked for
TRIGGERS = {"off": None, "line0": TriggerSource.LINE0, "line1": TriggerSource.LINE1}
EXIT_PROBLEMS = 1


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("cameras", help="list and check cameras", description="list and check cameras.")
    verbs = parser.add_subparsers(dest="cameras_command", metavar="VERB")
    verbs.required = True

    listing = verbs.add_parser("list", help="cameras every backend finds", description="list cameras.")
    _backend_options(listing)
    listing.set_defaults(func=run)

    check = verbs.add_parser("check", help="grab frames from one camera and report", description="check one camera.")
    check.add_argument("serial", metavar="SERIAL", help="serial number or user-defined name")
    _backend_options(check)
    check.add_argument("--frames", type=int, default=100, help="frames to grab (default 100)")
    check.add_argument("--width", type=int, default=1280)
    check.add_argument("--height", type=int, default=1024)
    check.add_argument("--pixel-format", choices=[f.value for f in PixelFormat], default="Mono8")
    check.add_argument("--exposure-us", type=float, default=5000.0)
    check.add_argument("--rate-hz", type=float, default=30.0, help="free-run rate, and the rate pre-flight checks")
    check.add_argument("--trigger", choices=sorted(TRIGGERS), default="off", help="off: free-run")
    check.add_argument("--packet-size", type=int, default=None, help="GigE stream packet size, bytes")
    check.add_argument("--timeout-s", type=float, default=5.0, help="longest wait for one frame")
    add_quiet_option(check)
    check.set_defaults(func=run)


def _backend_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", choices=backend_names(), default=None, help="only this backend")
    parser.add_argument("--cti", action="append", default=None, metavar="PATH",
                        help="GenTL producer for harvesters (repeatable; default: GENICAM_GENTL64_PATH)")
    parser.add_argument("--aravis-interface", action="append", default=None, metavar="NAME",
                        choices=("GigEVision", "USB3Vision"),
                        help="transport Aravis searches (repeatable; default: both)")


def run(args: argparse.Namespace) -> int:
    if args.cameras_command == "list":
        return list_cameras(args)
    return check_camera(args)


def _open_backend(name: str, args: argparse.Namespace, bus: SimulatedTriggerBus | None) -> CameraBackend:
    options: dict[str, object] = {}
    if name == "harvesters" and args.cti:
        options["cti_paths"] = args.cti
    if name == "aravis" and args.aravis_interface:
        options["interfaces"] = tuple(args.aravis_interface)
    if name == "sim" and bus is not None:
        options["bus"] = bus
    try:
        return create_backend(name, **options)
    except CameraError as exc:
        if name == "harvesters" and not args.cti:
            raise CameraError(f"{exc}; name a producer with --cti PATH") from exc
        raise


def _backends(args: argparse.Namespace, bus: SimulatedTriggerBus | None = None) -> list[tuple[str, CameraBackend]]:
    """The backends to ask; an unavailable one is skipped with a note, unless it was named."""
    names = [args.backend] if args.backend else list(LISTED_BY_DEFAULT)
    found = []
    for name in names:
        try:
            found.append((name, _open_backend(name, args, bus)))
        except CameraError as exc:  # BackendUnavailable, or no GenTL producer configured
            if args.backend:
                raise CommandError(str(exc)) from exc
            print(f"note: {exc}", file=sys.stderr)
    return found


def format_table(devices: list[DeviceInfo]) -> str:
    header = ("BACKEND", "SERIAL", "MODEL", "ADDRESS", "USER ID")
    rows = [header] + [(d.backend, d.serial, d.model, d.address, d.user_id) for d in devices]
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip() for row in rows)


def _release(backends: list[tuple[str, CameraBackend]]) -> None:
    """Close every backend: its cameras, and process-wide resources (GenTL producers)."""
    for _name, backend in backends:
        backend.close()


def list_cameras(args: argparse.Namespace) -> int:
    backends = _backends(args)
    try:
        devices = [info for _name, backend in backends for info in backend.discover()]
    finally:
        _release(backends)
    if not devices:
        searched = ", ".join(name for name, _ in backends) or "no backend"
        hint = "" if args.backend == "sim" else "; the simulated studio is listed with --backend sim"
        print(f"no cameras found (searched: {searched}){hint}")
        return 0
    print(format_table(devices))
    return 0


def _settings(args: argparse.Namespace) -> CameraSettings:
    source = TRIGGERS[args.trigger]
    return CameraSettings(
        width=args.width, height=args.height, pixel_format=PixelFormat(args.pixel_format),
        exposure_us=args.exposure_us, frame_rate_hz=args.rate_hz,
        trigger_mode=TriggerMode.OFF if source is None else TriggerMode.ON,
        trigger_source=source or TriggerSource.LINE0, packet_size=args.packet_size,
        n_buffers=32,
    )


def format_summary(serial: str, summary: GrabSummary) -> str:
    device_jitter = (
        "n/a (the device has no timestamps)" if summary.device_jitter_us is None
        else f"{summary.device_jitter_us:.1f} µs"
    )
    return "\n".join((
        f"camera {serial}: {summary.frames} frames at {summary.fps:.2f} fps",
        f"  lost frames (frame-id gaps): {summary.lost}",
        f"  incomplete frames: {summary.incomplete}",
        f"  timestamp jitter: device {device_jitter}, host {summary.host_jitter_us:.1f} µs",
    ))


@contextlib.contextmanager
def _sim_trigger(args: argparse.Namespace) -> Iterator[SimulatedTriggerBus | None]:
    """A real-time simulated bus wired to the sim cameras' Line0, when the check needs one."""
    if args.backend != "sim" or TRIGGERS[args.trigger] is not TriggerSource.LINE0:
        yield None
        return
    bus = SimulatedTriggerBus()
    try:
        bus.configure(TriggerConfig(rate_hz=args.rate_hz))
        yield bus
    finally:
        bus.close()


def check_camera(args: argparse.Namespace) -> int:
    if args.frames < 2:
        raise CommandError(f"--frames must be at least 2, got {args.frames}")
    for option, value, unit in (("--rate-hz", args.rate_hz, "Hz"), ("--timeout-s", args.timeout_s, "seconds")):
        if not (math.isfinite(value) and value > 0):
            raise CommandError(f"{option} must be a finite number of {unit} > 0, got {value!r}")
    with operator_input():  # CameraSettings range-checks the options
        settings = _settings(args)
    searched = []
    with _sim_trigger(args) as bus:
        backends = _backends(args, bus)
        try:
            for _name, backend in backends:
                try:
                    camera = backend.open(args.serial)
                except CameraNotFound as exc:
                    searched.append(str(exc))
                    continue
                except CameraError as exc:  # e.g. a user id two devices carry
                    raise CommandError(str(exc)) from exc
                return _grab_and_report(camera, settings, args, bus)
        finally:
            _release(backends)
    raise CommandError("; ".join(searched) or f"no camera backend available to find {args.serial!r}")


def _grab_and_report(
    camera: Camera, settings: CameraSettings, args: argparse.Namespace, bus: SimulatedTriggerBus | None
) -> int:
    serial = camera.info.serial
    try:
        camera.configure(settings)
        report = camera.preflight(args.rate_hz)
        for note in report.notes:
            print(f"camera {serial}: note: {note}")
        for problem in report.problems:
            print(f"camera {serial}: PROBLEM: {problem}")
        records = []
        camera.start()
        if bus is not None:  # the simulated trigger pulses only once the camera listens
            bus.arm()
            bus.start()
        try:
            with progress_bar(args.frames, f"grabbing {serial}", unit="frame", quiet=args.quiet) as bar:
                for _ in range(args.frames):
                    with camera.fetch(args.timeout_s) as frame:
                        records.append(FrameRecord.of(frame))
                    bar.update(1)
        finally:
            if bus is not None:
                bus.stop()
            camera.stop()
    except CameraError as exc:
        raise CommandError(str(exc)) from exc
    finally:
        camera.close()
    summary = summarize(records)
    print(format_summary(serial, summary))
    return EXIT_PROBLEMS if summary.lost or summary.incomplete or not report.ok else 0
