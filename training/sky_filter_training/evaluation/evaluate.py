"""``sky-filter evaluate``: what the filter does to labelled images, beside baselines.

Every keypoint the pipeline finds is scored against the sky mask (centre pixel; void dropped),
for the model and, on the same keypoints, for (a) no filtering, (b) a static mask as vSLAM
stacks use today (a centre disc for an upward fisheye, the upper part for a forward camera, its
size chosen per source on the fit data) and (c) the classical Shen-Wang sky detector.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros.filter import dense_mask, overlay
from sky_filter_ros.filter.features import as_mono, to_bgr
from sky_filter_ros.filter.fov import FieldOfView, detect_fov
from sky_filter_ros.filter.pipeline import SkyFilter
from sky_filter_training.evaluation import mask_scoring, scoring, sky_detector
from sky_filter_training.evaluation.datasets import LabelledImage
from sky_filter_training.evaluation.degrade import Degradation
from sky_filter_training.evaluation.labels import label_keypoints, tree_convention

STATIC_FRACTIONS = np.round(np.arange(0.05, 0.96, 0.05), 2)


@dataclass
class ImageScore:
    image_id: str
    source: str
    points: np.ndarray
    label: np.ndarray
    boundary_distance: np.ndarray
    model: np.ndarray
    probability: np.ndarray  # the model's P(sky), for the trade-off over sky_threshold
    shen_wang: np.ndarray
    radius_norm: np.ndarray
    y_norm: np.ndarray
    is_circle: bool
    model_ms: float
    shen_wang_ms: float


def as_fed(image: np.ndarray, item: LabelledImage, mono: bool,
           degradation: Degradation | None) -> np.ndarray:
    """The frame as the evaluation feeds it: blurred first (``degradation``: the optics),
    then greyed (``mono``: the sensor)."""
    if degradation is not None:
        image = degradation.apply(image, item.image_id)
    return as_mono(image) if mono else image


def score_image(sky_filter: SkyFilter, item: LabelledImage, convention: str = "as-labelled",
                mono: bool = False, degradation: Degradation | None = None,
                ) -> tuple[ImageScore, np.ndarray, FieldOfView]:
    """One image's keypoints scored against its mask, as labelled or in the tree convention;
    ``mono``: as a greyscale camera would give the frame (mono8), colour discarded;
    ``degradation``: a blurred copy of the frame (:mod:`.degrade`), scored against the mask."""
    image, sky, void = item.load()
    image = as_fed(image, item, mono, degradation)
    if convention == "tree":
        sky = tree_convention(sky)
    t0 = time.perf_counter()
    result = sky_filter.process(image)
    t1 = time.perf_counter()
    shen_wang = sky_detector.classify(image, result.points, result.fov)
    t2 = time.perf_counter()
    labels = label_keypoints(result.points, sky, void)
    k = labels.keep
    fov = result.fov
    return ImageScore(
        item.image_id, item.source, result.points[k], labels.is_sky[k],
        labels.boundary_distance[k], result.is_sky[k], result.sky_probability[k], shen_wang[k],
        fov.radius_norm(result.points[k]), result.points[k, 1] / image.shape[0], fov.is_circle,
        (t1 - t0) * 1e3, (t2 - t1) * 1e3), image, fov


def static_region(radius_norm: np.ndarray, y_norm: np.ndarray, is_circle: bool,
                  fraction: float) -> np.ndarray:
    """The static region called sky: centre disc (fisheye) or upper part (forward camera)."""
    return radius_norm < fraction if is_circle else y_norm < fraction


def static_mask(score: ImageScore, fraction: float) -> np.ndarray:
    return static_region(score.radius_norm, score.y_norm, score.is_circle, fraction)


def fit_static_fractions(scores: list[ImageScore]) -> dict[str, float]:
    """Per source, the region size that maximises balanced accuracy on ``scores``."""
    chosen = {}
    for source in sorted({s.source for s in scores}):
        part = [s for s in scores if s.source == source]
        label = np.concatenate([s.label for s in part])

        def bacc(f: float, part=part, label=label) -> float:
            pred = np.concatenate([static_mask(s, f) for s in part]).astype(np.float32)
            v = scoring.scores(label, pred, 0.5).balanced_accuracy
            return -1.0 if np.isnan(v) else v
        chosen[source] = float(max(STATIC_FRACTIONS, key=bacc))
    return chosen


def _method_scores(label, predicted, distance) -> dict:
    out = {}
    for subset, keep in (("all", np.ones(len(label), bool)),
                         ("outside_boundary_band", distance > scoring.BOUNDARY_BAND_PX)):
        sc = scoring.scores(label[keep], predicted[keep].astype(np.float32), 0.5)
        s = sc.as_dict()
        s["sky_removed_share"] = s.pop("sky_recall")
        s["non_sky_kept_share"] = sc.non_sky_kept
        s.pop("roc_auc")
        out[subset] = s
    return out


def summarise(scores: list[ImageScore], fractions: dict[str, float],
              threshold: float | None = None) -> dict:
    def methods(part: list[ImageScore]) -> dict:
        label = np.concatenate([s.label for s in part])
        distance = np.concatenate([s.boundary_distance for s in part])
        preds = {
            "model": np.concatenate([s.model for s in part]),
            "no_filter": np.zeros(len(label), bool),
            "static_mask": np.concatenate([static_mask(s, fractions[s.source]) for s in part]),
            "shen_wang": np.concatenate([s.shen_wang for s in part]),
        }
        return {name: _method_scores(label, p, distance) for name, p in preds.items()}

    out = {"total": methods(scores), "per_source": {}, "per_image": {},
           "static_mask_fractions": fractions,
           "ms_per_frame": {"model_pipeline": float(np.mean([s.model_ms for s in scores])),
                            "shen_wang": float(np.mean([s.shen_wang_ms for s in scores]))}}
    for source in sorted({s.source for s in scores}):
        out["per_source"][source] = methods([s for s in scores if s.source == source])
    for s in scores:
        out["per_image"][s.image_id] = methods([s])["model"]["all"]
    out.update(threshold_trade_off(scores, threshold))
    return out


def threshold_trade_off(scores: list[ImageScore], threshold: float | None = None) -> dict:
    """Per source, the model's sky removed / non-sky kept over ``sky_threshold`` (the table's
    steps, the one in use, ``threshold``, and the suggested ones), and the lowest threshold
    that keeps 95% of its non-sky keypoints (the no-harm rule that chose the shipped
    default): what to set for a camera whose frames a user has labelled."""
    label = np.concatenate([s.label for s in scores])
    probability = np.concatenate([s.probability for s in scores])
    source = np.concatenate([np.full(len(s.label), s.source) for s in scores])
    suggested = {str(src): scoring.no_harm_threshold(label[source == src],
                                                    probability[source == src],
                                                    source[source == src])
                 for src in np.unique(source)}
    steps = {round(float(t), 2) for t in TRADE_OFF_THRESHOLDS} | set(suggested.values())
    if threshold is not None:
        steps.add(round(float(threshold), 2))
    return {"thresholds": scoring.threshold_table(label, probability, source,
                                                  tuple(sorted(steps))),
            "suggested_sky_threshold": suggested}


#: the sky_threshold values of the trade-off table: 0.3 and 0.4, then 0.05 steps from the
#: rule's floor, 0.5, to 0.95, and 0.99 (the rule suggests none below the floor)
TRADE_OFF_THRESHOLDS = (0.3, 0.4, *(float(t) for t in np.round(np.arange(
    scoring.THRESHOLD_FLOOR, 0.951, 0.05), 2)), 0.99)


def trade_off_table(summary: dict) -> str:
    """Per source: sky removed and non-sky kept at each sky_threshold, and the one suggested."""
    lines = []
    for source, suggested in summary["suggested_sky_threshold"].items():
        rows = summary["thresholds"][source]
        lines.append(f"{source}: sky_threshold  sky removed  non-sky kept  bal.acc")
        for t, r in rows.items():
            mark = "  <- suggested" if float(t) == suggested else ""
            lines.append(f"{'':{len(source)}s}  {t:>13s}  {r['sky_recall']:11.3f}  "
                         f"{r['non_sky_kept']:12.3f}  {r['balanced_accuracy']:7.3f}{mark}")
        lines.append(f"suggested sky_threshold for {source}: {suggested:.2f} (the lowest that "
                     "keeps 95% of its non-sky keypoints)")
    return "\n".join(lines)


def evaluate(sky_filter: SkyFilter, items: list[LabelledImage], out_dir: Path | None,
             fit_items: list[LabelledImage] | None = None,
             convention: str = "as-labelled", mono: bool = False,
             degradation: Degradation | None = None) -> dict:
    """Score every item; write summary.json and overlays (beside the masks' names) to out_dir."""
    scores = []
    for item in items:
        score, image, fov = score_image(sky_filter, item, convention, mono, degradation)
        scores.append(score)
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            result_points, is_sky = score.points, score.model
            drawn = overlay.draw(image, result_points, is_sky, fov,
                                 f"{item.image_id}: removed {int(is_sky.sum())} of "
                                 f"{len(is_sky)}")
            cv2.imwrite(str(out_dir / (item.image_id.replace("/", "__") + "_overlay.png")), drawn)
    fit_scores = scores if fit_items is None else [
        score_image(sky_filter, i, convention, mono, degradation)[0] for i in fit_items]
    fractions = fit_static_fractions(fit_scores)
    summary = summarise(scores, fractions, sky_filter.settings.sky_threshold)
    summary["model_id"] = sky_filter.model.model_id
    summary["sky_threshold"] = sky_filter.settings.sky_threshold
    summary["images"] = len(items)
    summary["label_convention"] = convention
    summary["input"] = ("mono (greyscale)" if mono else "colour") + (
        f", blurred ({degradation.spec})" if degradation else "")
    summary["static_mask_fit_on"] = "the evaluated images (optimistic for the static mask)" \
        if fit_items is None else f"{len(fit_items)} separate images"
    if out_dir is not None:
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True))
    return summary


def table(summary: dict) -> str:
    """A plain-text comparison of the methods, total and per source."""
    lines = [f"{'':28s} {'bal.acc':>8s} {'sky prec':>8s} {'sky removed':>11s} "
             f"{'non-sky kept':>12s}"]
    blocks = [("total", summary["total"])] + list(summary["per_source"].items())
    for name, block in blocks:
        for method, s in block.items():
            a = s["all"]
            lines.append(f"{name + ' / ' + method:28s} {a['balanced_accuracy']:8.3f} "
                         f"{a['sky_precision']:8.3f} {a['sky_removed_share']:11.3f} "
                         f"{a['non_sky_kept_share']:12.3f}")
    return "\n".join(lines)


def evaluate_masks(sky_filter: SkyFilter, items: list[LabelledImage], mono: bool = False,
                   degradation: Degradation | None = None) -> dict[str, dict[str, float]]:
    """The filter's dense mask on every item, judged as a SLAM front end uses it
    (:mod:`~sky_filter_training.evaluation.mask_scoring`), per source and pooled. Each image is its
    own camera here: its field of view is detected on it."""
    orb = sky_filter.settings.orb.create()
    counts = []
    for item in items:
        image, sky, void = item.load()
        image = as_fed(image, item, mono, degradation)
        fov = detect_fov(image, sky_filter.settings.fov.margin) \
            if sky_filter.settings.fov.mode == "auto" else None
        result = sky_filter.process(image, fov=fov, with_mask=True)
        assert result.usable is not None  # with_mask: a mask or IncompatibleModel
        inside = dense_mask.fov_mask(result.fov, *image.shape[:2])
        counts.append((item.source, mask_scoring.score_masks(orb, to_bgr(image), sky, void,
                                                             inside, [result.usable])[0]))
    return mask_scoring.summarise(counts)


def mask_table(summary: dict[str, dict[str, float]]) -> str:
    lines = [f"{'dense mask':18s} {'sky IoU':>8s} {'sky share out':>13s} "
             f"{'non-sky found out':>17s} {'sky share band':>14s} {'non-sky found band':>18s}"]
    for source, r in summary.items():
        lines.append(f"{source:18s} {r['sky_iou']:8.3f} {r['sky_share_outside_band']:13.3f} "
                     f"{r['non_sky_found_outside_band']:17.3f} {r['sky_share_in_band']:14.3f} "
                     f"{r['non_sky_found_in_band']:18.3f}")
    return "\n".join(lines)
