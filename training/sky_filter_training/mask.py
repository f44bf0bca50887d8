"""``sky-filter-train mask``: the dense-mask forest, trained on grid cells and judged as a
SLAM front end uses a mask, then written into the model file beside the keypoint model.

Cells: :func:`sky_filter_ros.filter.dense_mask.cell_features`, the node's own code, on every
labelled
image (with the image's detected field of view and ORB keypoints, as the node has them).
Training takes only clean cells (at least 95% one class, no void, inside the field of view),
balanced per source by undersampling; the search is a small randomized search with grouped
folds, capped so the forest stays cheap per frame. Judged grouped (the shipped forest, trained
on the grouped training part) and with each source left out (a forest trained on the others),
per source, by :mod:`sky_filter_training.evaluation.mask_scoring` at every ``dilate_px`` asked for.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.stats import randint
from sklearn.ensemble import RandomForestClassifier
from sklearn.model_selection import GroupKFold, RandomizedSearchCV

from sky_filter_ros.filter import dense_mask, features, model
from sky_filter_ros.filter.dense_mask import CELL_FEATURE_NAMES, MaskSettings
from sky_filter_ros.filter.features import OrbSettings
from sky_filter_ros.filter.fov import FieldOfView, detect_fov
from sky_filter_training import samples
from sky_filter_training.convert import to_ensemble
from sky_filter_training.evaluation import datasets, mask_scoring
from sky_filter_training.evaluation.degrade import Degradation
from sky_filter_training.samples import held_out_groups

PURE = 0.95  # a training cell is at least this share one class
PER_IMAGE = 80  # clean cells per class and image, at most
#: the space: about 4800 cells at 1280x966, so forests of this size keep the mask near 3 ms
TREES, DEPTHS = (5, 6), (7, 8)
DILATIONS = (0, 2, 4, 8, 16)


@dataclass
class Frame:
    """One labelled image's cells (inside its field of view, not void)."""

    item: datasets.LabelledImage
    x: np.ndarray
    sky_fraction: np.ndarray
    keep: np.ndarray  # which cells of the frame's grid are rows of x
    copy: bool = False  # a re-exposed or blurred copy (``augment``): trained on, never judged

    @property
    def group(self) -> str:
        return f"{self.item.source}/{self.item.group}"


@dataclass(frozen=True)
class KeypointJudge:
    """A keypoint model whose decisions vote on the mask's cells, on frames it has not seen."""

    ensemble: model.TreeEnsemble
    columns: np.ndarray
    threshold: float

    def is_sky(self, bgr: np.ndarray, keypoints: features.Keypoints,
               fov: FieldOfView) -> np.ndarray:
        x = features.feature_matrix(bgr, keypoints, fov, self.columns)
        return self.ensemble.predict_proba(x) >= self.threshold


def fold_keypoint_judges(store_dir: Path, m: model.ModelFile, seed: int,
                         jobs: int) -> dict[str, KeypointJudge]:
    """Per source, the keypoint model refitted without it (the shipped hyperparameters and
    balancing, on the keypoint sample store of ``sky-filter-train run``), so its votes on that
    source are honest."""
    store = samples.load_store(store_dir)
    columns = features.column_indices(m.feature_names)
    balancing = samples.Balancing.from_dict(m.metadata.get("training_data", {}).get("balancing"))
    judges = {}
    for source in sorted(set(store.sources)):
        rows = balancing.rows(store, np.flatnonzero(store.source != source), seed)
        forest = RandomForestClassifier(**m.metadata["hyperparameters"], random_state=seed,
                                        n_jobs=jobs)
        forest.fit(store.x[rows][:, columns], store.label[rows])
        judges[source] = KeypointJudge(to_ensemble(forest), columns, m.operating_threshold)
    return judges


def _load(item: datasets.LabelledImage, mono: bool):
    """Image, sky, void; the image as a greyscale camera gives it for a model of mono cameras."""
    bgr, sky, void = item.load()
    return _as_seen(bgr, mono), sky, void


def _as_seen(bgr: np.ndarray, mono: bool) -> np.ndarray:
    return features.as_mono(bgr) if mono else bgr


def extract(items: list[datasets.LabelledImage], progress: bool = True,
            mono: bool = False, augment: Degradation | None = None) -> list[Frame]:
    """The training cells of every image (the cell features read no keypoint: no ORB), and
    with ``augment`` those of a degraded copy of each too: the same cells and labels, on the
    original's field of view (the camera's exposure or blur comes before its greying)."""
    frames = []
    for n, item in enumerate(items):
        colour, sky, void = item.load()
        bgr = _as_seen(colour, mono)
        fov = detect_fov(bgr)
        h, w = bgr.shape[:2]
        inside = fov.inside(dense_mask.cell_centres(h, w))
        void_frac = dense_mask.cell_fraction(void) if void is not None else 0.0
        keep = inside & (np.asarray(void_frac) < 0.05)
        sky_fraction = dense_mask.cell_fraction(sky)[keep]
        frames.append(Frame(item, dense_mask.cell_features(bgr)[keep], sky_fraction, keep))
        if augment is not None:
            copy = _as_seen(augment.apply(colour, item.image_id), mono)
            frames.append(Frame(item, dense_mask.cell_features(copy)[keep], sky_fraction, keep,
                                copy=True))
        if progress and (n + 1) % 100 == 0:
            print(f"  cells of {n + 1}/{len(items)} images", file=sys.stderr)
    return frames


def training_rows(frames: list[Frame], per_class: int, seed: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Clean cells, PER_IMAGE per class and image at most, then balanced per source."""
    rng = np.random.default_rng(seed)
    by_source: dict[str, list[tuple[np.ndarray, int, str]]] = {}
    for f in frames:
        frac = f.sky_fraction
        for label, chosen in ((1, (frac >= 0.5) & (frac >= PURE)),
                              (0, (frac < 0.5) & (frac <= 1 - PURE))):
            idx = np.flatnonzero(chosen)
            if len(idx) > PER_IMAGE:
                idx = rng.choice(idx, PER_IMAGE, replace=False)
            by_source.setdefault(f.item.source, []).append((f.x[idx], label, f.group))
    xs, ys, gs = [], [], []
    for parts in by_source.values():
        x = np.concatenate([p[0] for p in parts])
        y = np.concatenate([np.full(len(p[0]), p[1]) for p in parts])
        g = np.concatenate([np.full(len(p[0]), p[2], dtype=object) for p in parts])
        n = min(per_class, int((y == 1).sum()), int((y == 0).sum()))
        if n == 0:
            continue
        pick = np.concatenate([rng.choice(np.flatnonzero(y == c), n, replace=False)
                               for c in (0, 1)])
        xs.append(x[pick])
        ys.append(y[pick])
        gs.append(g[pick])
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(gs)


def fit(x: np.ndarray, y: np.ndarray, groups: np.ndarray, n_iter: int, seed: int,
        jobs: int, params: dict[str, Any] | None = None) -> tuple[RandomForestClassifier, dict]:
    """The searched forest (or one with ``params``, as the folds reuse the shipped ones)."""
    base = RandomForestClassifier(random_state=seed, n_jobs=1)
    if params is None:
        space = {"n_estimators": randint(TREES[0], TREES[1] + 1),
                 "max_depth": randint(DEPTHS[0], DEPTHS[1] + 1),
                 "min_samples_leaf": randint(1, 40), "max_features": ["sqrt", 0.3, 0.5]}
        cv = GroupKFold(n_splits=min(3, len(np.unique(groups))))
        search = RandomizedSearchCV(base, space, n_iter=n_iter, cv=cv,
                                    scoring="balanced_accuracy", random_state=seed, n_jobs=jobs,
                                    refit=False)
        search.fit(x, y, groups=groups)
        # the best candidate, not the cheapest near it: the space's cap already keeps the
        # forest within the frame budget, and cell scores are too coarse to separate them
        best = int(np.argmin(search.cv_results_["rank_test_score"]))
        params = {k: (v.item() if hasattr(v, "item") else v)
                  for k, v in search.cv_results_["params"][best].items()}
    return RandomForestClassifier(**{**base.get_params(), **params}).fit(x, y), params


def judge(frames: list[Frame], forest: model.TreeEnsemble, orb_settings: OrbSettings,
          dilations: tuple[int, ...], settings: MaskSettings,
          keypoint_judge: KeypointJudge | None, gallery: list | None = None,
          mono: bool = False, thresholds: tuple[float, ...] = ()
          ) -> dict[int | str, list[tuple[str, dict[str, float]]]]:
    """Per dilation (and per ``mask.threshold`` of ``thresholds``, undilated, keyed
    ``t0.60``), the mask_scoring counts of every frame (neither the forest nor the keypoint
    judge has seen them; without a judge, the cell forest alone)."""
    orb = orb_settings.create()
    keys: list[int | str] = [*dilations, *(threshold_key(t) for t in thresholds)]
    out: dict[int | str, list[tuple[str, dict[str, float]]]] = {k: [] for k in keys}
    for f in frames:
        bgr, sky, void = _load(f.item, mono)
        h, w = bgr.shape[:2]
        fov = detect_fov(bgr)
        inside = dense_mask.fov_mask(fov, h, w)
        cell_p = dense_mask.sky_probability(forest, bgr, dense_mask.cells_inside(inside))
        if keypoint_judge is not None and settings.keypoint_votes > 0:  # ORB only for votes
            keypoints = features.detect(orb, bgr, fov)
            cell_p = dense_mask.keypoint_votes(cell_p, keypoints.points, keypoint_judge.is_sky(
                bgr, keypoints, fov), settings)
        reach = dense_mask.sky_reach("unknown", fov)  # the node's default camera.orientation
        decisions = dense_mask.cell_decisions(cell_p, settings, reach)  # one for all dilations
        masks = [dense_mask.mask_from_cells(decisions, (h, w), replace(settings, dilate_px=d),
                                            inside) for d in dilations]
        masks += [dense_mask.usable_mask(cell_p, (h, w), replace(settings, threshold=t,
                                                                  dilate_px=0), inside, reach)
                  for t in thresholds]
        scored = mask_scoring.score_masks(orb, bgr, sky, void, inside, masks)
        for d, usable, counts in zip(keys, masks, scored, strict=True):
            out[d].append((f.item.source, counts))
            if gallery is not None and d == 0:
                union = counts["iou_union"]
                iou = counts["iou_intersection"] / union if union else 1.0
                gallery.append((f.item.source, iou, f.item.image_id, bgr, sky, usable))
    return out


#: the mask.threshold values of the no-harm trade-off, judged undilated
THRESHOLDS = (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9)
#: the no-harm rule of the mask: the lowest mask.threshold at which every source left out of
#: training keeps this share of its non-sky keypoints (found with the mask as without it)
NO_HARM_NON_SKY_FOUND = 0.95


def threshold_key(t: float) -> str:
    return f"t{t:.2f}"


def no_harm_threshold(left_out: dict[str, dict[str, dict[str, Any]]],
                      thresholds: tuple[float, ...] = THRESHOLDS) -> float:
    """The lowest of ``thresholds`` whose every source (not the pooled row) finds at least
    NO_HARM_NON_SKY_FOUND of its non-sky keypoints, left out; the highest when none does."""
    for t in thresholds:
        block = left_out[threshold_key(t)]
        if all(r["non_sky_found_all"] >= NO_HARM_NON_SKY_FOUND
               for source, r in block.items() if source != "pooled"):
            return t
    return thresholds[-1]


def _worst_frames_figure(path: Path, gallery: list, per_source: int = 2) -> None:
    """The frames with the lowest sky IoU per source: image | truth | mask (sky in blue)."""
    rows = []
    for source in sorted({g[0] for g in gallery}):
        worst = sorted((g for g in gallery if g[0] == source), key=lambda g: g[1])[:per_source]
        for _, iou, image_id, bgr, sky, usable in worst:
            scale = 240.0 / bgr.shape[0]
            size = (int(bgr.shape[1] * scale), 240)
            panels = []
            for sky_px in (sky, usable == 0):
                shaded = bgr.copy()
                shaded[sky_px] = (0.5 * shaded[sky_px] + (127, 0, 0)).astype(np.uint8)
                panels.append(cv2.resize(shaded, size))
            panel = np.hstack([cv2.resize(bgr, size), *panels])
            cv2.putText(panel, f"{image_id} IoU {iou:.2f}", (6, 20), cv2.FONT_HERSHEY_SIMPLEX,
                        0.5, (0, 255, 255), 1, cv2.LINE_AA)
            rows.append(panel)
    width = max(r.shape[1] for r in rows)
    rows = [cv2.copyMakeBorder(r, 0, 4, 0, width - r.shape[1], cv2.BORDER_CONSTANT) for r in rows]
    cv2.imwrite(str(path), np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, 80])


def run(items: list[datasets.LabelledImage], model_in: Path, model_out: Path, report_dir: Path,
        orb_settings: OrbSettings, n_iter: int = 8, per_class: int = 6000, seed: int = 0,
        jobs: int = 1, loso: bool = True, dilations: tuple[int, ...] = DILATIONS,
        progress: bool = True, settings: MaskSettings | None = None,
        keypoint_store: Path | None = None,
        augment: Degradation | None = None) -> dict[str, Any]:
    """Train, judge and write the mask forest.

    ``augment``: every fit also trains on a degraded copy of each of its images (the copies
    of the images it is judged on are never in its fit, and only originals are judged).

    The keypoint votes (``settings.keypoint_votes``) are judged grouped with ``model_in``'s own
    keypoint model when it was validated on the same groups, and left out with per-source
    refits from ``keypoint_store``; where no honest keypoint model exists, that table is for
    the cell forest alone, and the report says so.
    """
    t0 = time.perf_counter()
    settings = settings or MaskSettings()
    keypoint_model = model.load(model_in)
    mono = keypoint_model.input_kind == "mono"  # the mask is trained for the model's input
    frames = extract(items, progress, mono, augment)
    originals = [f for f in frames if not f.copy]
    validation = held_out_groups([f.item.source for f in originals],
                                 [f.group for f in originals], seed=seed)
    grouped_judge = None
    if settings.keypoint_votes > 0 and sorted(
            keypoint_model.metadata.get("validation", {}).get("groups", [])) == \
            sorted(validation):
        grouped_judge = KeypointJudge(
            keypoint_model.ensemble, features.column_indices(keypoint_model.feature_names),
            keypoint_model.operating_threshold)
    fold_judges: dict[str, KeypointJudge] = {}
    if loso and settings.keypoint_votes > 0 and keypoint_store is not None:
        fold_judges = fold_keypoint_judges(keypoint_store, keypoint_model, seed, jobs)
    train = [f for f in frames if f.group not in validation]
    val = [f for f in originals if f.group in validation]
    x, y, g = training_rows(train, per_class, seed)
    estimator, params = fit(x, y, g, n_iter, seed, jobs)
    forest = to_ensemble(estimator)
    if progress:
        print(f"mask forest {params} from {len(y)} cells", file=sys.stderr)
    report_dir.mkdir(parents=True, exist_ok=True)
    gallery: list = []
    summary: dict[str, Any] = {
        "cell_px": dense_mask.CELL_PX, "params": params, "training_cells": int(len(y)),
        "input": keypoint_model.input_kind,
        "augment": augment.spec if augment is not None else None,
        "validation_groups": sorted(validation), "band_px": mask_scoring.BAND_PX,
        "targets": {"sky_share_outside_band_max": mask_scoring.SKY_SHARE_TARGET,
                    "non_sky_found_outside_band_min": mask_scoring.NON_SKY_FOUND_TARGET},
        "keypoint_votes": {"votes": settings.keypoint_votes, "share": settings.keypoint_share,
                           "grouped": grouped_judge is not None,
                           "leave_one_source_out": bool(fold_judges)},
        "grouped": {str(d): mask_scoring.summarise(c)
                    for d, c in judge(val, forest, orb_settings, dilations, settings,
                                      grouped_judge, mono=mono, thresholds=THRESHOLDS).items()},
    }
    if loso:
        variants: list[int | str] = [*dilations, *map(threshold_key, THRESHOLDS)]
        held: dict[int | str, list] = {d: [] for d in variants}
        for source in sorted({f.item.source for f in frames}):
            others = [f for f in frames if f.item.source != source]
            xs, ys, gs = training_rows(others, per_class, seed)
            fold, _ = fit(xs, ys, gs, n_iter, seed, jobs, params)
            counts = judge([f for f in originals if f.item.source == source], to_ensemble(fold),
                           orb_settings, dilations, settings, fold_judges.get(source), gallery,
                           mono, THRESHOLDS)
            for d in held:
                held[d].extend(counts[d])
            if progress:
                print(f"  left out {source}", file=sys.stderr)
        summary["leave_one_source_out"] = {str(d): mask_scoring.summarise(held[d])
                                           for d in held}
        summary["no_harm_threshold"] = no_harm_threshold(summary["leave_one_source_out"])
        _worst_frames_figure(report_dir / "mask_worst_frames.jpg", gallery)
    rng = np.random.default_rng(seed)
    check_x = x[rng.choice(len(x), min(64, len(x)), replace=False)]
    # the mask's own operating point: its no-harm threshold when the sources were left out
    operating = float(summary.get("no_harm_threshold", settings.threshold))
    meta = {"schema": dense_mask.CELL_SCHEMA, "feature_names": list(CELL_FEATURE_NAMES),
            "cell_px": dense_mask.CELL_PX, "hyperparameters": params,
            "training_cells": int(len(y)), "validation_groups": sorted(validation),
            "augment": augment.spec if augment is not None else None,
            "operating_threshold": operating}
    digest = model.with_mask(model_in, model_out, forest, meta,
                             (check_x, estimator.predict_proba(check_x)[:, 1]))
    summary["model"] = {"path": str(model_out), "sha256": digest, "n_trees": forest.n_trees,
                        "depth": forest.depth}
    summary["seconds"] = round(time.perf_counter() - t0, 1)
    (report_dir / "mask_report.json").write_text(json.dumps(summary, indent=1))
    (report_dir / "mask_report.md").write_text(markdown(summary))
    return summary


def _pct(v: float) -> str:
    return f"{100 * v:.1f}%"


def _votes_line(summary: dict[str, Any]) -> str:
    v = summary.get("keypoint_votes", {})
    if not v.get("votes"):
        return "Keypoint votes off (`mask.keypoint_votes` 0): the cell forest alone."
    where = {True: "with", False: "without"}
    return (f"Keypoint votes (`mask.keypoint_votes` {v['votes']}, `mask.keypoint_share` "
            f"{v['share']}): grouped {where[v['grouped']]} them (the keypoint model validated "
            f"on the same groups), left out {where[v['leave_one_source_out']]} them (keypoint "
            "models refitted without each source, from the keypoint sample store); a table "
            "without them is the cell forest alone.")


def markdown(summary: dict[str, Any]) -> str:
    """The report: per source, grouped and left out, at dilate_px 0, then the dilation table."""
    band = summary["band_px"]
    lines = [f"# Dense sky mask ({summary.get('input', 'colour')} input): accuracy as a SLAM "
             "front end uses it", "",
             f"Cells of {summary['cell_px']} px, forest {summary['params']}, "
             f"{summary['training_cells']} training cells. ORB (the node's settings) detects with "
             f"the mask (`detectAndCompute(image, mask)`); *sky share*: detected keypoints in "
             f"true sky; *non-sky found*: non-sky keypoints of the unmasked run still found. "
             f"*outside* / *band*: more / less than {band} px from the true sky boundary. "
             f"Targets outside the band: sky share <= {_pct(mask_scoring.SKY_SHARE_TARGET)}, "
             f"non-sky found >= {_pct(mask_scoring.NON_SKY_FOUND_TARGET)}.", "",
             _votes_line(summary), ""]
    header = ("| source | frames | sky IoU | sky share outside | non-sky found outside | "
              "sky share band | non-sky found band | sky share all | non-sky found all | "
              "targets |")
    for key, title in (("grouped", "Grouped split (the shipped forest, validation groups)"),
                       ("leave_one_source_out", "Each source left out of training")):
        if key not in summary:
            continue
        lines += [f"## {title}, dilate_px 0", "", header, "|" + "---|" * 10]
        for source, r in summary[key]["0"].items():
            lines.append(
                f"| {source} | {r['frames']} | {r['sky_iou']:.3f} | "
                f"{_pct(r['sky_share_outside_band'])} | {_pct(r['non_sky_found_outside_band'])} | "
                f"{_pct(r['sky_share_in_band'])} | {_pct(r['non_sky_found_in_band'])} | "
                f"{_pct(r['sky_share_all'])} | {_pct(r['non_sky_found_all'])} | "
                f"{'met' if r['meets_targets'] else 'not met'} |")
        lines.append("")
    for key in ("grouped", "leave_one_source_out"):
        if key not in summary:
            continue
        lines += [f"## Trade-off over mask.dilate_px ({key.replace('_', ' ')}): sky share / "
                  "non-sky found, in the band and outside it", "",
                  "| dilate_px | source | band: sky share | band: non-sky found | "
                  "outside: sky share | outside: non-sky found |", "|---|---|---|---|---|---|"]
        for d, block in summary[key].items():
            if d.startswith("t"):
                continue
            for source, r in block.items():
                lines.append(f"| {d} | {source} | {_pct(r['sky_share_in_band'])} | "
                             f"{_pct(r['non_sky_found_in_band'])} | "
                             f"{_pct(r['sky_share_outside_band'])} | "
                             f"{_pct(r['non_sky_found_outside_band'])} |")
        lines.append("")
    for key in ("grouped", "leave_one_source_out"):
        rows = {d: b for d, b in summary.get(key, {}).items() if d.startswith("t")}
        if not rows:
            continue
        lines += [f"## Trade-off over mask.threshold ({key.replace('_', ' ')}, dilate_px 0): "
                  "non-sky found / sky share, all keypoints", "",
                  "| mask.threshold | " + " | ".join(s for s in next(iter(rows.values()))) + " |",
                  "|---|" + "---|" * len(next(iter(rows.values())))]
        for d, block in rows.items():
            lines.append(f"| {d[1:]} | " + " | ".join(
                f"{_pct(r['non_sky_found_all'])} / {_pct(r['sky_share_all'])}"
                for r in block.values()) + " |")
        lines.append("")
    if "no_harm_threshold" in summary:
        lines += [f"No-harm `mask.threshold` (the lowest at which every source left out finds "
                  f"{_pct(NO_HARM_NON_SKY_FOUND)} of its non-sky keypoints): "
                  f"**{summary['no_harm_threshold']:.2f}**.", ""]
    if "leave_one_source_out" in summary:
        lines += ["Worst frames per source (sky IoU, sources left out; image | truth | mask, sky "
                  "shaded blue): `mask_worst_frames.jpg`.", ""]
    return "\n".join(lines)

