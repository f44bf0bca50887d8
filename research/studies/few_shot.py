"""A few labelled frames of a camera: what they buy over leaving the camera out.

A user whose camera is unlike the sources of ``shared/data`` can label some of its frames and
train with them (``sky-filter-train run ../shared/data my_camera/``). Whether that is worth the
labelling is measured here: for each source, a forest is fitted on every other source plus
``k`` frames of this one, taken from its training groups, and scored on the source's
validation groups, of which no frame is ever trained on. ``k = 0`` is leave-one-source-out on
those frames; all of them (``ALL``) is the grouped validation.

The forest's hyperparameters, its features, the balancing and the operating threshold are the
model file's, with no search per fit: the figure is what the frames buy, not what a search
finds on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sky_filter_ros.errors import SettingsError
from sky_filter_training import fit, samples
from sky_filter_training.evaluation import scoring as metrics
from sky_filter_training.samples import Samples

#: ``frames`` value for every frame of the source's training groups
ALL = -1
FRAMES = (0, 5, 10, 20, 40, ALL)


@dataclass(frozen=True)
class Trial:
    """One source scored by a forest that saw ``frames`` of its training images."""

    source: str
    frames: int  # as asked (ALL: every one)
    seed: int
    images: int  # of the source's images the forest was trained on
    scores: metrics.Scores


def _check_frames(frames: int) -> None:
    if frames < 0 and frames != ALL:
        raise SettingsError(f"frames must be >= 0 or {ALL} (all), got {frames}")


def training_rows(store: Samples, held: str, frames: int, validation_groups: set[str],
                  rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """Rows of every other source and of ``frames`` images of ``held`` drawn from outside its
    validation groups (all of them for ``ALL``), and how many of its images that is."""
    sources, groups = np.asarray(store.sources), np.asarray(store.groups)
    _check_frames(frames)
    pool = np.flatnonzero((sources == held) & ~np.isin(groups, sorted(validation_groups)))
    picked = pool if frames == ALL else rng.choice(pool, min(frames, len(pool)), replace=False)
    rows = np.flatnonzero((store.source != held) | np.isin(store.image, picked))
    return rows, len(picked)


def run(store: Samples, columns: np.ndarray, hyperparameters: dict, threshold: float,
        frames: tuple[int, ...] = FRAMES, seeds: int = 3, kind: str = "rf",
        balancing: samples.Balancing = samples.Balancing(), seed: int = 0,
        split_seed: int = 0) -> list[Trial]:
    """Every source, every count of ``frames``, ``seeds`` seeds (which frames are drawn, the
    undersampling and the forest). The validation groups are the grouped split's
    (:func:`samples.held_out_groups` with ``split_seed``, as the model file's). A bad count is
    refused before the first fit, not after the fits of the counts before it."""
    for k in frames:
        _check_frames(k)
    validation_groups = samples.held_out_groups(store.sources, store.groups, seed=split_seed)
    in_validation = np.isin(store.group, sorted(validation_groups))
    trials = []
    for held in sorted(set(store.sources)):
        test = np.flatnonzero((store.source == held) & in_validation)
        x_test = store.x[test][:, columns]
        for k in frames:
            for s in range(seed, seed + seeds):
                rng = np.random.default_rng(s)
                rows, images = training_rows(store, held, k, validation_groups, rng)
                p = fit.fixed_fit_probability(store, balancing.rows(store, rows, s), columns,
                                              kind, hyperparameters, s, x_test)
                trials.append(Trial(held, k, s, images,
                                    metrics.scores(store.label[test], p, threshold)))
    return trials


def _frames_words(k: int) -> str:
    return "all" if k == ALL else str(k)


def summary(trials: list[Trial]) -> dict[str, dict[str, dict[str, list[float]]]]:
    """Per source, per frame count: each seed's balanced accuracy, ROC AUC, sky removed and
    non-sky kept, and the images trained on."""
    out: dict[str, dict[str, dict[str, list[float]]]] = {}
    for t in trials:
        add_scores(out.setdefault(t.source, {}), _frames_words(t.frames), t.scores,
                   images=t.images)
    return out


def add_scores(table: dict[str, dict[str, list[float]]], key: str, scores: metrics.Scores,
               **extra: float) -> None:
    """Append one fit's balanced accuracy, ROC AUC, sky removed, non-sky kept (and ``extra``)
    to the lists of ``table[key]``: the summary row of every study of the training data."""
    figures = {"balanced_accuracy": scores.balanced_accuracy, "roc_auc": scores.roc_auc,
               "sky_removed": scores.sky_recall, "non_sky_kept": scores.non_sky_kept, **extra}
    row = table.setdefault(key, {name: [] for name in figures})
    for name, value in figures.items():
        row[name].append(float(value))


def markdown(trials: list[Trial], threshold: float) -> str:
    """The table of :func:`summary`: per source and frame count, the mean over the seeds
    (balanced accuracy also its lowest-highest range), and the mean over the sources."""
    table = summary(trials)
    counts = list(dict.fromkeys(_frames_words(t.frames) for t in trials))
    seeds = len({t.seed for t in trials})
    lines = [f"Each source's validation groups, scored at threshold {threshold:.2f} by forests "
             f"fitted on every other source and on k frames of the source's training groups "
             f"(mean over {seeds} seed(s); balanced accuracy with its range).", "",
             "| source | frames of it trained on | images | balanced accuracy | ROC AUC | "
             "sky removed | non-sky kept |", "|---|---|---|---|---|---|---|"]
    for source, rows in table.items():
        for k in counts:
            r = rows[k]
            ba = r["balanced_accuracy"]
            lines.append(f"| {source} | {k} | {np.mean(r['images']):.0f} | {np.mean(ba):.3f} "
                         f"({min(ba):.3f}-{max(ba):.3f}) | {np.mean(r['roc_auc']):.3f} | "
                         f"{np.mean(r['sky_removed']):.3f} | {np.mean(r['non_sky_kept']):.3f} |")
    lines += ["", "| frames of the left-out source trained on | mean of per-source balanced "
              "accuracy |", "|---|---|"]
    for k in counts:
        mean = np.mean([np.mean(rows[k]["balanced_accuracy"]) for rows in table.values()])
        lines.append(f"| {k} | {mean:.3f} |")
    return "\n".join(lines) + "\n"
