"""``oms sim``: the simulated studio. ``oms sim render`` writes frames, calibration and ground
truth; ``oms sim rig`` writes the rig and calibration files of a studio on this machine."""

from __future__ import annotations

import argparse
import pathlib

from global_server.cli.errors import CommandError
from inference.geometry.studio_rig import studio_rig

DOWNSCALE_FACTORS = (1, 2, 4, 8)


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
        help="number of cameras (>= 2; 62 = the paper's rig)",
    )
    add("--frames", required=True, metavar="F", help="number of frames at 30 Hz (>= 1)")
    add("--seed", default="0", metavar="S", help="scene seed (>= 0); same seed, same bytes")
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

    cameras = _integer(args.cameras, "--cameras", 2)
    hosts = _integer(args.hosts, "--hosts", 1)
    if hosts > cameras:
        raise ValueError(f"--hosts must be at most --cameras ({cameras}), got {hosts}")
    try:
        files = write_sim_rig(
            args.out, cameras, hosts, source=SimSource(args.source), trigger=TriggerDevice(args.trigger),
            scene_seed=_integer(args.seed, "--seed", 0), force=args.force,
        )  # fmt: skip
    except FileExistsError as exc:
        raise CommandError(str(exc)) from None
    print(f"wrote {files.rig_path} ({cameras} cameras on {hosts} hosts) and {files.calibration_path}")
    if files.trigger_link is not None:
        print(
            f"start the trigger emulator first: oms trigger emulate --device {args.trigger} "
            f"--link {files.trigger_link} --wire {files.rig.trigger.wire}"
        )
    return 0


def _integer(value: str, option: str, minimum: int) -> int:
    try:
        number = int(value)
    except ValueError:
        raise ValueError(f"{option} must be an integer >= {minimum}, got {value!r}") from None
    if number < minimum:
        raise ValueError(f"{option} must be an integer >= {minimum}, got {number}")
    return number


def run(args: argparse.Namespace) -> int:
    # The renderer pulls in scipy.spatial (~0.2 s): load it for this command only, not
    # at the start-up of every oms command.
    from acquisition.studio.enclosure import Enclosure, WallFinish
    from acquisition.studio.export import export_scene, prepare_output_folder
    from acquisition.studio.render import parse_pixel_format, scaled_rig
    from acquisition.studio.scene import simulate_scene

    cameras = _integer(args.cameras, "--cameras", 2)
    frames = _integer(args.frames, "--frames", 1)
    seed = _integer(args.seed, "--seed", 0)
    animals = _integer(args.animals, "--animals", 1)
    if animals > 2:
        raise ValueError(f"--animals must be 1 or 2, got {animals}")
    downscale = _integer(args.downscale, "--downscale", 1)
    if downscale not in DOWNSCALE_FACTORS:
        raise ValueError(
            f"--downscale must be one of {', '.join(map(str, DOWNSCALE_FACTORS))}, got {downscale}"
        )
    pixel_format = parse_pixel_format(args.pixel_format)
    finishes = {f.value: f for f in WallFinish}
    if args.walls not in finishes:
        raise ValueError(f"--walls must be one of {', '.join(finishes)}, got {args.walls!r}")
    prepare_output_folder(args.out, force=args.force)
    rig = scaled_rig(studio_rig(cameras, fisheye=args.fisheye), downscale)
    scene = simulate_scene(
        frames, n_animals=animals, seed=seed, enclosure=Enclosure(finish=finishes[args.walls])
    )
    summary = export_scene(scene, rig, args.out, pixel_format=pixel_format, overlay=args.overlay)
    width, height = rig[0].size
    print(
        f"wrote {summary.frames} frames x {summary.cameras} cameras ({width}x{height} {pixel_format.value}) "
        f"to {args.out} in {summary.seconds:.1f} s ({summary.frames_per_second:.1f} frames/s)"
    )
    return 0
