"""Scores of sky probabilities against labels, per source and pooled, on the chosen keypoints.

The headline is the mean over sources of the per-source balanced accuracy: a pooled figure
rewards a model for telling the cameras apart (each has its own sky share), not the sky.
"""

from __future__ import annotations

import numpy as np
from sklearn.metrics import confusion_matrix, roc_auc_score

BOUNDARY_BAND_PX = 5.0


def scores(label: np.ndarray, probability: np.ndarray, threshold: float) -> dict:
    """Accuracy, balanced accuracy, sky precision / recall / F1, ROC AUC, confusion matrix."""
    label = np.asarray(label, bool)
    predicted = np.asarray(probability) >= threshold
    tn, fp, fn, tp = confusion_matrix(label, predicted, labels=[False, True]).ravel()
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    specificity = tn / (tn + fp) if tn + fp else float("nan")
    f1 = 2 * precision * recall / (precision + recall) if tp else 0.0
    both = 0 < label.sum() < len(label)
    return {
        "keypoints": int(len(label)),
        "sky_share": float(label.mean()) if len(label) else float("nan"),
        "accuracy": float((tp + tn) / max(len(label), 1)),
        "balanced_accuracy": float(np.nanmean([recall, specificity])) if both else float("nan"),
        "sky_precision": float(precision),
        "sky_recall": float(recall),
        "sky_f1": float(f1),
        "roc_auc": float(roc_auc_score(label, probability)) if both else float("nan"),
        "confusion": {"tn": int(tn), "fp": int(fp), "fn": int(fn), "tp": int(tp)},
    }


def breakdown(label: np.ndarray, probability: np.ndarray, source: np.ndarray,
              boundary_distance: np.ndarray, threshold: float) -> dict:
    """Scores per source and pooled, on all keypoints and outside the boundary band."""
    out: dict = {}
    for subset, keep in (("all", np.ones(len(label), bool)),
                         ("outside_boundary_band", boundary_distance > BOUNDARY_BAND_PX)):
        part = {"pooled": scores(label[keep], probability[keep], threshold)}
        for s in np.unique(source):
            j = keep & (source == s)
            if j.any():
                part[str(s)] = scores(label[j], probability[j], threshold)
        per_source = [v["balanced_accuracy"] for k, v in part.items() if k != "pooled"]
        part["mean_per_source_balanced_accuracy"] = float(np.nanmean(per_source))
        part["min_per_source_balanced_accuracy"] = float(np.nanmin(per_source))
        out[subset] = part
    return out


#: The operating threshold is never below this: under the balanced training priors a keypoint
#: with p < 0.5 is more likely not sky, and on a robot a lost ground keypoint costs more than a
#: kept sky one. The report's threshold table shows what other values trade.
THRESHOLD_FLOOR = 0.5


def best_threshold(label: np.ndarray, probability: np.ndarray, source: np.ndarray,
                   floor: float = THRESHOLD_FLOOR) -> float:
    """The threshold in [floor, 0.8] (0.05 steps) that maximises the mean of per-source
    balanced accuracy."""
    candidates = np.round(np.arange(floor, 0.81, 0.05), 2)

    def mean_bacc(t: float) -> float:
        return float(np.nanmean([scores(label[source == s], probability[source == s], t)
                                 ["balanced_accuracy"] for s in np.unique(source)]))
    return float(max(candidates, key=mean_bacc))


def threshold_table(label: np.ndarray, probability: np.ndarray, source: np.ndarray,
                    thresholds=(0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)) -> dict:
    """Sky precision / recall and balanced accuracy per source over thresholds."""
    table: dict = {}
    for s in ["pooled", *map(str, np.unique(source))]:
        j = np.ones(len(label), bool) if s == "pooled" else source == s
        table[s] = {f"{t:.1f}": {k: scores(label[j], probability[j], t)[k]
                                 for k in ("sky_precision", "sky_recall", "balanced_accuracy")}
                    for t in thresholds}
    return table
