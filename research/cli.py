"""The studies of the training data, apart from the product: ``python -m research STUDY``.

Each study reads a sample store (``sky-filter-train extract`` / ``run --out``) with a model
file's recipe (features, forest, balancing, threshold), repeats its fits over seeds and writes
a Markdown report with its figures as JSON beside it. Nothing here is installed or imported by
``sky_filter_ros`` or ``sky_filter_training``; ``research/README.md`` indexes the studies.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from research.studies import blur, few_shot, forest_size, learning_curve, no_harm  # noqa: E402
from sky_filter_ros.errors import (
    SettingsError,  # noqa: E402
    SkyFilterError,  # noqa: E402
)
from sky_filter_ros.filter.features import column_indices  # noqa: E402
from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH  # noqa: E402
from sky_filter_training import cli as train_cli  # noqa: E402
from sky_filter_training import fit, samples  # noqa: E402


def _model_recipe(args):
    """The model file of ``--model`` and the sample store of ``--out``, refused when their
    label conventions differ: the studies of the training data (few-shot, the learning curve)
    fit with the file's features, forest, balancing and threshold on the store's rows."""
    from sky_filter_ros.filter import model

    loaded = model.load(args.model)
    out = Path(args.out)
    store = samples.load_store(out)  # first: an empty folder is no store, whatever its labels
    stored = train_cli.store_field(out, "label_convention", "as-labelled")
    if stored != loaded.label_convention:
        raise SettingsError(f"{out} is labelled {stored!r}, {args.model} was trained "
                            f"{loaded.label_convention!r}: extract the store in its convention")
    return loaded, store


def _write_study(args, default_name: str, text: str, figures: dict) -> None:
    """A study's Markdown report (``--report``, else OUT/default_name), its figures as JSON
    beside it, and the report on stdout."""
    import json

    path = Path(args.report) if args.report else Path(args.out) / default_name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    path.with_suffix(".json").write_text(json.dumps(figures, indent=1))
    print(text)


def _comma_list(option: str, value: str, parse, words: str) -> tuple:
    try:
        return tuple(parse(v.strip()) for v in value.split(","))
    except ValueError as exc:
        raise SettingsError(f"{option}: {words}, got {value!r}") from exc


def cmd_few_shot(args) -> int:
    loaded, store = _model_recipe(args)
    frames = _comma_list("--frames", args.frames,
                         lambda v: few_shot.ALL if v == "all" else int(v),
                         "comma-separated counts or 'all'")
    meta = loaded.metadata
    threshold = float(meta["operating_threshold"])
    forest = train_cli.fixed_forest(args)
    hyperparameters = (forest.hyperparameters() if forest else dict(meta["hyperparameters"]))
    trials = few_shot.run(store, column_indices(list(meta["feature_names"])),
                          hyperparameters, threshold, frames, seeds=args.seeds,
                          balancing=replace(samples.Balancing.from_dict(
                              meta["training_data"].get("balancing")),
                              small_source_rows=args.small_source_rows), seed=args.seed,
                          split_seed=int(meta["training_data"].get("seed", 0)))
    small_words = (f" (but a source with fewer than {args.small_source_rows} rows of a class "
                   "does not set the equal count)" if args.small_source_rows else "")
    text = (f"# A few labelled frames of a camera: {loaded.model_id}\n\n"
            f"Store {args.out} ({len(store.image_ids)} images); the model file's "
            f"{len(meta['feature_names'])} features and balancing{small_words}, forest "
            f"{hyperparameters}{' (--forest)' if forest else ''}, no search per fit.\n\n"
            + few_shot.markdown(trials, threshold))
    _write_study(args, "few_shot.md", text, {"model": loaded.model_id, "threshold": threshold,
                                             "per_source": few_shot.summary(trials)})
    return 0


def cmd_learning_curve(args) -> int:
    loaded, store = _model_recipe(args)
    shares = _comma_list("--shares", args.shares, float, "comma-separated shares in (0, 1]")
    meta = loaded.metadata
    threshold = float(meta["operating_threshold"])
    points = learning_curve.run(store, column_indices(list(meta["feature_names"])),
                                dict(meta["hyperparameters"]), threshold, shares,
                                seeds=args.seeds, balancing=samples.Balancing.from_dict(
                                    meta["training_data"].get("balancing")), seed=args.seed)
    text = (f"# What more labelled data would buy on an unseen camera: {loaded.model_id}\n\n"
            f"Store {args.out} ({len(store.image_ids)} images); leave-one-source-out with the "
            f"model file's {len(meta['feature_names'])} features, forest "
            f"{meta['hyperparameters']} and balancing, no search per fit.\n\n"
            + learning_curve.markdown(points, threshold))
    _write_study(args, "learning_curve.md", text, {
        "model": loaded.model_id, "threshold": threshold,
        "per_axis": learning_curve.summary(points)})
    return 0


def cmd_forest_size(args) -> int:
    loaded, store = _model_recipe(args)
    forests = _comma_list("--forests", args.forests, fit.Forest.parse,
                          "comma-separated trees:depth:leaf, each at least 1 (depth none: "
                          "unlimited)")
    meta = loaded.metadata
    threshold = float(meta["operating_threshold"])
    max_features = meta["hyperparameters"].get("max_features", "sqrt")
    points, costs = forest_size.run(
        store, column_indices(list(meta["feature_names"])), forests, max_features, threshold,
        seeds=args.seeds, balancing=samples.Balancing.from_dict(
            meta["training_data"].get("balancing")), seed=args.seed,
        split_seed=int(meta["training_data"].get("seed", 0)))
    text = (f"# What the forest's size buys on seen and unseen cameras: {loaded.model_id}\n\n"
            f"Store {args.out} ({len(store.image_ids)} images); the model file's "
            f"{len(meta['feature_names'])} features, max_features {max_features!r} and "
            f"balancing (the shipped forest: {meta['hyperparameters']}), no search per fit.\n\n"
            + forest_size.markdown(points, costs, threshold))
    _write_study(args, "forest_size.md", text, {
        "model": loaded.model_id, "threshold": threshold,
        "per_forest": forest_size.summary(points, costs)})
    return 0


def cmd_blur(args) -> int:
    loaded, store = _model_recipe(args)
    meta = loaded.metadata
    threshold = float(meta["operating_threshold"])
    columns = column_indices(list(meta["feature_names"]))
    store = samples.narrowed(store, columns)
    degraded = dict(train_cli.blurred_store(args, d, columns) for d in args.degraded)
    if len(degraded) < len(args.degraded):
        raise SettingsError("--degraded: two stores were blurred alike; give each blur once")
    copies_spec, copies = train_cli.blurred_store(args, args.copies, columns) if args.copies \
        else ("", None)
    hyperparameters = dict(meta["hyperparameters"])
    points = blur.run(store, degraded, copies, np.arange(len(columns)), hyperparameters,
                      threshold, seeds=args.seeds, balancing=samples.Balancing.from_dict(
                          meta["training_data"].get("balancing")), seed=args.seed,
                      split_seed=int(meta["training_data"].get("seed", 0)))
    copies_words = (f"; blurred training copies: {args.copies} ({copies_spec}, "
                    f"{len(copies.image_ids)} images)" if copies else "")
    text = (f"# Blurred frames: {loaded.model_id}\n\n"
            f"Store {args.out} ({len(store.image_ids)} images); degraded copies of its images: "
            + ", ".join(f"{d} ({spec})" for d, spec in zip(args.degraded, degraded, strict=True))
            + f"{copies_words}. The model file's {len(columns)} features, forest "
            f"{hyperparameters} and balancing, no search per fit.\n\n"
            + blur.markdown(points, threshold))
    _write_study(args, "blur.md", text, {"model": loaded.model_id, "threshold": threshold,
                                         "copies": copies_spec,
                                         "per_recipe": blur.summary(points)})
    return 0


def cmd_no_harm(args) -> int:
    """The left-out trade-off and the frame-level rules, from a run's saved probabilities."""
    from sky_filter_training import loso

    out = Path(args.out)
    store = samples.load_store(out)
    held = loso.load(Path(args.loso) if args.loso else out / train_cli.LOSO_FILE)
    from sky_filter_ros.filter import model

    shipped = model.load(args.model).operating_threshold
    trade, rules = no_harm.trade_off(store, held, shipped), no_harm.frame_rules(store, held)
    nested = no_harm.nested_rule(store, held)
    text = (f"# Do no harm: {out}\n\nLeft-out probabilities of `sky-filter-train run --loso` "
            f"({len(store.image_ids)} images, sources {', '.join(h.source for h in held)}).\n\n"
            + no_harm.markdown(trade, rules) + "\n" + no_harm.nested_markdown(nested))
    _write_study(args, "no_harm.md", text, {"trade_off": trade, "frame_rules": rules,
                                            "nested_rule": nested})
    return 0


def _study_parser(sub, name: str, words: str, report_name: str) -> argparse.ArgumentParser:
    """A study of the training data: a sample store read with a model file's recipe, over
    seeds, into a Markdown report; the options every study has."""
    p = sub.add_parser(name, help=words)
    p.add_argument("--out", required=True, help="the sample store (the --out of run)")
    p.add_argument("--model", default=str(DEFAULT_MODEL_PATH),
                   help="the model file whose features, forest, balancing and threshold are used")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--report", help="Markdown file to write (and .json beside it); "
                   f"default OUT/{report_name}")
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m research", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = _study_parser(sub, "few-shot", "what k labelled frames of a camera buy over leaving it "
                      "out, per source, with a model file's recipe", "few_shot.md")
    p.add_argument("--frames", default=",".join(
        "all" if k == few_shot.ALL else str(k) for k in few_shot.FRAMES),
        help="comma-separated frame counts; all = every frame of the training groups")
    p.add_argument("--small-source-rows", type=int, default=0,
                   help="with equal sources, a source with fewer rows of a class gives all "
                   "it has and does not set the others' count (default 0: every source sets "
                   "it, as the training command does)")
    p.add_argument("--forest", help="trees:depth:min_samples_leaf: this forest instead of "
                   "the model file's (what a --forest of the training command buys)")
    p = _study_parser(sub, "learning-curve", "what more cameras, or more frames of the same "
                      "ones, buy on a camera left out of training, with a model file's recipe",
                      "learning_curve.md")
    p.add_argument("--shares", default=",".join(f"{s:g}" for s in learning_curve.SHARES),
                   help="comma-separated shares of each training source's images")
    p = _study_parser(sub, "forest-size", "what more or deeper trees buy on the cameras "
                      "trained on (grouped) and on one left out, with a model file's recipe "
                      "(its forest's size aside)", "forest_size.md")
    p.add_argument("--forests", default=",".join(f.spec for f in forest_size.FORESTS),
        help="comma-separated trees:depth:min_samples_leaf (depth none: unlimited)")
    p = _study_parser(sub, "blur", "what blurred frames cost the model, on the cameras "
                      "trained on and on one left out, and what training on blurred copies "
                      "buys back, with a model file's recipe", "blur.md")
    p.add_argument("--degraded", nargs="+", required=True,
                   help="stores of the same images extracted with --degrade (gauss:1, ...)")
    p.add_argument("--copies", help="a store of the same images extracted with --degrade "
                   "random-blur: also train on these copies beside the sharp rows")
    p = sub.add_parser("no-harm", help="what each source left out keeps and loses over the "
                       "threshold, and what frame-level rules would buy (no fitting)")
    p.add_argument("--out", required=True, help="the sample store (the --out of run --loso)")
    p.add_argument("--loso", help="the saved left-out probabilities (default "
                   "OUT/loso_probabilities.npz)")
    p.add_argument("--model", default=str(DEFAULT_MODEL_PATH),
                   help="the model file whose default threshold is the shipped one")
    p.add_argument("--report", help="Markdown file to write (and .json beside it)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "few-shot":
            return cmd_few_shot(args)
        if args.command == "learning-curve":
            return cmd_learning_curve(args)
        if args.command == "forest-size":
            return cmd_forest_size(args)
        if args.command == "blur":
            return cmd_blur(args)
        if args.command == "no-harm":
            return cmd_no_harm(args)
    except (SkyFilterError, OSError) as exc:
        print(f"research: error: {exc}", file=sys.stderr)
        return 2
    return 2
