"""``sky-filter-train``: labelled images -> sample store -> model file + report, in one command.

    sky-filter-train run ../shared/data --out work/train --model-out model.joblib
    sky-filter-train extract DATA --out DIR        # step 1 only (resumable)
    sky-filter-train fit --out DIR --model-out M   # steps 2-5 on an existing store
    sky-filter-train run ../shared/data my_camera/ --out work/mine --model-out mine.joblib
    sky-filter-train few-shot --out DIR            # what k labelled frames of a camera buy
    sky-filter-train learning-curve --out DIR      # what more cameras or more frames would buy
    sky-filter-train forest-size --out DIR         # what bigger forests buy, seen and unseen
    sky-filter-train blur --out DIR --degraded D   # what blurred frames cost, and what
                                                   # training on blurred copies buys back
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # HistGradientBoosting stalls with 2 busy threads

import numpy as np  # noqa: E402

from sky_filter_ros.errors import SettingsError, SkyFilterError
from sky_filter_ros.filter.dense_mask import MaskSettings
from sky_filter_ros.filter.features import OrbSettings, column_indices  # noqa: E402
from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH
from sky_filter_training import extract, fit, loso, mask, report, samples  # noqa: E402
from sky_filter_training.evaluation import datasets
from sky_filter_training.evaluation import scoring as metrics
from sky_filter_training.evaluation.degrade import Degradation


def _orb_from_args(args) -> OrbSettings:
    return OrbSettings(n_features=args.n_features, fast_threshold=args.fast_threshold)


def _data_name(args) -> str:
    return ", ".join(map(str, args.data))


def _collection(args) -> datasets.Collection:
    """The labelled images of every DATA argument (WoodScape and semantic labels: one)."""
    if (args.woodscape or args.labels) and len(args.data) > 1:
        raise SettingsError("--woodscape and --labels read one data folder; convert it to "
                            "images/ + sky_masks/ to train on it beside others")
    if args.woodscape:
        col = datasets.woodscape(args.data[0])
    elif args.labels:
        col = datasets.semantic_labels(args.data[0], args.labels, args.sky_class,
                                       tuple(args.void_class or ()))
    else:
        col = datasets.open_all(args.data)
    col.check_not_empty(_data_name(args))
    return col


def cmd_extract(args) -> dict:
    col = _collection(args)
    for f, reason in col.skipped:
        print(f"skipped {f}: {reason}", file=sys.stderr)
    items = col.items
    if args.limit_per_source:
        items = [i for s in datasets.iter_sources(items)
                 for i in [j for j in items if j.source == s][:args.limit_per_source]]
    summary = extract.run(items, _orb_from_args(args), Path(args.out), jobs=args.jobs,
                          progress=not args.quiet,
                          convention=args.label_convention, mono=args.mono,
                          degradation=_degradation(args))
    summary["skipped_at_read"] = col.skipped
    summary["image_ids"] = [i.image_id for i in items]
    return summary


def _degradation(args) -> Degradation | None:
    """The blur of ``--degrade`` (extract only), or None: the frames as they are."""
    spec = getattr(args, "degrade", None)
    return Degradation.parse(spec) if spec else None


def store_field(out: Path, key: str, default: str) -> str:
    """What the store's images were (``input``: ``colour``, or ``mono`` when extracted with
    --mono) or how they were labelled (``label_convention``), from its first sample file."""
    first = next(iter(sorted((out / "samples").glob("*.npz"))), None)
    if first is None:
        return default
    with np.load(first) as d:
        return str(d[key]) if key in d else default


def fixed_forest(args) -> fit.Forest | None:
    """The forest of ``--forest`` (no search), or None: search as usual."""
    return fit.Forest.parse(args.forest) if getattr(args, "forest", None) else None


def cmd_fit(args, image_ids: list[str] | None = None, data: str = "") -> int:
    out = Path(args.out)
    store = samples.load_store(out, image_ids)
    forest = fixed_forest(args)
    names = fit.feature_names(args.features)
    columns = column_indices(names)
    copies_spec, copies = _training_copies(args, store)
    train, val = (samples.group_split(store, seed=args.seed) if args.split == "group"
                  else samples.random_split(store, seed=args.seed))
    balancing = _balancing(args)
    pool = samples.training_pool(store, copies)
    train_bal = balancing.rows(pool.samples, pool.rows(train), args.seed)
    copy_rows = int((train_bal >= len(store)).sum())
    print(f"{len(store)} keypoints, {len(train_bal)} balanced training rows"
          f"{f' ({copy_rows} of degraded copies)' if copies else ''}, {len(val)} "
          f"validation rows ({args.split} split)", file=sys.stderr)
    result = fit.search_and_fit(pool.samples, train_bal, columns, args.model, n_iter=args.n_iter,
                                seed=args.seed, jobs=args.jobs, verbose=not args.quiet,
                                threshold_rows=train, folds_by=args.search_folds,
                                forest=forest)
    src, lab = store.source[val], store.label[val]
    p = result.ensemble.predict_proba(store.x[val][:, columns])
    bd = store.boundary_distance[val]
    val_bal = samples.balance(store, val, per_source=True, seed=args.seed)
    pb = result.ensemble.predict_proba(store.x[val_bal][:, columns])
    balanced_block = {"pooled": metrics.scores(store.label[val_bal], pb, 0.5).as_dict()}
    for s in np.unique(store.source[val_bal]):
        j = store.source[val_bal] == s
        balanced_block[str(s)] = metrics.scores(store.label[val_bal][j], pb[j], 0.5).as_dict()
    headline = metrics.breakdown(lab, p, src, bd, 0.5)["all"]
    validation = {
        "split": args.split,
        "threshold_0.5": metrics.breakdown_dict(metrics.breakdown(lab, p, src, bd, 0.5)),
        "operating": metrics.breakdown_dict(
            metrics.breakdown(lab, p, src, bd, result.operating_threshold)),
        "patch_label": metrics.breakdown_dict(
            metrics.breakdown(store.sky_share[val] >= 0.5, p, src, bd, 0.5)),
        "balanced": balanced_block,
        "thresholds": metrics.threshold_table(lab, p, src),
    }
    summary_validation = {args.split: validation}
    if args.split == "group" and args.compare_random:
        rtrain, rval = samples.random_split(store, seed=args.seed)
        rbal = balancing.rows(store, rtrain, args.seed)
        est = result.estimator.__class__(**result.estimator.get_params())
        est.fit(store.x[rbal][:, columns], store.label[rbal])
        rp = est.predict_proba(store.x[rval][:, columns])[:, 1]
        summary_validation["random"] = metrics.breakdown_dict(metrics.breakdown(
            store.label[rval], rp, store.source[rval], store.boundary_distance[rval], 0.5))
    model_out = Path(args.model_out)
    predict_ms = fit.predict_ms_per_2000(result.ensemble, store.x[val][:, columns])
    data_summary = {
        "data": data or (_data_name(args) if args.data else str(out)),
        "images": len(store.image_ids),
        "keypoints": int(len(store)), "sources": sorted(set(store.sources)),
        "per_source_keypoints": {s: int((store.source == s).sum()) for s in set(store.sources)},
        "balanced_training_rows": int(len(train_bal)), "balancing": balancing.as_dict(),
        "search_folds": args.search_folds, "fixed_forest": args.forest or "",
        "training_copies": copies_spec, "training_copy_rows": copy_rows,
        "split": args.split, "seed": args.seed,
        "terms": args.terms, "input": store_field(out, "input", "colour"),
        "label_convention": store_field(out, "label_convention", "as-labelled"),
    }
    val_meta = {"mean_per_source_balanced_accuracy": headline.mean_per_source_balanced_accuracy,
                "per_source_balanced_accuracy": {
                    "pooled": headline.pooled.balanced_accuracy,
                    **{k: v.balanced_accuracy for k, v in headline.per_source.items()}},
                "predict_ms_per_2000": predict_ms, "threshold": 0.5, "split": args.split,
                "groups": sorted(set(store.group[val])) if args.split == "group" else []}
    report_dir = Path(args.report_dir) if args.report_dir else out / "report"
    report_dir.mkdir(parents=True, exist_ok=True)
    where = f"{args.split} validation ({len(np.unique(store.image[val]))} images)"
    figures = {}
    report.curves_figure(report_dir / "curves.png", lab, p, src, f"{where}, all keypoints")
    figures["curves.png"] = f"ROC and precision-recall, {where}, all keypoints, centre label"
    ranked = report.importance_figure(report_dir / "importance.png", result.estimator, names,
                                      "impurity importance (training part)")
    if ranked:
        figures["importance.png"] = "feature importance (impurity, training part)"
    for name in report.overlay_figures(report_dir, out, store, p, val, 0.5):
        figures[name] = (f"{where}: model overlay at threshold 0.5 (sky blue, kept red) beside the "
                         "sky mask (orange = sky)")
    unseen = _unseen_camera(args, store, names, columns, headline, out, report_dir, figures,
                            balancing, pool)
    if unseen:
        val_meta["leave_one_source_out"] = {
            "mean_per_source_balanced_accuracy": unseen["loso_mean"],
            "min_per_source_balanced_accuracy": unseen["loso_min"],
            "per_source": {k: {m: v["all"][m] for m in ("balanced_accuracy", "roc_auc",
                                                          "non_sky_kept", "sky_removed")}
                           for k, v in unseen["loso"].items()}}
    digest = fit.write_model(model_out, result, names, OrbSettings(**_orb_args(args)),
                             data_summary, val_meta, args.name,
                             store.x[val[:: max(len(val) // 500, 1)]][:, columns])
    summary = {
        "unseen_camera": unseen,
        "name": args.name, "data": data_summary["data"], "images": len(store.image_ids),
        "keypoints": int(len(store)), "sources": data_summary["sources"],
        "estimator": type(result.estimator).__name__, "best_params": result.best_params,
        "n_trees": result.ensemble.n_trees, "depth": result.ensemble.depth,
        "n_nodes": result.ensemble.n_nodes, "model_bytes": model_out.stat().st_size,
        "balancing": balancing.as_dict(), "balanced_training_rows": int(len(train_bal)),
        "search_folds": args.search_folds, "fixed_forest": args.forest or "",
        "training_copies": copies_spec, "training_copy_rows": copy_rows,
        "feature_names": names, "orb": OrbSettings(**_orb_args(args)).to_dict(),
        "operating_threshold": result.operating_threshold, "predict_ms_per_2000": predict_ms,
        "predict_budget_ms": fit.PREDICT_BUDGET_MS, "validation": summary_validation,
        "validation_groups": sorted(set(store.group[val])) if args.split == "group" else ["random"],
        "label_disagreement": float(np.mean(lab != (store.sky_share[val] >= 0.5))),
        "sky_near_boundary": float(np.mean(bd[lab] <= metrics.BOUNDARY_BAND_PX)) if lab.any()
        else float("nan"),
        "search": result.search_results,
        "importances": ranked, "sha256": digest, "model_file": str(model_out),
    }
    path = report.write(report_dir, summary, figures)
    print(f"model {model_out} ({summary['model_bytes']} bytes, sha256 {digest[:12]}), report "
          f"{path}", file=sys.stderr)
    print(f"grouped validation: mean per-source balanced accuracy "
          f"{headline.mean_per_source_balanced_accuracy:.3f}; " +
          ", ".join(f"{k} {v.balanced_accuracy:.3f}" for k, v in headline.per_source.items()) +
          f"; predict {predict_ms:.2f} ms per 2000 keypoints")
    return 0


def _over_seeds(spread: dict | None) -> dict:
    """A feature set's left-out means over the seeds, for the comparison table."""
    if not spread:
        return {}
    return {"loso_mean_over_seeds": spread["loso_mean"], "loso_min_over_seeds": spread["loso_min"]}


#: in --out: the left-out sources' probabilities of the last run with --loso
LOSO_FILE = "loso_probabilities.npz"


def _unseen_camera(args, store, names, columns, grouped, out, report_dir, figures,
                   balancing: samples.Balancing, pool: samples.TrainingPool) -> dict:
    """LOSO of the shipped feature set (with its failure gallery), and grouped + LOSO of the
    feature sets of --compare-features, for the report's comparison table."""
    if not args.loso:
        return {}
    forest = fixed_forest(args)
    print("leave-one-source-out ...", file=sys.stderr)
    held = loso.run(store, columns, args.model, n_iter=args.n_iter, balancing=balancing,
                    seed=args.seed, jobs=args.jobs, folds_by=args.search_folds, forest=forest,
                    pool=pool)
    mean, low = loso.mean_and_min(held)
    loso.save(out / LOSO_FILE, held)
    lab = store.label[np.concatenate([h.rows for h in held])]
    prob = np.concatenate([h.probability for h in held])
    src = store.source[np.concatenate([h.rows for h in held])]
    report.tradeoff_figure(report_dir / "tradeoff_loso.png", lab, prob, src,
                           "each source left out of training: trade-off over the threshold")
    figures["tradeoff_loso.png"] = ("leave-one-source-out: non-sky kept against sky removed per "
                                    "source as the threshold moves; dashed: the targets")
    figures.update(report.failure_gallery(report_dir, out, store, held))

    def spread_over_seeds(cols: np.ndarray, first: list[loso.HeldOut]) -> dict | None:
        return (loso.seed_spread(store, cols, first, args.loso_seeds, args.model,
                                 n_iter=args.n_iter, balancing=balancing, seed=args.seed,
                                 jobs=args.jobs, folds_by=args.search_folds, forest=forest,
                                 pool=pool)
                if args.loso_seeds > 1 else None)

    spread = spread_over_seeds(columns, held)
    comparison = [{"features": "shipped", "n_features": len(names), "model": args.model,
                   "grouped_mean": grouped.mean_per_source_balanced_accuracy,
                   "grouped_min": grouped.min_per_source_balanced_accuracy,
                   "loso_mean": mean, "loso_min": low, **_over_seeds(spread)}]
    for set_name in args.compare_features or []:
        set_names = list(fit.FEATURE_SETS[set_name])
        cols = column_indices(set_names)
        train, val = samples.group_split(store, seed=args.seed)
        bal = balancing.rows(pool.samples, pool.rows(train), args.seed)
        r = fit.search_and_fit(pool.samples, bal, cols, args.model, n_iter=args.n_iter,
                               seed=args.seed, jobs=args.jobs, verbose=False, threshold_rows=train,
                               folds_by=args.search_folds, forest=forest)
        g = metrics.breakdown(store.label[val], r.ensemble.predict_proba(store.x[val][:, cols]),
                              store.source[val], store.boundary_distance[val], 0.5)["all"]
        h = loso.run(store, cols, args.model, n_iter=args.n_iter, balancing=balancing,
                     seed=args.seed, jobs=args.jobs, folds_by=args.search_folds, forest=forest,
                     pool=pool)
        m, lo = loso.mean_and_min(h)
        set_spread = spread_over_seeds(cols, h)
        comparison.append({"features": set_name, "n_features": len(set_names),
                           "model": args.model, "grouped_mean": g.mean_per_source_balanced_accuracy,
                           "grouped_min": g.min_per_source_balanced_accuracy, "loso_mean": m,
                           "loso_min": lo, **_over_seeds(set_spread)})
    print(f"leave-one-source-out: mean per-source balanced accuracy {mean:.3f} (lowest {low:.3f})",
          file=sys.stderr)
    return {"loso": {h.source: h.as_dict() for h in held}, "loso_mean": mean, "loso_min": low,
            "comparison": comparison, "seed_spread": spread,
            "worst_frames_share": loso.worst_frames_share(store, held)}


def blurred_store(args, path: str, columns: np.ndarray | None,
                   image_ids: list[str] | None = None) -> tuple[str, samples.Samples]:
    """A store extracted with --degrade (its spec, and its rows: of ``image_ids`` only, and
    with ``columns`` only, when given), refused unless it was made as the sample store of
    --out was, but blurred."""
    folder = Path(path)
    store = samples.load_store(folder, image_ids)
    if columns is not None:
        store = samples.narrowed(store, columns)
    spec = store_field(folder, "degradation", "none")
    if spec == "none":
        raise SettingsError(f"{folder} holds sharp frames: extract it with --degrade")
    for key, default in (("label_convention", "as-labelled"), ("input", "colour")):
        mine, theirs = store_field(folder, key, default), store_field(Path(args.out), key,
                                                                        default)
        if mine != theirs:
            raise SettingsError(f"{folder} has {key} {mine!r}, {args.out} has {theirs!r}")
    return spec, store


def _training_copies(args, store: samples.Samples) -> tuple[str, samples.Samples | None]:
    """The blurred copies of --copies (their spec and rows) to train on beside ``store``, or
    ("", None)."""
    if not args.copies:
        return "", None
    if args.split != "group" or args.compare_random:
        raise SettingsError("--copies: with the grouped split only (a random keypoint split "
                            "would train on copies of the validation images)")
    # the copies of the store's images only: ``run --limit-per-source`` trains on a few
    spec, copies = blurred_store(args, args.copies, None, store.image_ids)
    samples.check_copies(store, copies, args.copies)
    print(f"training copies: {len(copies.image_ids)} of the store's {len(store.image_ids)} "
          f"images, degraded {spec}", file=sys.stderr)
    return spec, copies


def cmd_mask(args) -> int:
    items = _collection(args).items
    if args.limit_per_source:
        items = [i for s in datasets.iter_sources(items)
                 for i in [j for j in items if j.source == s][:args.limit_per_source]]
    dilations = tuple(args.dilate) if args.dilate else mask.DILATIONS
    if 0 not in dilations:
        dilations = (0, *dilations)
    summary = mask.run(items, Path(args.model_in), Path(args.model_out or args.model_in),
                       Path(args.report_dir), _orb_from_args(args), n_iter=args.n_iter,
                       per_class=args.per_class, seed=args.seed, jobs=args.jobs,
                       loso=not args.no_loso, dilations=dilations, progress=not args.quiet,
                       settings=MaskSettings(keypoint_votes=args.keypoint_votes,
                                             keypoint_share=args.keypoint_share),
                       keypoint_store=Path(args.keypoint_store) if args.keypoint_store else None,
                       augment=Degradation.parse(args.augment) if args.augment else None)
    print((Path(args.report_dir) / "mask_report.md").read_text())
    print(f"wrote {summary['model']['path']} ({summary['seconds']} s)")
    return 0


def _balancing(args) -> samples.Balancing:
    return samples.Balancing(per_class=args.per_class, per_source=not args.global_balance,
                             equal_sources=args.source_balance == "equal",
                             small_source_rows=args.small_source_rows)


def _orb_args(args) -> dict:
    return {"n_features": args.n_features, "fast_threshold": args.fast_threshold}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sky-filter-train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    def data_args(p):
        p.add_argument("data", nargs="+", help="manifest.tsv, a folder with one, a mask "
                       "folder (images/ + sky_masks/), a folder of those, or a WoodScape "
                       "folder; several are read as one (shared/data and your camera's)")
        p.add_argument("--labels", help="folder of semantic label images (with --sky-class)")
        p.add_argument("--sky-class", type=int, default=23, help="sky class id (Cityscapes 23)")
        p.add_argument("--void-class", type=int, action="append", help="class ids to ignore")
        p.add_argument("--woodscape", action="store_true", help="read the WoodScape layout")
        p.add_argument("--limit-per-source", type=int, default=0,
                       help="use only the first N images of each source (quick runs)")
        p.add_argument("--label-convention", choices=["as-labelled", "tree"],
                       default="as-labelled", help="tree: relabel the masks as CamVid and "
                       "ADE20K label trees first (sky between branches counts as tree)")
        p.add_argument("--mono", action="store_true",
                       help="train on the images as a greyscale camera gives them: a model "
                       "for mono cameras (the node then greys colour input for it)")

    def common(p):
        p.add_argument("--out", required=True, help="work folder: samples/ and report/")
        p.add_argument("--jobs", type=int, default=2)
        p.add_argument("--n-features", type=int, default=OrbSettings().n_features)
        p.add_argument("--fast-threshold", type=int, default=OrbSettings().fast_threshold)
        p.add_argument("--quiet", action="store_true")

    def fit_args(p):
        p.add_argument("--model-out", required=True, help="model file to write (.joblib)")
        p.add_argument("--report-dir", help="default OUT/report")
        p.add_argument("--model", choices=list(fit.MODEL_KINDS), default="rf",
                       help="rf (the shipped models' kind), extratrees, rf+extratrees (a "
                       "RandomForest and an ExtraTrees forest averaged tree by tree) or hgb "
                       "(HistGradientBoosting): what each scores on a camera left out, "
                       "research/results/keypoint_learners/")
        p.add_argument("--n-iter", type=int, default=8, help="random search candidates")
        p.add_argument("--forest", help="trees:depth:min_samples_leaf (depth none: unlimited): "
                       "fit this forest instead of searching, for a model of a camera whose "
                       "frames are in training (docs/training-your-own-camera.md); e.g. 32:14:2")
        p.add_argument("--copies", help="a store of the same images extracted with "
                       "--degrade random-blur: train on these blurred copies too (each fit on "
                       "the copies of its own training images), for a camera whose frames are "
                       "often soft or motion-blurred (docs/accuracy.md: blurred frames)")
        p.add_argument("--split", choices=["group", "random"], default="group")
        p.add_argument("--compare-random", action="store_true",
                       help="also fit on the random 80/20 split and report it side by side")
        p.add_argument("--per-class", type=int, default=None,
                       help="at most this many rows per class per source (default: as many "
                       "as --source-balance allows)")
        p.add_argument("--global-balance", action="store_true",
                       help="balance the pooled set instead of each source")
        p.add_argument("--source-balance", choices=["equal", "own"], default="equal",
                       help="equal: every source gives as many rows per class as the source "
                       "with the fewest examples of a class (the default: what carries over to "
                       "unseen cameras); own: each source as many as its own smaller class")
        p.add_argument("--small-source-rows", type=int, default=0,
                       help="with equal balancing: a source with fewer rows of a class than "
                       "this gives all it has and does not set the equal count (sea_sky has "
                       "138 sky keypoints in all; the shipped models use 1000)")
        p.add_argument("--search-folds", choices=list(fit.SEARCH_FOLDS), default="sources",
                       help="what the search's folds and the threshold's out-of-fold "
                       "predictions hold out: whole sources (the default; groups when there "
                       f"are fewer than {fit.MIN_SOURCE_FOLDS}) or groups of the same sources")
        p.add_argument("--features", help="comma-separated feature names, or a named set ("
                       + ", ".join(sorted(fit.FEATURE_SETS)) + "); default: the shipped set")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--name", default="sky_filter")
        p.add_argument("--terms", default="", help="licence / terms of the training data")
        p.add_argument("--loso", action="store_true",
                       help="also leave each source out in turn: the unseen-camera figure")
        p.add_argument("--compare-features", action="append", choices=sorted(fit.FEATURE_SETS),
                       help="with --loso: also fit this feature set, grouped and LOSO")
        p.add_argument("--loso-seeds", type=int, default=1,
                       help="with --loso: repeat it with this many random seeds (balancing, "
                       "search, forest) and report how far the figures move")

    p = sub.add_parser("extract", help="step 1: keypoints, features, labels per image")
    data_args(p)
    common(p)
    p.add_argument("--degrade", help="store a degraded copy of every image instead: "
                   "gauss:SIGMA, motion:LENGTH, random-blur (for sky-filter-train blur), "
                   "exposure:GAIN, random-exposure or random-colour (another camera's white "
                   "balance and saturation)")
    p = sub.add_parser("fit", help="steps 2-5 on an existing sample store")
    common(p)
    fit_args(p)
    p.set_defaults(data=None)
    p = sub.add_parser("card", help="the model card from a training report's report.json")
    p.add_argument("report", help="report.json of the training run")
    p.add_argument("--model", default=str(DEFAULT_MODEL_PATH),
                   help="the model file the report describes")
    p.add_argument("--out", default="sky_filter_ros/models/MODEL_CARD.md")
    p.add_argument("--mask-report", default="docs/reports/mask_report/mask_report.md",
                   help="the mask forest's report (sky-filter-train mask --report-dir)")
    p = sub.add_parser("mask", help="train the dense-mask forest and add it to a model file")
    data_args(p)
    p.add_argument("--model-in", default=str(DEFAULT_MODEL_PATH),
                   help="the keypoint model file the mask forest is added to")
    p.add_argument("--model-out", help="file to write (default: --model-in, replaced)")
    p.add_argument("--report-dir", default="docs/reports/mask_report")
    p.add_argument("--n-iter", type=int, default=8, help="random search candidates")
    p.add_argument("--per-class", type=int, default=6000, help="cells per class per source")
    p.add_argument("--no-loso", action="store_true", help="skip the sources-left-out figures")
    p.add_argument("--dilate", type=int, action="append",
                   help="mask.dilate_px values to judge (default 0 2 4 8 16)")
    p.add_argument("--keypoint-store", help="the keypoint sample store of `run` (its --out): "
                   "keypoint models refitted without each source judge the votes left out")
    p.add_argument("--keypoint-votes", type=int, default=MaskSettings().keypoint_votes,
                   help="mask.keypoint_votes to judge with (0: the cell forest alone)")
    p.add_argument("--keypoint-share", type=float, default=MaskSettings().keypoint_share)
    p.add_argument("--augment", help="also train on a degraded copy of every image (judged "
                   "on the originals only): random-exposure, random-colour, random-blur or any "
                   "--degrade spec; the shipped masks use none")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--n-features", type=int, default=OrbSettings().n_features)
    p.add_argument("--fast-threshold", type=int, default=OrbSettings().fast_threshold)
    p.add_argument("--quiet", action="store_true")
    p = sub.add_parser("run", help="extract, then fit, write the model and the report")
    data_args(p)
    common(p)
    fit_args(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "card":
            import json

            from sky_filter_ros.filter import model

            loaded = model.load(args.model)
            meta = loaded.metadata
            # the file as shipped: a mask forest added after the report changes its content
            summary = {**json.loads(Path(args.report).read_text()),
                       "feature_schema": meta["feature_schema"],
                       "terms": meta["training_data"].get("terms", ""),
                       "sha256": loaded.sha256, "model_bytes": Path(args.model).stat().st_size,
                       "mask": loaded.mask_metadata, "report_path": args.report,
                       "mask_report_path": args.mask_report, "input": loaded.input_kind,
                       "label_convention": loaded.label_convention,
                       "balancing": meta["training_data"].get("balancing")}
            card = report.model_card(summary)
            Path(args.out).write_text(card)
            print(f"wrote {args.out}")
            return 0
        fixed_forest(args)  # a malformed --forest is refused before the extraction
        _degradation(args)  # and so is a malformed --degrade
        if args.command == "extract":
            cmd_extract(args)
            return 0
        if args.command == "mask":
            return cmd_mask(args)
        if args.command == "fit":
            return cmd_fit(args)
        summary = cmd_extract(args)
        return cmd_fit(args, summary["image_ids"], _data_name(args))
    except (SkyFilterError, OSError) as exc:  # data set, settings, model; missing files
        print(f"sky-filter-train: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

