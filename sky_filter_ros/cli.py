"""``sky-filter``: bag process / play, evaluate, demo.

The command line is the one module above both sides of the package: it reaches the ROS side
(``ros/``: bags, DDS) and the evaluation side (``evaluation/``), which never import each other.
Every filter setting of the node is also an option here (``--orb.n_features 1000``), generated
from the same declarations as the node's parameters.

    sky-filter bag process IN OUT [--topic T] [--params config/sky_filter.yaml] [--skip-bad]
    sky-filter bag play IN [--topic T] [--remap /image] [--rate 1.0] [--loop] [--delay 1.0]
    sky-filter bag export-frames IN OUT [--count 10] [--topic T]   frames to label, as PNG
    sky-filter evaluate DATA [--out DIR]     (DATA like shared/data; or --bag B --masks DIR)
    sky-filter make-sample-bag OUT                a small bag of the committed fisheye samples
    sky-filter demo [--out out/demo]              the live node on the samples, over DDS
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from sky_filter_ros import process_memory
from sky_filter_ros.errors import BagError, DatasetError, ModelError, SkyFilterError
from sky_filter_ros.filter.pipeline import SkyFilter
from sky_filter_ros.settings import parameters
from sky_filter_ros.settings.spec import Spec

#: short names kept for the two options people type most
_ALIASES = {"sky_threshold": ["--threshold"]}


def _parse_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("true", "1", "yes", "on"):
        return True
    if lowered in ("false", "0", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r} is not true or false")


def _option_type(spec: Spec) -> Any:
    return _parse_bool if spec.type is bool else spec.type


def _add_filter_options(p: argparse.ArgumentParser) -> None:
    """--params plus one option per filter parameter (the node's read-only QoS ones aside)."""
    p.add_argument("--params", help="the node's parameter YAML (e.g. config/sky_filter.yaml); "
                   "options below override it")
    group = p.add_argument_group("filter parameters (as the node's; default: --params, else "
                                 "the node's default)")
    for spec in parameters.SPECS:
        if spec.read_only:
            continue
        accepted = spec.range_text()
        group.add_argument(f"--{spec.name}", *_ALIASES.get(spec.name, []), dest=f"p:{spec.name}",
                           type=_option_type(spec), metavar=spec.type.__name__.upper(),
                           help=spec.description + (f" [{accepted}]" if accepted else ""))


def filter_from_args(args: argparse.Namespace, input_kind: str = "colour") -> SkyFilter:
    """The SkyFilter of --params and the parameter options, built as the node builds its own
    (``input_kind``: the frames ``model: auto`` chooses for)."""
    values = parameters.read_yaml(args.params) if args.params else {}
    for key, value in vars(args).items():
        if key.startswith("p:") and value is not None:
            values[key[2:]] = value
    sky_filter = parameters.build_filter(values, input_kind=input_kind)
    parameters.apply_opencv_threads(values)
    return sky_filter


def cmd_bag_process(args: argparse.Namespace) -> int:
    from sky_filter_ros.ros import bag

    options = bag.ProcessOptions(topic=args.topic, namespace=args.namespace,
                                 copy=not args.no_copy, skip_bad=args.skip_bad,
                                 storage=args.storage, debug_image=not args.no_debug_image,
                                 overwrite=args.overwrite, progress=not args.quiet,
                                 jobs=args.jobs, masks=args.masks,
                                 image_masked=args.image_masked)
    # model: auto as the node runs it: the mono model for a bag of greyscale frames
    sky_filter = filter_from_args(args, bag.input_kind(args.input, args.topic))
    summary = bag.process(args.input, args.output, sky_filter, options)
    print(f"wrote {args.output}: {summary.text()}")
    return 0


def cmd_bag_play(args: argparse.Namespace) -> int:
    from sky_filter_ros.ros import bag, local_dds

    local_dds.apply()
    sent = bag.play(args.input, topic=args.topic, remap=args.remap, rate=args.rate,
                    delay=args.delay,
                    loop=args.loop)
    print(f"published {sent} frames")
    return 0


def cmd_bag_export_frames(args: argparse.Namespace) -> int:
    from sky_filter_ros.ros import bag

    summary = bag.export_frames(args.input, args.output, count=args.count, topic=args.topic,
                                name=args.name)
    print(f"{args.output}/images: {summary.text()}")
    if summary.written or summary.already_there:
        print(f"next: a sky mask of each as {args.output}/sky_masks/<the image's name>.png "
              f"(255 = sky), then `sky-filter-train run <DATA> {args.output} ...` "
              f"(docs/training-your-own-camera.md) or `sky-filter evaluate {args.output}`")
    return 0


def _bag_images(bag_path: str, topic: str | None) -> Any:
    """(stamp, image) of a bag's image topic, decoded here so that evaluation needs no ROS."""
    from sky_filter_ros.ros import bag
    from sky_filter_ros.ros.messages import image_conversion

    for stamp, msg, compressed in bag.frames(bag_path, topic):
        yield stamp, image_conversion.message_to_array(msg, compressed, 100_000_000)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from sky_filter_training.evaluation import datasets, evaluate
    from sky_filter_training.evaluation.degrade import Degradation

    degradation = Degradation.parse(args.degrade) if args.degrade else None
    if args.bag:
        items: list[Any] = datasets.bag_frames(_bag_images(args.bag, args.topic), args.masks,
                                               Path(args.bag).name)
    else:
        items = datasets.open_any(args.data).items
    if args.limit_per_source:
        items = [i for s in sorted({i.source for i in items})
                 for i in [j for j in items if j.source == s][:args.limit_per_source]]
    fit_items = datasets.open_any(args.baseline_fit).items if args.baseline_fit else None
    sky_filter = filter_from_args(args)
    if args.model_split:
        groups = set(sky_filter.model.metadata.get("validation", {}).get("groups", []))
        if not groups:
            raise ModelError("the model file records no validation groups")
        fit_items = [i for i in items if f"{i.source}/{i.group}" not in groups]
        items = [i for i in items if f"{i.source}/{i.group}" in groups]
        print(f"evaluating on the model's validation groups {sorted(groups)} ({len(items)} "
              f"images); static mask fitted on the other {len(fit_items)} images")
    # by default the masks are read the way the model learnt them (recorded in its file)
    convention = args.label_convention or sky_filter.model.label_convention
    summary = evaluate.evaluate(sky_filter, items, Path(args.out) if args.out else None,
                                fit_items, convention, args.mono, degradation)
    print(f"label convention: {convention}; input: {summary['input']}")
    print(evaluate.table(summary))
    print(evaluate.trade_off_table(summary))
    print(f"static mask region per source: {json.dumps(summary['static_mask_fractions'])} "
          f"(chosen on {summary['static_mask_fit_on']}); ms per frame: "
          f"{json.dumps({k: round(v, 1) for k, v in summary['ms_per_frame'].items()})}")
    if args.dense_mask:
        masks = evaluate.evaluate_masks(sky_filter, items, args.mono, degradation)
        print("dense mask: ORB detecting with ~/mask; sky share / non-sky found outside and "
              f"inside the {evaluate.mask_scoring.BAND_PX} px band around the true sky boundary")
        print(evaluate.mask_table(masks))
        if args.out:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            (Path(args.out) / "dense_mask.json").write_text(json.dumps(masks, indent=2))
    if args.out:
        print(f"summary and overlays in {args.out}")
    return 0


def _stamp(stem: str, index: int) -> float:
    """A frame's time in seconds: its file name when that is a number (seconds, or nanoseconds
    as TUM-VI and EuRoC name their frames), else its index."""
    try:
        value = float(stem)
    except ValueError:
        return float(index)
    return value / 1e9 if value > 1e12 else value


def _pose_eval_sequences(args: argparse.Namespace) -> dict[str, list[Any]]:
    """Frames in time order per sequence: a bag's topic, or each group of a data folder."""
    import cv2

    from sky_filter_training.evaluation import datasets, pose_eval

    if args.bag:
        return {Path(args.bag).name: [pose_eval.Frame(str(stamp), stamp / 1e9, image)
                                      for stamp, image in _bag_images(args.bag, args.topic)]}
    folder = Path(args.data)
    if folder.is_dir() and not datasets.is_labelled(folder):  # plain images in time order
        frames = []
        for index, path in enumerate(datasets.images_in(folder)[:args.limit or None]):
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                raise DatasetError(f"{path}: unreadable image")
            frames.append(pose_eval.Frame(path.name, _stamp(path.stem, index), image))
        return {folder.name: frames}
    groups: dict[str, list[datasets.LabelledImage]] = {}
    for item in sorted(datasets.open_any(args.data).items, key=lambda i: i.image_id):
        if (not args.source or item.source == args.source) and \
                (not args.group or item.group == args.group):
            groups.setdefault(f"{item.source}/{item.group}", []).append(item)
    sequences = {}
    for key, items in groups.items():
        frames = []
        for index, item in enumerate(items[:args.limit or None]):
            image, sky, void = item.load()
            frames.append(pose_eval.Frame(item.image_id, _stamp(item.image_path.stem, index),
                                          image, sky, void))
        sequences[key] = frames
    return sequences


def cmd_pose_eval(args: argparse.Namespace) -> int:
    from sky_filter_training.evaluation import pose_eval

    sky_filter = filter_from_args(args)
    camera = pose_eval.Camera.from_yaml(args.camera) if args.camera else None
    poses = pose_eval.read_tum(args.poses) if args.poses else None
    results = []
    for key, frames in _pose_eval_sequences(args).items():
        if len(frames) <= args.step:
            continue
        per_sequence = sky_filter.reconfigure()  # its own field of view: a camera of its own
        cam = camera or pose_eval.Camera.from_fov(per_sequence.field_of_view(frames[0].image),
                                                  args.field_deg)
        print(f"{key}: {len(frames)} frames, camera {cam.model} f={cam.fx:.1f} "
              f"c=({cam.cx:.1f}, {cam.cy:.1f})")
        results += pose_eval.evaluate_pairs(per_sequence, frames, cam, args.step, poses,
                                            args.static_camera, args.static_fraction)
    if not results:
        raise DatasetError("no frame pairs to evaluate")
    summary = pose_eval.summarise(results)
    print(pose_eval.table(summary))
    if args.out:
        pose_eval.write_outputs(Path(args.out), results, summary)
        print(f"pairs.csv, summary.md and rotation_error_cdf.png in {args.out}")
    return 0


def cmd_make_sample_bag(args: argparse.Namespace) -> int:
    from sky_filter_ros.ros import sample_bag

    path = sample_bag.write(Path(args.output), storage=args.storage, rate_hz=args.rate,
                            repeat=args.repeat, compressed=args.compressed)
    print(f"wrote {path}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from sky_filter_ros.ros import demo

    return demo.run(Path(args.out), rate_hz=args.rate,
                    images=[Path(p) for p in args.images] if args.images else None)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sky-filter", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    bag_p = sub.add_parser("bag", help="process, play or export frames of rosbag2 files")
    bag_sub = bag_p.add_subparsers(dest="bag_command", required=True)

    p = bag_sub.add_parser("process", help="IN bag -> OUT bag with the filter's outputs")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--topic", help="image topic (default: the first Image/CompressedImage one)")
    p.add_argument("--namespace", default="sky_filter", help="output topics' namespace")
    p.add_argument("--no-copy", action="store_true", help="do not copy the input topics")
    p.add_argument("--no-debug-image", action="store_true")
    p.add_argument("--masks", action="store_true",
                   help="also write <namespace>/mask and <namespace>/ignore_mask (mono8)")
    p.add_argument("--image-masked", action="store_true",
                   help="also write <namespace>/image_masked and the image's camera_info "
                   "relayed as <namespace>/camera_info")
    p.add_argument("--skip-bad", action="store_true", help="count bad messages and go on")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="frames processed at once, on threads (default: the cores)")
    p.add_argument("--quiet", action="store_true")
    _add_filter_options(p)
    p.set_defaults(func=cmd_bag_process)

    p = bag_sub.add_parser("play", help="publish a bag's image topic over DDS")
    p.add_argument("input")
    p.add_argument("--topic")
    p.add_argument("--remap", help="publish on this topic instead of the recorded one")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--loop", action="store_true")
    p.add_argument("--delay", type=float, default=1.0,
                   help="seconds between seeing a subscriber and the first frame, so that "
                   "a best-effort subscriber has matched the player (default 1.0)")
    p.set_defaults(func=cmd_bag_play)

    p = bag_sub.add_parser("export-frames", help="frames spread over a bag, as PNG to label")
    p.add_argument("input")
    p.add_argument("output", help="folder: frames go to OUTPUT/images/ (a training source)")
    p.add_argument("--count", type=int, default=10, help="frames, evenly spaced (default 10)")
    p.add_argument("--topic", help="image topic (default: the first Image/CompressedImage one)")
    p.add_argument("--name", help="file name prefix, the recording's group in training "
                   "(default: the bag's folder name)")
    p.set_defaults(func=cmd_bag_export_frames)

    p = sub.add_parser("evaluate", help="score the filter and baselines on labelled images")
    p.add_argument("data", nargs="?", help="manifest.tsv, a folder with one, or a mask folder")
    p.add_argument("--bag", help="evaluate a bag's frames instead (with --masks)")
    p.add_argument("--masks", help="sky masks of the bag's frames: <stamp ns>.png or <index>.png")
    p.add_argument("--topic")
    p.add_argument("--out", help="folder for summary.json and overlay PNGs")
    p.add_argument("--baseline-fit", help="data to choose the static mask on (default: DATA)")
    p.add_argument("--model-split", action="store_true",
                   help="evaluate on the validation groups the model file records, and fit the "
                   "static mask on the other images of DATA")
    p.add_argument("--limit-per-source", type=int, default=0)
    p.add_argument("--label-convention", choices=["as-labelled", "tree"], default=None,
                   help="tree: score against masks relabelled as CamVid and ADE20K label trees "
                   "(sky seen through a crown or between branches counts as tree); default: "
                   "the convention the model was trained in (recorded in its file)")
    p.add_argument("--mono", action="store_true",
                   help="feed every frame as a greyscale camera gives it (mono8): what a "
                   "monochrome camera gets from the colour-trained model")
    p.add_argument("--degrade", help="blur every frame first: gauss:SIGMA, motion:LENGTH or "
                   "random-blur (docs/accuracy.md: blurred frames); the masks stay as they are")
    p.add_argument("--dense-mask", action="store_true",
                   help="also judge the dense mask (~/mask) as a SLAM front end uses it")
    _add_filter_options(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("pose-eval", help="relative pose error with and without sky keypoints")
    p.add_argument("data", nargs="?", help="images in time order: a labelled data folder "
                   "(manifest / images + sky_masks) or a folder of images")
    p.add_argument("--bag", help="a bag's image topic instead")
    p.add_argument("--topic")
    p.add_argument("--source", help="only this source of DATA")
    p.add_argument("--group", help="only this group of DATA (pairs never cross groups)")
    p.add_argument("--limit", type=int, default=0, help="frames per group (0: all)")
    p.add_argument("--step", type=int, default=1, help="pairs (k, k + step)")
    p.add_argument("--camera", help="camera YAML: model (equidistant, fisheye, pinhole), fx, "
                   "fy, cx, cy, distortion; default: equidistant from the lens circle")
    p.add_argument("--field-deg", type=float, default=180.0,
                   help="field of view of the lens circle for the default camera")
    truth = p.add_mutually_exclusive_group()
    truth.add_argument("--poses", help="ground-truth poses, TUM format (t tx ty tz qx qy qz qw)")
    truth.add_argument("--static-camera", action="store_true",
                       help="the camera stands still: any estimated rotation is an error")
    p.add_argument("--static-fraction", type=float, default=0.85,
                   help="static-mask baseline: sky within this share of the lens radius "
                   "(or of the height, from the top, without a lens circle)")
    p.add_argument("--out", help="folder for pairs.csv, summary.md and the error CDF")
    _add_filter_options(p)
    p.set_defaults(func=cmd_pose_eval)

    p = sub.add_parser("make-sample-bag", help="a small bag of the committed fisheye samples")
    p.add_argument("output")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    p.add_argument("--rate", type=float, default=5.0, help="frames per second in the bag")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--compressed", action="store_true", help="CompressedImage (JPEG) frames")
    p.set_defaults(func=cmd_make_sample_bag)

    p = sub.add_parser("demo", help="the live node over DDS on the committed fisheye frames")
    p.add_argument("--out", default="out/demo", help="folder for the overlay PNGs")
    p.add_argument("--rate", type=float, default=2.0, help="replay rate, frames per second")
    p.add_argument("--images", nargs="+", metavar="IMAGE",
                   help="replay these image files instead of the samples (one camera)")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    process_memory.reuse_frame_buffers()  # bag replay makes frame-sized buffers too
    if args.command == "evaluate" and not args.data and not args.bag:
        parser.error("evaluate: give DATA or --bag with --masks")
    if args.command == "pose-eval" and not args.data and not args.bag:
        parser.error("pose-eval: give DATA or --bag")
    if args.command == "evaluate" and args.bag and not args.masks:
        parser.error("evaluate: --bag needs --masks (a folder of sky masks named by frame)")
    try:
        return int(args.func(args))
    except BagError as exc:
        print(f"sky-filter: error: {exc}", file=sys.stderr)
        return 1
    except (SkyFilterError, OSError) as exc:  # settings, model, data set, file system
        print(f"sky-filter: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] not in ("sky_filter_training", "sklearn"):
            raise
        print(f"sky-filter {args.command}: scoring against labelled masks lives with training "
              f"and needs the sky_filter_training package and scikit-learn ({exc.name} is not "
              "installed): on a workstation, scripts/setup.sh installs both; a robot needs "
              "neither to run the node or the bag tools", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
