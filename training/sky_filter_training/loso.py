"""Leave-one-source-out: the figure for "a camera it has never seen".

For each source, the whole fitting pipeline (balancing, search, operating threshold from the
search folds' out-of-fold predictions) runs on the other sources only, and the model
scores every keypoint of the held-out source. A grouped validation split still shares cameras
and places with training; this does not.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sky_filter_training import fit, samples
from sky_filter_training.evaluation import scoring as metrics
from sky_filter_training.samples import Samples


@dataclass(frozen=True)
class HeldOut:
    """One source scored by a model that never saw it."""

    source: str
    threshold: float  # the operating threshold chosen without this source
    rows: np.ndarray  # the source's rows in the store
    probability: np.ndarray  # P(sky) for those rows
    scores: dict[str, metrics.Scores]  # "all" and "outside_boundary_band", at the threshold
    #: the other sources' rows and out-of-fold P(sky) the threshold was chosen on
    oof_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))
    oof_probability: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))

    def as_dict(self) -> dict[str, Any]:
        return {"threshold": self.threshold,
                **{k: {**v.as_dict(), "non_sky_kept": v.non_sky_kept,
                       "sky_removed": v.sky_recall} for k, v in self.scores.items()}}


def held_out_scores(store: Samples, rows: np.ndarray, probability: np.ndarray,
                    threshold: float) -> dict[str, metrics.Scores]:
    """Scores of one source's rows, on all keypoints and outside the boundary band."""
    label, distance = store.label[rows], store.boundary_distance[rows]
    outside = distance > metrics.BOUNDARY_BAND_PX
    return {"all": metrics.scores(label, probability, threshold),
            "outside_boundary_band": metrics.scores(label[outside], probability[outside],
                                                    threshold)}


def run(store: Samples, columns: np.ndarray, kind: str = "rf", n_iter: int = 8,
        balancing: samples.Balancing = samples.Balancing(), seed: int = 0, jobs: int = 1,
        verbose: bool = False, folds_by: str = "sources",
        forest: fit.Forest | None = None,
        pool: samples.TrainingPool | None = None) -> list[HeldOut]:
    """Train without each source in turn and score it (the minimum of equal-source balancing
    is then over the other sources only, as it would be for a camera nobody has labelled).
    ``pool``: the store with blurred copies of its images (:func:`samples.training_pool`),
    trained on beside the other sources' rows; the left-out source is scored on its sharp
    rows."""
    out = []
    source = store.source
    if pool is None:
        pool = samples.training_pool(store)
    for held in sorted(set(store.sources)):
        train = np.flatnonzero(source != held)
        test = np.flatnonzero(source == held)
        balanced = balancing.rows(pool.samples, pool.rows(train), seed)
        result = fit.search_and_fit(pool.samples, balanced, columns, kind, n_iter=n_iter, seed=seed,
                                    jobs=jobs, verbose=verbose, threshold_rows=train,
                                    folds_by=folds_by, forest=forest)
        p = result.ensemble.predict_proba(store.x[test][:, columns])
        out.append(HeldOut(held, result.operating_threshold, test, p,
                           held_out_scores(store, test, p, result.operating_threshold),
                           result.threshold_rows, result.oof_probability))
    return out


def save(path: Path, held_out: list[HeldOut]) -> None:
    """Every left-out source's rows, P(sky) and threshold, and the out-of-fold P(sky) its
    threshold was chosen on: what the no-harm study and the frame-level check are judged on
    (``sky-filter-train no-harm``) without fitting again."""
    arrays: dict[str, np.ndarray] = {}
    for h in held_out:
        arrays.update({f"{h.source}/rows": h.rows, f"{h.source}/probability": h.probability,
                       f"{h.source}/threshold": np.array(h.threshold),
                       f"{h.source}/oof_rows": h.oof_rows,
                       f"{h.source}/oof_probability": h.oof_probability})
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


def load(path: Path) -> list[HeldOut]:
    """The left-out sources :func:`save` wrote (their scores left empty)."""
    with np.load(path) as d:
        sources = sorted({k.split("/")[0] for k in d.files})
        return [HeldOut(s, float(d[f"{s}/threshold"]), d[f"{s}/rows"], d[f"{s}/probability"],
                        {}, d[f"{s}/oof_rows"], d[f"{s}/oof_probability"]) for s in sources]


def mean_and_min(held_out: list[HeldOut], subset: str = "all") -> tuple[float, float]:
    """Mean and lowest per-source balanced accuracy over the held-out sources."""
    values = [h.scores[subset].balanced_accuracy for h in held_out]
    return float(np.nanmean(values)), float(np.nanmin(values))


#: the left-out figures whose range over the seeds the report gives (names of HeldOut.as_dict)
SPREAD_METRICS = ("balanced_accuracy", "roc_auc", "sky_removed", "non_sky_kept", "threshold")


def seed_spread(store: Samples, columns: np.ndarray, first: list[HeldOut], seeds: int,
                kind: str = "rf", n_iter: int = 8,
                balancing: samples.Balancing = samples.Balancing(),
                seed: int = 0, jobs: int = 1, folds_by: str = "sources",
                forest: fit.Forest | None = None,
                pool: samples.TrainingPool | None = None) -> dict[str, Any]:
    """The left-out figures again with other random seeds (undersampling, search, forest):
    how far a single run's figure is from the next, so a change smaller than that is not read
    as progress. ``first`` is the run with ``seed`` itself, reused."""
    runs = [first] + [run(store, columns, kind, n_iter=n_iter, balancing=balancing,
                          seed=seed + k, jobs=jobs, folds_by=folds_by, forest=forest,
                          pool=pool)
                      for k in range(1, seeds)]
    per_source: dict[str, dict[str, list[float]]] = {}
    for held in runs:
        for h in held:
            figures = h.as_dict()
            row = per_source.setdefault(h.source, {m: [] for m in SPREAD_METRICS})
            for name in SPREAD_METRICS:
                row[name].append(float(figures["threshold"] if name == "threshold"
                                       else figures["all"][name]))
    return {"seeds": list(range(seed, seed + seeds)),
            "loso_mean": [mean_and_min(h)[0] for h in runs],
            "loso_min": [mean_and_min(h)[1] for h in runs], "per_source": per_source}


def errors_per_frame(store: Samples, held: HeldOut) -> dict[str, np.ndarray]:
    """Per image of the store, how many of its keypoints the held-out model got wrong, each
    way: ``non_sky_removed`` (non-sky called sky) and ``sky_kept`` (sky called non-sky)."""
    image, label = store.image[held.rows], store.label[held.rows]
    called = held.probability >= held.threshold
    return {name: np.bincount(image[wrong], minlength=len(store.image_ids))
            for name, wrong in (("non_sky_removed", ~label & called),
                                ("sky_kept", label & ~called))}


def worst_frames_share(store: Samples, held_out: list[HeldOut], frames: int = 2
                       ) -> dict[str, dict[str, float]]:
    """Per left-out source, the share of its wrongly removed non-sky keypoints and of its
    wrongly kept sky keypoints that its ``frames`` worst frames hold: a source's pooled figure
    that a couple of frames decide says more about those frames than about the camera."""
    out = {}
    for h in held_out:
        row: dict[str, float] = {"frames": float(len(np.unique(store.image[h.rows])))}
        for name, counts in errors_per_frame(store, h).items():
            total = int(counts.sum())
            row[name] = float(np.sort(counts)[::-1][:frames].sum() / total) if total \
                else float("nan")
        out[h.source] = row
    return out
