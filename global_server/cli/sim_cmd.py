"""``oms sim``: the simulated studio. ``oms sim render`` writes frames, calibration and ground
truth; ``oms sim rig`` writes the rig and calibration files of a studio on this machine."""

from __future__ import annotations

import argparse
import pathlib

from global_server.cli.errors import CommandError, operator_input
from global_server.cli.progress import add_quiet_option, progress_bar
from inference.geometry.studio_rig import studio_rig

DOWNSCALE_FACTORS = (1, 2, 4, 8)
MAX_RIG_CAMERAS = 512  # a simulated rig on one machine; the paper's studio has 62
# Upper bounds on the counts that allocate: a typo such as --cameras 10**18 must be an
# error, not a machine swapping until MemoryError. Far beyond any useful run: 62 cameras
# render ~40 images/s here, so MAX_IMAGES is already about 3.5 hours.
MAX_CAMERAS = 256
MAX_FRAMES = 18_000  # ten minutes at 30 Hz
MAX_IMAGES = 500_000  # frames x cameras
MAX_SEED = 2**63 - 1  # stored as an int64 in ground_truth.npz


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sim", help="render the simulated studio", description="render the simulated studio."
    )
    actions = parser.add_subparsers(dest="sim_command", metavar="ACTION")
    actions.required = True
    render = actions.add_parser(
        "render",
        help="render frames, calibration and ground truth of a synthetic scene",
        description="Render a synthetic macaque scene through the generated studio rig: "
        "DIR/<camera>/<frame:06d>.png, DIR/calibration.toml and DIR/ground_truth.npz.",
    )
    add = render.add_argument
    add(
        "--cameras",
        default="62",
        metavar="N",
        help=f"number of cameras (2..{MAX_CAMERAS}; 62 = the paper's rig)",
    )
    add("--frames", required=True, metavar="F", help=f"number of frames at 30 Hz (1..{MAX_FRAMES})")
    add("--seed", default="0", metavar="S", help="scene seed (0..2**63-1); same seed, same bytes")
    add("--animals", default="1", metavar="A", help="1 or 2 animals")
    add("--pixel-format", default="Mono8", metavar="FORMAT", help="Mono8, BayerRG8 or RGB8")
    add("--fisheye", action="store_true", help="fisheye lenses instead of the 787 px pinhole")
    add("--walls", default="beige", metavar="FINISH", help="beige or green (chroma key) walls")
    add(
        "--downscale",
        default="1",
        metavar="K",
        help="shrink images 1, 2, 4 or 8 times (quick looks)",
    )
    add(
        "--overlay", action="store_true", help="also write DIR/overlay/ with the ground truth drawn"
    )
    add("--force", action="store_true", help="write into a non-empty DIR")
    add("--out", required=True, type=pathlib.Path, metavar="DIR", help="output folder")
    add_quiet_option(render)
    render.set_defaults(func=run)
    _register_rig(actions)


def _register_rig(actions: argparse._SubParsersAction) -> None:
    rig = actions.add_parser(
        "rig",
        help="write the RIG.toml and calibration.toml of a simulated studio on this machine",
        description="Write DIR/RIG.toml (sim cameras cam_1.. on H local servers, all on this "
        "machine, each host with its own volume folder under DIR, free loopback ports) and "
        "DIR/calibration.toml (the generated studio rig).",
    )
    rig.add_argument("--cameras", required=True, metavar="N", help="number of cameras (>= 2)")
    rig.add_argument("--hosts", default="1", metavar="H", help="number of local servers (1..N)")
    rig.add_argument("--out", required=True, type=pathlib.Path, metavar="DIR", help="output folder")
    rig.add_argument("--source", default="pattern", choices=("pattern", "render"), help="what the cameras show")
    rig.add_argument(
        "--trigger", default="sim", choices=("sim", "agilent33120a", "triggerbox"), help="the pulse source"
    )
    rig.add_argument("--seed", default="0", metavar="S", help="scene seed of the rendered cameras (>= 0)")
    rig.add_argument("--force", action="store_true", help="overwrite an existing RIG.toml / calibration.toml")
    rig.set_defaults(func=run_rig)


def run_rig(args: argparse.Namespace) -> int:
    from acquisition.rig_model import SimSource, TriggerDevice
    from acquisition.studio.sim_rig import write_sim_rig

    cameras = _integer(args.cameras, "--cameras", 2, MAX_RIG_CAMERAS)
    hosts = _integer(args.hosts, "--hosts", 1)
    if hosts > cameras:
        raise CommandError(f"--hosts must be at most --cameras ({cameras}), got {hosts}")
    try:
        files = write_sim_rig(
            args.out, cameras, hosts, source=SimSource(args.source), trigger=TriggerDevice(args.trigger),
            scene_seed=_integer(args.seed, "--seed", 0), force=args.force,
        )  # fmt: skip
    except (FileExistsError, ValueError) as exc:  # an existing rig, a refused option
        raise CommandError(str(exc)) from None
    print(f"wrote {files.rig_path} ({cameras} cameras on {hosts} hosts) and {files.calibration_path}")
    if files.trigger_link is not None:
        print(
            f"start the trigger emulator first: oms trigger emulate --device {args.trigger} "
            f"--link {files.trigger_link} --wire {files.rig.trigger.wire}"
        )
    return 0


def _integer(value: str, option: str, minimum: int, maximum: int | None = None) -> int:
    expected = f"an integer >= {minimum}" if maximum is None else f"an integer within {minimum}..{maximum}"
    try:
        number = int(value)
    except ValueError:
        shown = value if len(value) <= 40 else f"{value[:20]}...({len(value)} characters)"
        raise CommandError(f"{option} must be {expected}, got {shown!r}") from None
    if number < minimum or (maximum is not None and number > maximum):
        digits = len(str(abs(number)))
        shown = str(number) if digits <= 40 else f"a number of {digits} digits"
        raise CommandError(f"{option} must be {expected}, got {shown}")
    return number


def run(args: argparse.Namespace) -> int:
    # The renderer pulls in scipy.spatial (~0.2 s): load it for this command only, not
    # at the start-up of every oms command.
    from acquisition.studio.enclosure import Enclosure, WallFinish
    from acquisition.studio.export import export_scene, prepare_output_folder
    from acquisition.studio.render import parse_pixel_format, scaled_rig
    from acquisition.studio.scene import simulate_scene

    cameras = _integer(args.cameras, "--cameras", 2, MAX_CAMERAS)
    frames = _integer(args.frames, "--frames", 1, MAX_FRAMES)
    seed = _integer(args.seed, "--seed", 0, MAX_SEED)
    if frames * cameras > MAX_IMAGES:
        raise CommandError(
            f"--frames x --cameras must be at most {MAX_IMAGES} images, got {frames} x {cameras} "
            f"= {frames * cameras}; render shorter runs"
        )
    animals = _integer(args.animals, "--animals", 1)
    if animals > 2:
        raise CommandError(f"--animals must be 1 or 2, got {animals}")
    downscale = _integer(args.downscale, "--downscale", 1)
    if downscale not in DOWNSCALE_FACTORS:
        raise CommandError(
            f"--downscale must be one of {', '.join(map(str, DOWNSCALE_FACTORS))}, got {downscale}"
        )
    with operator_input():
        pixel_format = parse_pixel_format(args.pixel_format)
    finishes = {f.value: f for f in WallFinish}
    if args.walls not in finishes:
        raise CommandError(f"--walls must be one of {', '.join(finishes)}, got {args.walls!r}")
    with operator_input():  # its refusals are all about the --out the operator gave
        prepare_output_folder(args.out, force=args.force)
    rig = scaled_rig(studio_rig(cameras, fisheye=args.fisheye), downscale)
    scene = simulate_scene(
        frames, n_animals=animals, seed=seed, enclosure=Enclosure(finish=finishes[args.walls])
    )
    with progress_bar(frames * cameras, "rendering", unit="image", quiet=args.quiet) as bar:
        summary = export_scene(
            scene, rig, args.out, pixel_format=pixel_format, overlay=args.overlay,
            progress=bar.update,
        )
    width, height = rig[0].size
    print(
        f"wrote {summary.frames} frames x {summary.cameras} cameras ({width}x{height} {pixel_format.value}) "
        f"to {args.out} in {summary.seconds:.1f} s ({summary.frames_per_second:.1f} frames/s): "
        + ", ".join(summary.written)
    )
    return 0
