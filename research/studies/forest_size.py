"""What the forest's size buys on the cameras it was trained on, and on a camera it never saw.

Two of the targets pull apart, and this study measures how: the grouped validation (other
frames of the training cameras) rewards deeper forests, while a source left out of training
does best with the shallow ones the search keeps. Each forest of ``FORESTS`` (or ``--forests``)
is fitted with the model file's features, balancing, ``max_features`` and threshold, with no
search per fit (as :mod:`few_shot` and :mod:`learning_curve`):

- ``grouped``: on the grouped split's training part (:func:`samples.held_out_groups` with the
  model file's split seed), scored on every keypoint of its validation groups;
- ``left_out``: without each source in turn, scored on every keypoint of it, for ``seeds``
  seeds (the undersampling and the forest).

Its node count (the model file grows with it: 0.25 MB for the shipped 4,921 nodes, 1.0 MB for
44,608, 4.4 MB for 216,154) and the node's classification time for 2000 keypoints are given
beside the scores: what the forest would cost on a robot, the other half of the choice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from research.studies.few_shot import add_scores
from sky_filter_training import fit, samples
from sky_filter_training.convert import to_ensemble
from sky_filter_training.evaluation import scoring as metrics
from sky_filter_training.samples import Samples

#: trees, depth (None: grown until leaves are pure or ``min_samples_leaf``), min_samples_leaf:
#: the shipped forest's size, more of its trees, deeper ones, and scikit-learn's default forest
FORESTS: tuple[fit.Forest, ...] = tuple(fit.Forest(*size) for size in (
    (27, 7, 17), (64, 7, 17), (27, 10, 17), (32, 14, 2), (100, None, 1)))
SETTINGS = ("grouped", "left_out")


@dataclass(frozen=True)
class Point:
    """One source scored by one forest, on the grouped split or left out of training."""

    forest: fit.Forest
    setting: str  # one of SETTINGS
    source: str
    seed: int
    scores: metrics.Scores


@dataclass(frozen=True)
class Cost:
    """What one forest, fitted on the grouped training part, costs the node."""

    nodes: int
    classify_ms: float  # the node's traversal, 2000 keypoints, median


def run(store: Samples, columns: np.ndarray, forests: tuple[fit.Forest, ...], max_features: object,
        threshold: float, seeds: int = 3, kind: str = "rf",
        balancing: samples.Balancing = samples.Balancing(), seed: int = 0,
        split_seed: int = 0) -> tuple[list[Point], dict[fit.Forest, Cost]]:
    """Every forest on the grouped split (seed ``seed``) and with each source left out
    (``seeds`` seeds from ``seed``); its cost from the grouped fit."""
    train, test = samples.group_split(store, seed=split_seed)
    x_test, test_source = store.x[test][:, columns], store.source[test]
    grouped_rows = balancing.rows(store, train, seed)
    # per left-out source: its rows, their features, and each seed's balanced training rows,
    # the same for every forest
    left_out = {held: (np.flatnonzero(store.source == held),
                       [(s, balancing.rows(store, np.flatnonzero(store.source != held), s))
                        for s in range(seed, seed + seeds)])
                for held in sorted(set(store.sources))}
    points: list[Point] = []
    costs: dict[fit.Forest, Cost] = {}
    for forest in forests:
        hyperparameters = forest.hyperparameters(max_features)
        estimator = fit.fixed_fit(store, grouped_rows, columns, kind, hyperparameters, seed)
        p = estimator.predict_proba(x_test)[:, 1]
        for source in sorted(set(store.sources)):
            mine = test_source == source
            points.append(Point(forest, "grouped", source, seed,
                                metrics.scores(store.label[test][mine], p[mine], threshold)))
        ensemble = to_ensemble(estimator)
        costs[forest] = Cost(ensemble.n_nodes, fit.predict_ms_per_2000(ensemble, x_test))
        for held, (held_rows, fits) in left_out.items():
            x_held = store.x[held_rows][:, columns]
            for s, rows in fits:
                p = fit.fixed_fit_probability(store, rows, columns, kind, hyperparameters, s,
                                              x_held)
                points.append(Point(forest, "left_out", held, s,
                                    metrics.scores(store.label[held_rows], p, threshold)))
    return points, costs


def summary(points: list[Point], costs: dict[fit.Forest, Cost]
            ) -> dict[str, dict[str, dict[str, dict[str, list[float]]]]]:
    """Per forest, per setting, per source: each fit's balanced accuracy, ROC AUC, sky removed
    and non-sky kept; and per forest its ``cost`` (nodes, classification ms)."""
    out: dict[str, dict] = {}
    for p in points:
        add_scores(out.setdefault(p.forest.label, {}).setdefault(p.setting, {}), p.source,
                   p.scores)
    for forest, cost in costs.items():
        out.setdefault(forest.label, {})["cost"] = {"nodes": cost.nodes,
                                                    "classify_ms_per_2000": cost.classify_ms}
    return out


def _means_per_seed(points: list[Point], forest: fit.Forest, setting: str) -> list[float]:
    """The mean of per-source balanced accuracy of each seed's fits."""
    seeds = sorted({p.seed for p in points if p.forest == forest and p.setting == setting})
    return [float(np.mean([p.scores.balanced_accuracy for p in points
                           if p.forest == forest and p.setting == setting and p.seed == s]))
            for s in seeds]


def markdown(points: list[Point], costs: dict[fit.Forest, Cost], threshold: float) -> str:
    """A row per forest: its cost, the grouped mean (lowest source) and the left-out mean
    (range over the seeds; lowest source); then per source, both settings."""
    table = summary(points, costs)
    forests = list(dict.fromkeys(p.forest for p in points))
    sources = sorted({p.source for p in points})
    seeds = len({p.seed for p in points if p.setting == "left_out"})
    lines = [f"Every keypoint scored at threshold {threshold:.2f}. Grouped: the grouped split's "
             "validation groups, one fit on its training part. Left out: each source scored by "
             f"forests fitted without it, {seeds} seed(s). Mean of per-source balanced "
             "accuracy; nodes and the node's classification time (2000 keypoints, this machine) "
             "of the grouped fit.", "",
             "| forest | nodes | classify ms / 2000 | grouped: mean (lowest source) | "
             "left out: mean (range over seeds; lowest source) | left out: mean ROC AUC |",
             "|---|---|---|---|---|---|"]
    for forest in forests:
        rows = table[forest.label]
        grouped = [np.mean(rows["grouped"][s]["balanced_accuracy"]) for s in sources]
        left = [np.mean(rows["left_out"][s]["balanced_accuracy"]) for s in sources]
        per_seed = _means_per_seed(points, forest, "left_out")
        auc = np.mean([np.mean(rows["left_out"][s]["roc_auc"]) for s in sources])
        cost = costs[forest]
        lines.append(f"| {forest.label} | {cost.nodes} | {cost.classify_ms:.2f} | "
                     f"{np.mean(grouped):.3f} ({min(grouped):.3f}) | {np.mean(left):.3f} "
                     f"({min(per_seed):.3f}-{max(per_seed):.3f}; {min(left):.3f}) | {auc:.3f} |")
    lines += ["", "Per source: balanced accuracy grouped / left out (mean over the seeds), and "
              "ROC AUC left out.", "",
              "| forest | " + " | ".join(sources) + " |", "|---|" + "---|" * len(sources)]
    for forest in forests:
        rows = table[forest.label]
        cells = [f"{np.mean(rows['grouped'][s]['balanced_accuracy']):.3f} / "
                 f"{np.mean(rows['left_out'][s]['balanced_accuracy']):.3f} "
                 f"(AUC {np.mean(rows['left_out'][s]['roc_auc']):.3f})" for s in sources]
        lines.append(f"| {forest.label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
