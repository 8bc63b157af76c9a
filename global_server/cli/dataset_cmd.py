"""``oms dataset STEP``: training data from few annotations (docs/dataset.md).

keyframes -> propose -> (annotators label the crops) -> import -> verify -> propagate ->
export; then ``oms model train --data DIR``. Every step reads and writes files, so a
step can be rerun (after corrections) without redoing the ones before it.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from global_server.cli.errors import CommandError, operator_input

# Options several steps take, spelled once: (metavar, help); each is a required path.
_SHARED_OPTIONS = {
    "--frames": ("DIR", "FRAMES/<camera>/<index>.png"),
    "--calibration": ("TOML", "the rig's calibration file"),
    "--annotations": ("JSON", "from the import step; several: a first round and its follow-ups"),
}


def _shared_options(parser: argparse.ArgumentParser, *options: str) -> None:
    for option in options:
        metavar, text = _SHARED_OPTIONS[option]
        many = {"nargs": "+"} if option == "--annotations" else {}
        parser.add_argument(
            option, required=True, type=pathlib.Path, metavar=metavar, help=text, **many
        )


def _out_option(parser: argparse.ArgumentParser, metavar: str, text: str) -> None:
    parser.add_argument("--out", required=True, type=pathlib.Path, metavar=metavar, help=text)


def _threshold_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threshold-mrad",
        default=None,
        help="flag threshold, milliradians (pixels at f = 1000 px; default 12.5)",
    )
    parser.add_argument(
        "--no-pair-flags",
        action="store_true",
        help="leave a disagreeing two-view pair unverifiable instead of flagging both (reason 'pair disagrees')",
    )
    parser.add_argument(
        "--no-skeleton-prior",
        action="store_true",
        help="no bone-length prior (measured on the verified landmarks of the set; "
        "it checks the 1-2 view landmarks and joins the leave-one-out fits)",
    )
    parser.add_argument(
        "--bone-sigmas",
        default=None,
        metavar="K",
        help="skeleton prior's tolerance: robust standard deviations of the measured bone lengths (default 4)",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "dataset",
        help="training data from few annotations: keyframes, proposals, import, verify, follow-up, propagate, export",
        description="Build a pose-model training set from a few annotated views (see docs/dataset.md).",
    )
    steps = parser.add_subparsers(dest="dataset_command", metavar="STEP")
    steps.required = True
    path = pathlib.Path

    p = steps.add_parser("keyframes", help="pick keyframes where the animal's 3D centre moved most")
    _shared_options(p, "--frames", "--calibration")
    p.add_argument(
        "--background", type=path, metavar="DIR", help="frames of the empty enclosure, same layout"
    )
    p.add_argument("--count", help="number of keyframes")
    p.add_argument("--ratio", help="keyframes as a share of the frames (0..1]")
    p.add_argument("--animals", default="1", help="1 or 2")
    p.add_argument("--fps", default="30", help="frame rate, for speeds in m/s")
    _out_option(p, "JSON", "keyframes file to write")
    p.set_defaults(func=run_keyframes)

    p = steps.add_parser(
        "propose", help="write the annotation task: crops of 3-4 views per keyframe"
    )
    p.add_argument(
        "--keyframes", required=True, type=path, metavar="JSON", help="from the keyframes step"
    )
    _shared_options(p, "--frames", "--calibration")
    p.add_argument("--views", default="4", help="views per keyframe (2..cameras)")
    _out_option(p, "DIR", "task folder: task.json, images/")
    p.set_defaults(func=run_propose)

    p = steps.add_parser(
        "import", help="COCO keypoints JSON or DeepLabCut CSV back to full-frame pixels"
    )
    p.add_argument(
        "--task", required=True, type=path, metavar="DIR", help="the annotation task folder"
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--coco", type=path, metavar="JSON", help="COCO keypoints file")
    source.add_argument("--dlc", type=path, metavar="CSV", help="DeepLabCut CollectedData CSV")
    _out_option(p, "JSON", "annotations file to write")
    p.set_defaults(func=run_import)

    p = steps.add_parser(
        "verify", help="leave-one-out reprojection check; report, overlays, corrections"
    )
    _shared_options(p, "--annotations", "--calibration")
    p.add_argument("--task", type=path, metavar="DIR", help="draw overlays of flagged crops")
    _threshold_option(p)
    _out_option(p, "DIR", "report folder (csv, overlays, corrections)")
    p.set_defaults(func=run_verify)

    p = steps.add_parser(
        "follow-up",
        help="ask for more views of the landmarks verification could not test (< 3 views)",
    )
    _shared_options(p, "--annotations", "--calibration", "--frames")
    _threshold_option(p)
    p.add_argument("--spare", default="1", help="views asked beyond the 3 needed (default 1)")
    _out_option(p, "DIR", "follow-up task folder: task.json, images/")
    p.set_defaults(func=run_followup)

    p = steps.add_parser(
        "propagate", help="project verified 3D landmarks into every view that sees them"
    )
    _shared_options(p, "--annotations", "--calibration")
    p.add_argument(
        "--verification", required=True, type=path, metavar="DIR", help="the verify step's folder"
    )
    p.add_argument(
        "--verified-only",
        action="store_true",
        help="leave out the unverifiable annotations (fewer than 3 views) too",
    )
    _out_option(p, "NPZ", "labels file to write")
    p.set_defaults(func=run_propagate)

    p = steps.add_parser("export", help="crops, labels and visibility in the training-set format")
    p.add_argument(
        "--labels", required=True, type=path, metavar="NPZ", help="from the propagate step"
    )
    _shared_options(p, "--frames")
    p.add_argument("--crop-size", default="128", help="crop side in pixels (multiple of 8)")
    p.add_argument("--no-augment", action="store_true", help="leave out the nine augmentations")
    _out_option(p, "DIR", "training set folder")
    p.set_defaults(func=run_export)


def _number(text: str, option: str, kind=int, minimum=None):
    try:
        value = kind(text)
    except (TypeError, ValueError):
        raise CommandError(f"{option} must be a number, got {text!r}") from None
    if minimum is not None and value < minimum:
        raise CommandError(f"{option} must be >= {minimum}, got {text!r}")
    return value


def _rig(path: pathlib.Path):
    from inference.geometry.rig import Rig

    if not path.is_file():
        raise CommandError(f"calibration file {path} does not exist")
    return Rig.load(path)


def _frames(path: pathlib.Path):
    from inference.dataset.frames import FrameFolder

    with operator_input():
        return FrameFolder(path)


def run_keyframes(args: argparse.Namespace) -> int:
    from inference.dataset.keyframes import centre_speed, centre_track, select_keyframes

    if (args.count is None) == (args.ratio is None):
        raise CommandError("give one of --count and --ratio")
    animals = _number(args.animals, "--animals", int, 1)
    fps = _number(args.fps, "--fps", float, 1e-3)
    rig = _rig(args.calibration)
    folder = _frames(args.frames)
    background = _frames(args.background) if args.background else None
    from inference.dataset.frames import FrameSequence

    with operator_input():
        indices = folder.indices(rig.names[0])
        for camera in rig.names[1:]:
            if folder.indices(camera) != indices:
                raise CommandError(
                    f"{args.frames}: camera {camera!r} has other frames than {rig.names[0]!r}"
                )
        views = [FrameSequence(folder, c, indices) for c in rig.names]
        backs = None
        if background is not None:
            backs = [FrameSequence(background, c, background.indices(c)) for c in rig.names]
        track = centre_track(views, rig, backs, n_animals=animals)
        speed = centre_speed(track.centres, fps)
        count = None if args.count is None else _number(args.count, "--count", int, 1)
        ratio = None if args.ratio is None else _number(args.ratio, "--ratio", float)
        chosen = select_keyframes(speed, count=count, ratio=ratio)
    doc = {
        "format": "oms-keyframes", "version": 1, "frames": [indices[k] for k in chosen],
        "centres": [[None if not np.isfinite(v) else float(v) for v in track.centres[k].mean(axis=0)] for k in chosen],
        "speed_m_s": [float(speed[k]) for k in chosen],
        "seen": [[bool(np.isfinite(c).all()) for c in track.centroids[k, :, 0]] for k in chosen],
        "cameras": rig.names, "sequence_frames": len(indices),
    }  # fmt: skip
    args.out.write_text(json.dumps(doc) + "\n")
    print(f"{len(chosen)} keyframes of {len(indices)} frames -> {args.out}")
    return 0


def _keyframes(path: pathlib.Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError) as exc:
        raise CommandError(f"{path}: not a keyframes file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != "oms-keyframes":
        raise CommandError(f"{path}: format must be 'oms-keyframes'")
    return doc


def run_propose(args: argparse.Namespace) -> int:
    from inference.dataset.proposals import write_annotation_task

    doc = _keyframes(args.keyframes)
    rig = _rig(args.calibration)
    views = _number(args.views, "--views", int, 2)
    if doc.get("cameras") != rig.names:
        raise CommandError(f"{args.keyframes}: its cameras differ from those of {args.calibration}")
    centres = np.array(
        [[np.nan if v is None else v for v in c] for c in doc["centres"]], float
    ).reshape(-1, 3)
    with operator_input():
        images = write_annotation_task(args.out, np.array(doc["frames"]), centres, rig, _frames(args.frames),
                                       n_views=views, seen=np.array(doc["seen"], bool))  # fmt: skip
    print(f"{len(images)} crops of {len(doc['frames'])} keyframes -> {args.out}")
    return 0


def run_import(args: argparse.Namespace) -> int:
    from inference.dataset.annotations import import_coco, import_dlc
    from inference.dataset.proposals import load_task

    with operator_input():
        task = load_task(args.task)
        annotations = import_coco(args.coco, task) if args.coco else import_dlc(args.dlc, task)
    annotations.save(args.out)
    labelled = int(np.isfinite(annotations.points[..., 0]).sum())
    print(f"{len(annotations.frames)} images, {labelled} landmarks -> {args.out}")
    return 0


def _annotations(paths: list[pathlib.Path]):
    from inference.dataset.annotations import Annotations, merge_annotations

    with operator_input():
        return merge_annotations([(Annotations.load(p), str(p)) for p in paths])


def _threshold(args: argparse.Namespace) -> float:
    from inference.dataset.verification import DEFAULT_THRESHOLD_MRAD

    if args.threshold_mrad is None:
        return DEFAULT_THRESHOLD_MRAD
    return _number(args.threshold_mrad, "--threshold-mrad", float, 1e-6)


def _verify_options(args: argparse.Namespace) -> dict:
    """verify_annotations' keyword arguments from the options of _threshold_option."""
    from inference.dataset.skeleton_prior import DEFAULT_BONE_SIGMAS
    from inference.geometry.skeleton import MACAQUE

    sigmas = DEFAULT_BONE_SIGMAS
    if args.bone_sigmas is not None:
        sigmas = _number(args.bone_sigmas, "--bone-sigmas", float)
        if not (np.isfinite(sigmas) and sigmas > 0):
            raise CommandError(f"--bone-sigmas must be a number > 0, got {args.bone_sigmas!r}")
        if args.no_skeleton_prior:
            raise CommandError("--bone-sigmas has no effect with --no-skeleton-prior")
    return {
        "threshold_mrad": _threshold(args),
        "flag_pairs": not args.no_pair_flags,
        "skeleton": None if args.no_skeleton_prior else MACAQUE,
        "bone_sigmas": sigmas,
    }


def run_verify(args: argparse.Namespace) -> int:
    from inference.dataset.overlays import write_overlays
    from inference.dataset.proposals import load_task
    from inference.dataset.verification import (
        corrections_template,
        summary,
        verify_annotations,
        write_report,
    )

    options = _verify_options(args)
    rig = _rig(args.calibration)
    annotations = _annotations(args.annotations)
    with operator_input():
        verification = verify_annotations(annotations, rig, **options)
        task = load_task(args.task) if args.task else None
    args.out.mkdir(parents=True, exist_ok=True)
    rows = write_report(args.out / "verification.csv", annotations, verification)
    np.save(args.out / "flags.npy", verification.flagged)
    np.save(args.out / "status.npy", verification.status)
    counts = summary(verification)
    settings = {k: v for k, v in options.items() if k != "skeleton"}
    settings["skeleton_prior"] = options["skeleton"] is not None
    (args.out / "summary.json").write_text(json.dumps({**settings, **counts}, indent=1) + "\n")
    corrections = args.out / "corrections.json"
    if corrections.exists():
        print(f"kept the existing {corrections} (delete it to start the corrections afresh)")
    else:
        corrections.write_text(
            json.dumps(corrections_template(annotations, verification), indent=1) + "\n"
        )
    drawn = (
        write_overlays(args.out / "overlays", args.task, task, annotations, verification)
        if task
        else 0
    )
    print(
        f"{counts['flagged']} of {rows} annotations flagged, {counts['unverifiable']} unverifiable "
        f"(fewer than 3 views: 'oms dataset follow-up' asks for more), {counts['verified']} verified; "
        f"report, {drawn} overlays -> {args.out}"
    )
    return 0


def run_followup(args: argparse.Namespace) -> int:
    from inference.dataset.followup import propose_followup
    from inference.dataset.proposals import write_task
    from inference.dataset.verification import verify_annotations

    options = _verify_options(args)
    spare = _number(args.spare, "--spare", int, 0)
    if (args.out / "task.json").exists():
        raise CommandError(f"{args.out} holds an annotation task already; pick another --out")
    rig = _rig(args.calibration)
    annotations = _annotations(args.annotations)
    with operator_input():
        verification = verify_annotations(annotations, rig, **options)
        requests = propose_followup(annotations, verification, rig, spare=spare)
    unverifiable = int(verification.unverifiable.sum())
    if not requests:
        print(
            f"nothing to ask for: {unverifiable} annotations unverifiable, no camera left that sees them"
        )
        return 0
    crops = [(r.frame, r.camera, r.crop, r.landmarks) for r in requests]
    with operator_input():
        write_task(args.out, crops, _frames(args.frames), round_=2)
    asked = sum(len(r.landmarks) for r in requests)
    print(
        f"{unverifiable} annotations unverifiable; asking for {asked} landmarks in {len(requests)} "
        f"crops -> {args.out} (import them, then verify all the annotation files together)"
    )
    return 0


def run_propagate(args: argparse.Namespace) -> int:
    from inference.dataset.propagation import amplification, propagate
    from inference.dataset.verification import apply_corrections, load_corrections

    rig = _rig(args.calibration)
    flags_path = args.verification / "flags.npy"
    if not flags_path.is_file():
        raise CommandError(
            f"{args.verification}: no flags.npy; run 'oms dataset verify --out {args.verification}' first"
        )
    annotations = _annotations(args.annotations)
    with operator_input():
        flags = np.load(flags_path)
        if flags.shape != annotations.points.shape[:2]:
            names = " ".join(map(str, args.annotations))
            raise ValueError(f"{flags_path} is of other annotations than {names}; verify again")
        corrections = load_corrections(args.verification / "corrections.json")
        if args.verified_only:
            status_path = args.verification / "status.npy"
            if not status_path.is_file():
                raise ValueError(f"{status_path}: missing (verified before statuses); verify again")
            # a correction may still keep or move one of them: it is the annotator's call
            flags = flags | (np.load(status_path) == "unverifiable")
        kept = apply_corrections(
            annotations, flags, corrections, str(args.verification / "corrections.json")
        )
        labels = propagate(kept, rig)
    labels.save(args.out)
    print(json.dumps(amplification(labels)))
    return 0


def run_export(args: argparse.Namespace) -> int:
    from inference.dataset.propagation import Labels
    from inference.dataset.training_export import write_label_training_set

    size = _number(args.crop_size, "--crop-size", int, 8)
    with operator_input():
        labels = Labels.load(args.labels)
        manifest = write_label_training_set(args.out, labels, _frames(args.frames), crop_size=size,
                                            augment_crops=not args.no_augment)  # fmt: skip
    total = sum(s["count"] for s in manifest["shards"])
    print(
        f"{total} crops of {size} px -> {args.out} (train with: oms model train --data {args.out})"
    )
    return 0
