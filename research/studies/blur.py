"""What blurred frames cost the model, and what training on blurred copies buys back.

The training photos are sharp, a robot's frames often are not (motion blur in a turn, a soft
lens; :mod:`sky_filter_training.evaluation.degrade`). Two training recipes, each the model file's
features, forest, balancing and threshold with no search per fit (as :mod:`forest_size`):

- ``sharp``: the sample store's rows, as the shipped model is trained;
- ``sharp + blurred``: those and the rows of a blurred copy of the same training images (a
  store extracted with ``--degrade random-blur``), balanced together.

Each is scored on the sharp frames and on every degraded store given (the same images
blurred), on the grouped split's validation groups (one fit on its training part) and with
each source left out (``seeds`` seeds): only ever on images the fit did not train on, sharp or
blurred, so a blurred copy never scores its own image's fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from research.studies.few_shot import add_scores
from sky_filter_training import fit, samples
from sky_filter_training.evaluation import scoring as metrics
from sky_filter_training.samples import Samples

SHARP = "sharp"
WITH_COPIES = "sharp + blurred"
SETTINGS = ("grouped", "left_out")


@dataclass(frozen=True)
class Point:
    """One source's frames (sharp or degraded) scored by one recipe's fit."""

    recipe: str  # SHARP or WITH_COPIES
    setting: str  # one of SETTINGS
    frames: str  # SHARP or the degraded store's --degrade spec
    source: str
    seed: int
    scores: metrics.Scores


def run(store: Samples, degraded: dict[str, Samples], copies: Samples | None,
        columns: np.ndarray, hyperparameters: dict, threshold: float, seeds: int = 3,
        kind: str = "rf", balancing: samples.Balancing = samples.Balancing(), seed: int = 0,
        split_seed: int = 0) -> list[Point]:
    """Every recipe (``copies``: the blurred training copies, or None for ``sharp`` only) on
    the grouped split (seed ``seed``) and with each source left out (``seeds`` seeds from
    ``seed``), scored on the sharp store and on each of ``degraded`` (by name)."""
    for name, other in {**degraded,
                        **({"the copies": copies} if copies is not None else {})}.items():
        samples.check_copies(store, other, name)
    validation = list(samples.held_out_groups(store.sources, store.groups, seed=split_seed))
    frames = {SHARP: store, **degraded}
    tests = {name: (np.isin(s.group, validation), s.source, s.x[:, columns])
             for name, s in frames.items()}
    recipes = {SHARP: None, **({WITH_COPIES: copies} if copies is not None else {})}
    points: list[Point] = []

    def score(recipe: str, setting: str, fit_seed: int, estimator, held: str | None) -> None:
        for name, (in_validation, source, x) in tests.items():
            for s in sorted(set(source)) if held is None else [held]:
                rows = (in_validation & (source == s)) if held is None else source == held
                p = estimator.predict_proba(x[rows])[:, 1]
                points.append(Point(recipe, setting, name, s, fit_seed,
                                    metrics.scores(frames[name].label[rows], p, threshold)))

    def fitted(pool: samples.TrainingPool, rows: np.ndarray, fit_seed: int):
        return fit.fixed_fit(pool.samples, balancing.rows(pool.samples, pool.rows(rows), fit_seed),
                             columns, kind, hyperparameters, fit_seed)

    for recipe, recipe_copies in recipes.items():
        pool = samples.training_pool(store, recipe_copies)
        train = np.flatnonzero(~np.isin(store.group, validation))
        score(recipe, "grouped", seed, fitted(pool, train, seed), None)
        for held in sorted(set(store.sources)):
            others = np.flatnonzero(store.source != held)
            for s in range(seed, seed + seeds):
                score(recipe, "left_out", s, fitted(pool, others, s), held)
    return points


#: recipe -> frames -> setting -> source -> figure -> one value per fit
Table = dict[str, dict[str, dict[str, dict[str, dict[str, list[float]]]]]]


def summary(points: list[Point]) -> Table:
    """Per recipe, per frames, per setting, per source: each fit's balanced accuracy, ROC AUC,
    sky removed and non-sky kept."""
    out: Table = {}
    for p in points:
        add_scores(out.setdefault(p.recipe, {}).setdefault(p.frames, {})
                   .setdefault(p.setting, {}), p.source, p.scores)
    return out


def _mean_per_seed(points: list[Point], recipe: str, frames: str) -> list[float]:
    """Each seed's mean of per-source balanced accuracy, left out."""
    mine = [p for p in points if p.recipe == recipe and p.frames == frames
            and p.setting == "left_out"]
    return [float(np.mean([p.scores.balanced_accuracy for p in mine if p.seed == s]))
            for s in sorted({p.seed for p in mine})]


def markdown(points: list[Point], threshold: float) -> str:
    """A row per recipe and frames: grouped and left-out means (lowest source; the range
    over the seeds), and left out the mean non-sky kept and sky removed; then non-sky kept per
    source, left out."""
    table = summary(points)
    recipes = list(dict.fromkeys(p.recipe for p in points))
    frame_sets = list(dict.fromkeys(p.frames for p in points))
    sources = sorted({p.source for p in points})
    seeds = len({p.seed for p in points if p.setting == "left_out"})

    def mean(rows: dict, figure: str) -> list[float]:
        return [float(np.mean(rows[s][figure])) for s in sources]

    lines = [f"Every keypoint scored at threshold {threshold:.2f}. Grouped: the validation "
             "groups, one fit on the training part. Left out: each source scored by fits "
             f"without it, {seeds} seed(s). Balanced accuracy is the mean over the sources "
             "(the lowest source); non-sky kept and sky removed are means over the sources "
             "(the lowest source).", "",
             "| trained on | frames scored | grouped | left out (range over seeds) | "
             "left out: non-sky kept | left out: sky removed |", "|---|---|---|---|---|---|"]
    for recipe in recipes:
        for frames in frame_sets:
            rows = table[recipe][frames]
            grouped = mean(rows["grouped"], "balanced_accuracy")
            left = mean(rows["left_out"], "balanced_accuracy")
            kept = mean(rows["left_out"], "non_sky_kept")
            removed = mean(rows["left_out"], "sky_removed")
            per_seed = _mean_per_seed(points, recipe, frames)
            lines.append(f"| {recipe} | {frames} | {np.mean(grouped):.3f} ({min(grouped):.3f}) | "
                         f"{np.mean(left):.3f} ({min(left):.3f}; {min(per_seed):.3f}-"
                         f"{max(per_seed):.3f}) | {np.mean(kept):.3f} ({min(kept):.3f}) | "
                         f"{np.mean(removed):.3f} ({min(removed):.3f}) |")
    lines += ["", "Per source, left out: non-sky kept / sky removed (means over the seeds).", "",
              "| trained on | frames scored | " + " | ".join(sources) + " |",
              "|---|---|" + "---|" * len(sources)]
    for recipe in recipes:
        for frames in frame_sets:
            held = table[recipe][frames]["left_out"]
            cells = [f"{np.mean(held[s]['non_sky_kept']):.3f} / "
                     f"{np.mean(held[s]['sky_removed']):.3f}" for s in sources]
            lines.append(f"| {recipe} | {frames} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
