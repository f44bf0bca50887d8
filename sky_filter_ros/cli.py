"""``sky-filter``: bag process / play, evaluate, demo.

    sky-filter bag process IN OUT [--topic T] [--params config/sky_filter.yaml] [--skip-bad]
    sky-filter bag play IN [--topic T] [--remap /image] [--rate 1.0] [--loop]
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

from . import parameters
from .features import FeatureError
from .model import ModelError
from .pipeline import SkyFilter


def filter_from_args(args) -> SkyFilter:
    """A SkyFilter from --params (the node's YAML) and --model / --threshold overrides."""
    values = parameters.read_yaml(args.params) if args.params else {}
    if args.model:
        values["model_path"] = args.model
    if args.threshold is not None:
        values["sky_threshold"] = args.threshold
    base = SkyFilter.load(values.get("model_path") or None)
    settings = parameters.filter_settings(
        {k: v for k, v in values.items() if k != "model_path"},
        base.model.operating_threshold)
    return base.reconfigure(settings)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", help="the node's parameter YAML (e.g. config/sky_filter.yaml)")
    p.add_argument("--model", help="model file (default: the shipped one, or model_path)")
    p.add_argument("--threshold", type=float, help="sky_threshold override")


def cmd_bag_process(args) -> int:
    from . import bag

    summary = bag.process(args.input, args.output, filter_from_args(args), topic=args.topic,
                          namespace=args.namespace, copy=not args.no_copy,
                          skip_bad=args.skip_bad, storage=args.storage,
                          debug_image=not args.no_debug_image, overwrite=args.overwrite,
                          progress=not args.quiet, jobs=args.jobs)
    print(f"wrote {args.output}: {summary.text()}")
    return 0


def cmd_bag_play(args) -> int:
    from . import bag, local_dds

    local_dds.apply()
    sent = bag.play(args.input, topic=args.topic, remap=args.remap, rate=args.rate,
                    loop=args.loop)
    print(f"published {sent} frames")
    return 0


def cmd_evaluate(args) -> int:
    from . import datasets, evaluation

    if args.bag:
        if not args.masks:
            raise FeatureError("--bag needs --masks (a folder of sky masks named by frame)")
        items = datasets.bag_frames(args.bag, args.masks, args.topic)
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
            raise FeatureError("the model file records no validation groups")
        fit_items = [i for i in items if f"{i.source}/{i.group}" not in groups]
        items = [i for i in items if f"{i.source}/{i.group}" in groups]
        print(f"evaluating on the model's validation groups {sorted(groups)} ({len(items)} "
              f"images); static mask fitted on the other {len(fit_items)} images")
    summary = evaluation.evaluate(sky_filter, items, Path(args.out) if args.out else None,
                                  fit_items)
    print(evaluation.table(summary))
    print(f"static mask region per source: {json.dumps(summary['static_mask_fractions'])} "
          f"(chosen on {summary['static_mask_fit_on']}); ms per frame: "
          f"{json.dumps({k: round(v, 1) for k, v in summary['ms_per_frame'].items()})}")
    if args.out:
        print(f"summary and overlays in {args.out}")
    return 0


def cmd_make_sample_bag(args) -> int:
    from . import sample_bag

    path = sample_bag.write(Path(args.output), storage=args.storage, rate_hz=args.rate,
                            repeat=args.repeat, compressed=args.compressed)
    print(f"wrote {path}")
    return 0


def cmd_demo(args) -> int:
    from . import demo

    return demo.run(Path(args.out), rate_hz=args.rate)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sky-filter", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    bag_p = sub.add_parser("bag", help="process or play rosbag2 files")
    bag_sub = bag_p.add_subparsers(dest="bag_command", required=True)

    p = bag_sub.add_parser("process", help="IN bag -> OUT bag with the filter's outputs")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--topic", help="image topic (default: the first Image/CompressedImage one)")
    p.add_argument("--namespace", default="sky_filter", help="output topics' namespace")
    p.add_argument("--no-copy", action="store_true", help="do not copy the input topics")
    p.add_argument("--no-debug-image", action="store_true")
    p.add_argument("--skip-bad", action="store_true", help="count bad messages and go on")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="frames processed at once, on threads (default: the cores)")
    p.add_argument("--quiet", action="store_true")
    _common(p)
    p.set_defaults(func=cmd_bag_process)

    p = bag_sub.add_parser("play", help="publish a bag's image topic over DDS")
    p.add_argument("input")
    p.add_argument("--topic")
    p.add_argument("--remap", help="publish on this topic instead of the recorded one")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--loop", action="store_true")
    p.set_defaults(func=cmd_bag_play)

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
    _common(p)
    p.set_defaults(func=cmd_evaluate)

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
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "evaluate" and not args.data and not args.bag:
        print("sky-filter evaluate: give DATA or --bag with --masks", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except (FeatureError, ModelError, OSError) as exc:
        print(f"sky-filter: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # BagError and friends
        print(f"sky-filter: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
