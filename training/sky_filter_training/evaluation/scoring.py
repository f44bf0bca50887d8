"""Scores of sky probabilities against labels, per source and pooled, on the chosen keypoints.

The headline is the mean over sources of the per-source balanced accuracy: a pooled figure
rewards a model for telling the cameras apart (each has its own sky share), not the sky.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from sklearn.metrics import confusion_matrix, roc_auc_score

BOUNDARY_BAND_PX = 5.0
SUBSETS = ("all", "outside_boundary_band")


@dataclass(frozen=True)
class Confusion:
    tn: int
    fp: int
    fn: int
    tp: int


@dataclass(frozen=True)
class Scores:
    """Scores of sky decisions on one set of keypoints (sky is the positive class)."""

    keypoints: int
    sky_share: float
    accuracy: float
    balanced_accuracy: float
    sky_precision: float
    sky_recall: float  # the share of sky keypoints removed
    sky_f1: float
    roc_auc: float
    confusion: Confusion

    @property
    def non_sky_kept(self) -> float:
        """The share of non-sky keypoints kept: what a vSLAM front end needs most."""
        c = self.confusion
        return c.tn / (c.tn + c.fp) if c.tn + c.fp else float("nan")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class SubsetScores:
    """Pooled and per-source scores of one subset of keypoints."""

    pooled: Scores
    per_source: dict[str, Scores]

    @property
    def mean_per_source_balanced_accuracy(self) -> float:
        return float(np.nanmean([v.balanced_accuracy for v in self.per_source.values()]))

    @property
    def min_per_source_balanced_accuracy(self) -> float:
        return float(np.nanmin([v.balanced_accuracy for v in self.per_source.values()]))

    def as_dict(self) -> dict[str, Any]:
        """The report's JSON layout: pooled and each source side by side, then the means."""
        return {"pooled": self.pooled.as_dict(),
                **{k: v.as_dict() for k, v in self.per_source.items()},
                "mean_per_source_balanced_accuracy": self.mean_per_source_balanced_accuracy,
                "min_per_source_balanced_accuracy": self.min_per_source_balanced_accuracy}


def scores(label: np.ndarray, probability: np.ndarray, threshold: float) -> Scores:
    """Accuracy, balanced accuracy, sky precision / recall / F1, ROC AUC, confusion matrix."""
    label = np.asarray(label, bool)
    predicted = np.asarray(probability) >= threshold
    tn, fp, fn, tp = (int(v) for v in
                      confusion_matrix(label, predicted, labels=[False, True]).ravel())
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    specificity = tn / (tn + fp) if tn + fp else float("nan")
    f1 = 2 * precision * recall / (precision + recall) if tp else 0.0
    both = 0 < label.sum() < len(label)
    return Scores(
        keypoints=int(len(label)),
        sky_share=float(label.mean()) if len(label) else float("nan"),
        accuracy=float((tp + tn) / max(len(label), 1)),
        balanced_accuracy=float(np.nanmean([recall, specificity])) if both else float("nan"),
        sky_precision=float(precision),
        sky_recall=float(recall),
        sky_f1=float(f1),
        roc_auc=float(roc_auc_score(label, probability)) if both else float("nan"),
        confusion=Confusion(tn, fp, fn, tp),
    )


def breakdown(label: np.ndarray, probability: np.ndarray, source: np.ndarray,
              boundary_distance: np.ndarray, threshold: float) -> dict[str, SubsetScores]:
    """Scores per source and pooled, on all keypoints and outside the boundary band."""
    out: dict[str, SubsetScores] = {}
    for subset, keep in zip(SUBSETS, (np.ones(len(label), bool),
                                      boundary_distance > BOUNDARY_BAND_PX), strict=True):
        per_source = {}
        for s in np.unique(source):
            j = keep & (source == s)
            if j.any():
                per_source[str(s)] = scores(label[j], probability[j], threshold)
        out[subset] = SubsetScores(scores(label[keep], probability[keep], threshold), per_source)
    return out


def breakdown_dict(b: dict[str, SubsetScores]) -> dict[str, Any]:
    """A breakdown in the report's JSON layout."""
    return {k: v.as_dict() for k, v in b.items()}


#: The operating threshold is never below this: under the balanced training priors a keypoint
#: with p < 0.5 is more likely not sky, and on a robot a lost ground keypoint costs more than a
#: kept sky one. The report's threshold table shows what other values trade.
THRESHOLD_FLOOR = 0.5


#: Do no harm: a vSLAM front end loses more from a good corner thrown away than from a sky
#: corner kept (RANSAC absorbs a few per cent of outliers; a facade corner removed is gone), and
#: on most cameras sky is rare. The operating threshold keeps at least this share of the
#: non-sky keypoints on every source it is judged on, and removes as much sky as that allows.
NO_HARM_NON_SKY_KEPT = 0.95
#: What training asks of its own out-of-fold calls so that a camera it has never seen keeps
#: NO_HARM_NON_SKY_KEPT: the worst of four or five training sources is a mild estimate of the
#: worst camera to come. Measured nested (each source left out of the whole fit, the threshold
#: chosen on the other four's out-of-fold calls): asking 0.95 of them, the source left out
#: kept 0.855-1.000 (the camera at sea under haze the lowest); 0.97, 0.892-1.000; 0.98,
#: 0.963-1.000, at a mean sky removed of 0.217 against 0.423 (docs/accuracy.md).
NO_HARM_OUT_OF_FOLD_KEPT = 0.98
#: what the sky removed is compared with in the reports (not a constraint of the rule)
SKY_REMOVED_TARGET = 0.70
THRESHOLD_STEP = 0.01
THRESHOLD_CEILING = 0.99


def threshold_candidates(floor: float = THRESHOLD_FLOOR) -> np.ndarray:
    """The thresholds the rule chooses from: ``floor`` to 0.99 in steps of 0.01."""
    return np.round(np.arange(floor, THRESHOLD_CEILING + 1e-9, THRESHOLD_STEP), 2)


def non_sky_kept_curve(label: np.ndarray, probability: np.ndarray,
                       thresholds: np.ndarray) -> np.ndarray:
    """Share of the non-sky keypoints kept (p < t) at each threshold; NaN without any."""
    p = np.sort(np.asarray(probability)[~np.asarray(label, bool)])
    if len(p) == 0:
        return np.full(len(thresholds), np.nan)
    return np.searchsorted(p, thresholds, side="left") / len(p)


def no_harm_threshold(label: np.ndarray, probability: np.ndarray, source: np.ndarray,
                      kept: float = NO_HARM_NON_SKY_KEPT,
                      floor: float = THRESHOLD_FLOOR) -> float:
    """The lowest threshold of :func:`threshold_candidates` at which every source keeps at
    least ``kept`` of its non-sky keypoints: the most sky removed that does no harm there.
    When no threshold does, the highest at which the worst source keeps the most (the
    least harm)."""
    candidates = threshold_candidates(floor)
    curves = [non_sky_kept_curve(label[source == s], probability[source == s], candidates)
              for s in np.unique(source)]
    curves = [c for c in curves if not np.isnan(c).all()]
    if not curves:
        return float(candidates[0])
    worst = np.min(np.stack(curves), axis=0)
    ok = np.flatnonzero(worst >= kept)
    if len(ok):
        return float(candidates[ok[0]])
    return float(candidates[np.flatnonzero(worst == worst.max())[-1]])


def threshold_table(label: np.ndarray, probability: np.ndarray, source: np.ndarray,
                    thresholds: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6, 0.7, 0.75, 0.8, 0.85, 0.9),
                    ) -> dict[str, dict[str, dict[str, float]]]:
    """Sky precision / recall and balanced accuracy per source over thresholds."""
    table: dict[str, dict[str, dict[str, float]]] = {}
    for s in ["pooled", *map(str, np.unique(source))]:
        j = np.ones(len(label), bool) if s == "pooled" else source == s
        table[s] = {}
        for t in thresholds:
            sc = scores(label[j], probability[j], t)
            table[s][f"{t:.2f}"] = {"sky_precision": sc.sky_precision,
                                    "sky_recall": sc.sky_recall,
                                    "non_sky_kept": sc.non_sky_kept,
                                    "balanced_accuracy": sc.balanced_accuracy}
    return table
