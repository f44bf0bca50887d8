"""What more labelled data would buy on a camera nobody has labelled: more cameras, or more
frames of the cameras there are.

The unseen-camera figure (leave-one-source-out) is below its target, and the two ways to more
data cost very differently: labelling more frames of the same rigs, or recording and labelling
new cameras. Each left-out source is scored on every keypoint, as leave-one-source-out scores it,
by forests fitted on

- ``sources``: every subset of the other sources (1, 2, ... of them), each source giving as many
  rows as the model's balancing lets it: more cameras, and with them more rows;
- ``sources_fixed_rows``: the same subsets, with the rows per class of the smallest one-source
  fit shared out among the subset's sources: more cameras and no more rows, so that variety is
  told apart from volume;
- ``frames``: a share of every other source's images: more frames of the same cameras.

The forest, its features, the balancing and the operating threshold are the model file's, with
no search per fit (as :mod:`few_shot`): the curve is what the data buys, not what a search
finds on it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import combinations

import numpy as np

from research.studies import few_shot
from sky_filter_ros.errors import SettingsError
from sky_filter_training import fit, samples
from sky_filter_training.evaluation import scoring as metrics
from sky_filter_training.samples import Samples

AXES = ("sources", "sources_fixed_rows", "frames")
SHARES = (0.25, 0.5, 1.0)


@dataclass(frozen=True)
class Point:
    """One left-out source scored by one forest."""

    held: str
    axis: str  # one of AXES
    trained_on: tuple[str, ...]
    share: float  # of each training source's images
    seed: int
    rows: int  # balanced training rows
    scores: metrics.Scores

    @property
    def x(self) -> str:
        """Where the point lies on its axis: the count of training sources, or the share."""
        return f"{self.share:g}" if self.axis == "frames" else str(len(self.trained_on))


def _check_share(share: float) -> None:
    if not 0.0 < share <= 1.0:
        raise SettingsError(f"a share of images must be in (0, 1], got {share}")


def image_share(store: Samples, sources: tuple[str, ...], share: float,
                rng: np.random.Generator) -> np.ndarray:
    """Rows of ``share`` of each of ``sources``' images, drawn at random (every image at 1)."""
    _check_share(share)
    per_image = np.asarray(store.sources)
    picked = []
    for source in sources:
        images = np.flatnonzero(per_image == source)
        n = max(1, int(round(share * len(images))))
        picked.append(images if n == len(images) else rng.choice(images, n, replace=False))
    return np.flatnonzero(np.isin(store.image, np.concatenate(picked)))


def _smallest_class(store: Samples, sources: tuple[str, ...]) -> int:
    """The fewest rows of a class that any one of ``sources`` has."""
    source = store.source
    return min(min(int(store.label[m].sum()), int((~store.label[m]).sum()))
               for m in (source == s for s in sources))


def run(store: Samples, columns: np.ndarray, hyperparameters: dict, threshold: float,
        shares: tuple[float, ...] = SHARES, seeds: int = 3, kind: str = "rf",
        balancing: samples.Balancing = samples.Balancing(), seed: int = 0) -> list[Point]:
    """Every left-out source on every axis, ``seeds`` seeds each (which images a share draws,
    the undersampling and the forest)."""
    for share in shares:  # before the first fit, not after the fits of the shares before it
        _check_share(share)
    points = []
    everyone = sorted(set(store.sources))
    for held in everyone:
        others = [s for s in everyone if s != held]
        test = np.flatnonzero(store.source == held)
        x_test, label = store.x[test][:, columns], store.label[test]
        # the smallest class of any one training source: the rows a one-source fit can have,
        # shared out among the sources of every fit on the fixed-rows axis
        budget = _smallest_class(store, tuple(others))
        fits: list[tuple[str, tuple[str, ...], float, samples.Balancing]] = []
        for m in range(1, len(others) + 1):
            for subset in combinations(others, m):
                fits.append(("sources", subset, 1.0, balancing))
                fits.append(("sources_fixed_rows", subset, 1.0,
                             replace(balancing, per_class=budget // m)))
        fits += [("frames", tuple(others), share, balancing) for share in shares]
        for s in range(seed, seed + seeds):
            # a fit two axes share (all other sources, all their frames) is made once
            done: dict[tuple[tuple[str, ...], float, samples.Balancing],
                       tuple[int, metrics.Scores]] = {}
            for axis, subset, share, recipe in fits:
                if (subset, share, recipe) not in done:
                    rows = image_share(store, subset, share, np.random.default_rng(s))
                    balanced = recipe.rows(store, rows, s)
                    p = fit.fixed_fit_probability(store, balanced, columns, kind,
                                                  hyperparameters, s, x_test)
                    done[subset, share, recipe] = (len(balanced),
                                                   metrics.scores(label, p, threshold))
                points.append(Point(held, axis, subset, share, s, *done[subset, share, recipe]))
    return points


def summary(points: list[Point]) -> dict[str, dict[str, dict[str, dict[str, list[float]]]]]:
    """Per axis, per left-out source, per point of the axis: each fit's balanced accuracy,
    ROC AUC, sky removed, non-sky kept and training rows (every subset and seed)."""
    out: dict[str, dict[str, dict[str, dict[str, list[float]]]]] = {}
    for p in points:
        few_shot.add_scores(out.setdefault(p.axis, {}).setdefault(p.held, {}), p.x, p.scores,
                            rows=p.rows)
    return out


_AXIS_WORDS = {
    "sources": ("More cameras", "training sources (every subset of the other sources; "
                "each gives the rows the balancing lets it)"),
    "sources_fixed_rows": ("More cameras, no more rows", "training sources (every subset; "
                           "the rows per class of the smallest one-source fit shared out among "
                           "them)"),
    "frames": ("More frames of the same cameras", "share of each other source's images "
               "(all other sources)"),
}


def markdown(points: list[Point], threshold: float) -> str:
    """Per axis, a table of the left-out sources' mean balanced accuracy (lowest-highest over
    the subsets and seeds) at each point, the mean over the sources, and its ROC AUC."""
    table = summary(points)
    seeds = len({p.seed for p in points})
    lines = [f"Every keypoint of each left-out source, scored at threshold {threshold:.2f}; "
             f"mean over the subsets of the other sources and {seeds} seed(s), with the "
             "lowest-highest range; the last rows are the mean over the left-out sources."]
    for axis in (a for a in AXES if a in table):
        title, words = _AXIS_WORDS[axis]
        per_held = table[axis]
        xs = list(dict.fromkeys(x for rows in per_held.values() for x in rows))
        lines += ["", f"## {title}", "", f"Columns: {words}.", "",
                  "| left-out source | " + " | ".join(xs) + " |",
                  "|---|" + "---|" * len(xs)]
        for held, rows in per_held.items():
            cells = []
            for x in xs:
                ba = rows[x]["balanced_accuracy"]
                cells.append(f"{np.mean(ba):.3f} ({min(ba):.3f}-{max(ba):.3f})")
            lines.append(f"| {held} | " + " | ".join(cells) + " |")
        for name, words_ in (("balanced_accuracy", "balanced accuracy"), ("roc_auc", "ROC AUC"),
                             ("non_sky_kept", "non-sky kept"), ("rows", "training rows")):
            digits = 0 if name == "rows" else 3
            cells = [f"{np.mean([np.mean(rows[x][name]) for rows in per_held.values()]):.{digits}f}"
                     for x in xs]
            lines.append(f"| **mean {words_}** | " + " | ".join(cells) + " |")
        if axis != "frames" and len(xs) >= 3:
            m = np.array([int(x) for x in xs], float)
            means = np.array([np.mean([np.mean(rows[x]["balanced_accuracy"])
                                       for rows in per_held.values()]) for x in xs])
            a, b = inverse_fit(m, means)
            lines += ["", f"A guide beyond the data, not a measurement: a - b / m fitted to the "
                      f"means (a = {a:.3f}, b = {b:.3f}) gives "
                      + ", ".join(f"{a - b / k:.3f} at {k:.0f}" for k in (m[-1] + 1, m[-1] + 2))
                      + " training sources."]
    return "\n".join(lines) + "\n"


def inverse_fit(m: np.ndarray, score: np.ndarray) -> tuple[float, float]:
    """Least-squares ``a``, ``b`` of ``score = a - b / m``: a curve that saturates as sources
    are added, the simplest that the means can be held against (it has one parameter fewer
    than the points it is fitted to, so it can be wrong on the middle one)."""
    design = np.column_stack([np.ones_like(m), -1.0 / m])
    (a, b), *_ = np.linalg.lstsq(design, score, rcond=None)
    return float(a), float(b)
