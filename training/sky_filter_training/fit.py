"""Steps 4 and 5: randomized hyperparameter search over held-out folds, the final fit, the file.

The search space is capped so that the forest classifies 2000 keypoints well inside a frame
budget: at most MAX_TREES trees of depth at most MAX_DEPTH (the node's numpy traversal costs about
trees x depth x keypoints; the shipped 27 trees of depth 7 take about 1.5 ms for 2000 keypoints
here, the training report's predict time), and
floored at MIN_TREES trees, below which a forest scores as well on the search folds but worse,
and more by chance, on a camera left out of training.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import joblib
import numpy as np
import sklearn
from scipy.stats import randint, uniform
from sklearn.ensemble import (
    ExtraTreesClassifier,
    HistGradientBoostingClassifier,
    RandomForestClassifier,
)
from sklearn.model_selection import GroupKFold, RandomizedSearchCV

import sky_filter_ros
from sky_filter_ros.errors import SettingsError
from sky_filter_ros.filter import features, model, sharpness, structure
from sky_filter_ros.filter.features import OrbSettings
from sky_filter_training.convert import to_ensemble
from sky_filter_training.evaluation import scoring as metrics
from sky_filter_training.paired_forest import PairedForest
from sky_filter_training.samples import Samples

#: A forest of fewer trees scores within the search's tolerance of larger ones on its folds, so
#: the cheapest-within rule kept 9; but an average of so few trees varies with the seed and, on
#: the sources left out of training, carried over less: from 24 trees the shipped features went
#: from 0.844-0.860 to 0.857-0.865 left out (three seeds) and the lowest source from 0.749-0.764
#: to 0.769-0.774 (the training report before and after; research/README.md: forest size).
MIN_TREES = 24
MAX_TREES = 32
#: Deeper forests learn the training cameras: from depth 7 to 10, 14 and unlimited the grouped
#: mean rises (0.917 -> 0.942) and the left-out one falls (0.861 -> 0.810; the forest-size study,
#: research/README.md: seen cameras against unseen ones).
MAX_DEPTH = 10
PREDICT_BUDGET_MS = 10.0  # per 2000 keypoints, one core

#: The colour and keypoint statistics of the first schema: no raw position (it means something
#: else on every camera), no descriptor bits (alone they score about 0.6).
COLOUR_FEATURES: tuple[str, ...] = tuple(
    n for n in features.CONTEXT_FEATURES
    if n != "radius_norm" and n not in structure.NAMES and n not in sharpness.NAMES)
#: The shipped set of feature schema 2: those, the density of the frame's keypoints around each
#: one, where it sits among the frame's smooth bright regions and its colour relative to the
#: largest one (the frame's own sky), and the texture of the two smallest boxes.
SCHEMA_2_FEATURES: tuple[str, ...] = (COLOUR_FEATURES + structure.DENSITY + structure.REGIONS
                                      + structure.TEXTURE_NEAR)
#: What the shipped model reads: the schema-2 set with the edge sharpness at full resolution,
#: less the Canny edge densities (they bought nothing beside the sharpness and cost a Canny
#: pass): the set that did best on sources left out of training (the training report's
#: feature-set table).
DEFAULT_FEATURES: tuple[str, ...] = (
    tuple(n for n in SCHEMA_2_FEATURES if not n.startswith("edge_density_"))
    + sharpness.NAMES)
#: The keypoint's own pixel (colour) and its ORB attributes: what costs nothing beyond ORB.
KEYPOINT_PIXEL: tuple[str, ...] = (*(n for n in COLOUR_FEATURES if n.startswith("centre_")),
                                    "kp_size", "kp_response", "kp_octave")
#: The full-resolution sharpness columns that need no quarter-size texture (all but the ratio).
SHARPNESS_OWN: tuple[str, ...] = tuple(n for n in sharpness.NAMES if n != sharpness.RATIO)
#: Feature sets the training report compares on seen (grouped) and unseen (LOSO) cameras.
#: ``without-small-patch``: the shipped set less the small patch's twelve statistics, the one
#: colour family with a gather of its own, for a robot that would rather save its cost;
#: ``without-sharpness``: the shipped set of schema 2, to show what the sharpness bought.
FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "without-sharpness": SCHEMA_2_FEATURES,
    "colour": COLOUR_FEATURES,
    "colour+density": COLOUR_FEATURES + structure.DENSITY,
    "colour+texture": COLOUR_FEATURES + structure.TEXTURE,
    "colour+structure": COLOUR_FEATURES + structure.NAMES,
    "without-small-patch": tuple(n for n in DEFAULT_FEATURES if n not in features.SMALL_PATCH),
    # the cheap end of the cost frontier (scripts/cost_frontier.sh): sets that make neither
    # the quarter-size copy nor its maps
    "keypoint-pixel": KEYPOINT_PIXEL,
    "keypoint-pixel+sharpness": KEYPOINT_PIXEL + SHARPNESS_OWN,
    "no-quarter": KEYPOINT_PIXEL + SHARPNESS_OWN + structure.DENSITY + features.SMALL_PATCH,
}


def feature_names(spec: str | None) -> list[str]:
    """The features of ``--features``: a named set of FEATURE_SETS, comma-separated names, or
    the shipped set when empty."""
    if not spec:
        return list(DEFAULT_FEATURES)
    if spec in FEATURE_SETS:
        return list(FEATURE_SETS[spec])
    return [n.strip() for n in spec.split(",") if n.strip()]


#: the forests of ``--model``, each averaging its trees' probabilities
FOREST_KINDS: dict[str, type] = {"rf": RandomForestClassifier, "extratrees": ExtraTreesClassifier,
                                 "rf+extratrees": PairedForest}
MODEL_KINDS: tuple[str, ...] = (*FOREST_KINDS, "hgb")


def estimator_and_space(kind: str, seed: int):
    if kind in FOREST_KINDS:
        cls = FOREST_KINDS[kind]
        space = {"n_estimators": randint(MIN_TREES, MAX_TREES + 1),
                 "max_depth": randint(6, MAX_DEPTH + 1), "min_samples_leaf": randint(1, 40),
                 "max_features": ["sqrt", 0.3, 0.5]}
        return cls(random_state=seed, n_jobs=1), space
    if kind == "hgb":
        space = {"max_iter": randint(20, 61), "max_depth": randint(3, 7),
                 "learning_rate": uniform(0.05, 0.25), "min_samples_leaf": randint(20, 200)}
        return HistGradientBoostingClassifier(random_state=seed, early_stopping=False), space
    raise SettingsError(f"unknown model kind {kind!r} ({', '.join(MODEL_KINDS)})")


@dataclass(frozen=True)
class Forest:
    """A forest of fixed size: ``--forest`` of the training command (no search) and the forests
    of the forest-size study."""

    trees: int
    depth: int | None
    min_leaf: int

    def hyperparameters(self, max_features: object = "sqrt") -> dict:
        return {"n_estimators": self.trees, "max_depth": self.depth,
                "min_samples_leaf": self.min_leaf, "max_features": max_features}

    @property
    def label(self) -> str:
        depth = "unlimited" if self.depth is None else str(self.depth)
        return f"{self.trees} trees, depth {depth}, leaf {self.min_leaf}"

    @property
    def spec(self) -> str:
        """What :meth:`parse` reads back."""
        return f"{self.trees}:{'none' if self.depth is None else self.depth}:{self.min_leaf}"

    @classmethod
    def parse(cls, spec: str) -> Forest:
        """``trees:depth:leaf`` (depth ``none`` for unlimited): SettingsError when malformed."""
        parts = spec.strip().split(":")
        try:
            if len(parts) != 3:
                raise ValueError
            trees, leaf = int(parts[0]), int(parts[2])
            depth = None if parts[1].lower() == "none" else int(parts[1])
        except ValueError as exc:
            raise SettingsError(f"a forest is trees:depth:leaf (depth 'none' for unlimited), "
                                f"got {spec!r}") from exc
        if trees < 1 or leaf < 1 or (depth is not None and depth < 1):
            raise SettingsError(f"a forest needs at least one tree, depth and leaf, got {spec!r}")
        return cls(trees, depth, leaf)


SCORE_TOLERANCE = 0.005  # search scores this close to the best count as equal


def traversal_cost(params: dict, kind: str) -> float:
    """Trees x depth: what the node's level-by-level traversal costs per keypoint."""
    if kind == "hgb":
        return params["max_iter"] * params["max_depth"]
    return params["n_estimators"] * params["max_depth"]


def cheapest_within(cv_results: dict, kind: str, tolerance: float = SCORE_TOLERANCE) -> dict:
    """Of the candidates scoring within ``tolerance`` of the best, the cheapest to evaluate:
    on a robot a few thousandths of balanced accuracy are not worth milliseconds per frame."""
    scores = np.asarray(cv_results["mean_test_score"], float)
    good = [p for p, sc in zip(cv_results["params"], scores, strict=True)
            if sc >= np.nanmax(scores) - tolerance]
    return min(good, key=lambda p: traversal_cost(p, kind))


@dataclass
class FitResult:
    estimator: Any  # a fitted scikit-learn classifier
    ensemble: model.TreeEnsemble
    best_params: dict
    operating_threshold: float
    fit_seconds: float
    search_results: list[dict] = field(default_factory=list)
    #: the rows the threshold was judged on and their out-of-fold P(sky): what another
    #: threshold rule (or the frame-level sky check) would have chosen, without refitting
    threshold_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))
    oof_probability: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))


def fixed_fit(samples: Samples, rows: np.ndarray, columns: np.ndarray, kind: str,
              hyperparameters: dict, seed: int) -> Any:
    """A forest of fixed ``hyperparameters`` fitted on the balanced ``rows`` (their ``columns``
    taken), with no search: what the studies of the training data (few-shot, the learning
    curve, the forest size) fit many times, so that their figures are about the data and not
    about what a search finds on it."""
    estimator = estimator_and_space(kind, seed)[0].set_params(**hyperparameters)
    return estimator.fit(samples.x[rows][:, columns], samples.label[rows])


def fixed_fit_probability(samples: Samples, rows: np.ndarray, columns: np.ndarray, kind: str,
                          hyperparameters: dict, seed: int, x_test: np.ndarray) -> np.ndarray:
    """P(sky) of the rows of ``x_test`` by :func:`fixed_fit`'s forest."""
    estimator = fixed_fit(samples, rows, columns, kind, hyperparameters, seed)
    return estimator.predict_proba(x_test)[:, 1]


def predict_ms_per_2000(ensemble: model.TreeEnsemble, x: np.ndarray, repeats: int = 20) -> float:
    """Median ms for the node's numpy traversal to classify 2000 rows."""
    rows = x[np.resize(np.arange(len(x)), 2000)]
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        ensemble.predict_proba(rows)
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times))


#: What the search's folds hold out: whole ``sources`` (cameras; each fold leaves one out, and
#: with fewer than MIN_SOURCE_FOLDS sources the search falls back to groups) or ``groups``
#: (recordings of the same cameras). Scored on sources, the search ranks the candidates by how
#: they carry over to a camera it has not seen; on groups they score nearly alike, deep or
#: shallow, so it cannot tell (the training report's search table, research/README.md).
SEARCH_FOLDS = ("sources", "groups")
MIN_SOURCE_FOLDS = 3


def search_folds(samples: Samples, rows: np.ndarray, by: str, folds: int = 3
                 ) -> tuple[np.ndarray, GroupKFold]:
    """Per row of the store, what a fold holds out (its source or its group), and the splitter
    the search and the threshold's out-of-fold predictions use for ``rows``."""
    if by not in SEARCH_FOLDS:
        raise SettingsError(f"search folds must be one of {SEARCH_FOLDS}, got {by!r}")
    n_sources = len(np.unique(samples.source[rows]))
    if by == "sources" and n_sources >= MIN_SOURCE_FOLDS:
        return samples.source, GroupKFold(n_splits=n_sources)
    return samples.group, GroupKFold(n_splits=min(folds, len(np.unique(samples.group[rows]))))


def search_and_fit(samples: Samples, train_rows: np.ndarray, columns: np.ndarray, kind: str = "rf",
                   n_iter: int = 8, folds: int = 3, seed: int = 0, jobs: int = 1,
                   verbose: bool = True, threshold_rows: np.ndarray | None = None,
                   folds_by: str = "sources", forest: Forest | None = None,
                   kept: float = metrics.NO_HARM_OUT_OF_FOLD_KEPT) -> FitResult:
    """RandomizedSearchCV over the capped space with the folds of :func:`search_folds` (whole
    sources or groups held out, ``folds_by``), then the final fit on all of ``train_rows``
    (balanced).

    The operating threshold is chosen the way the model is judged: per fold, a model fitted on
    the other folds' balanced rows scores all keypoints of the held-out sources or groups
    (``threshold_rows``: the unbalanced training part; default ``train_rows``), and the lowest
    threshold at which every held-out source keeps ``kept`` of its non-sky keypoints
    (:func:`~sky_filter_training.evaluation.scoring.no_harm_threshold`; default 98%, the margin
    that keeps 95% on a camera left out of the whole fit: ``NO_HARM_OUT_OF_FOLD_KEPT``) is kept:
    with folds by sources, each source is then judged as a camera the fold's model never saw.

    ``forest``: fit this forest (``max_features`` sqrt) instead of searching, for a model of a
    camera whose frames are in training (docs/training-your-own-camera.md); the threshold is chosen
    as above.
    """
    x, y = samples.x[train_rows][:, columns], samples.label[train_rows]
    fold_of, cv = search_folds(samples, train_rows, folds_by, folds)
    groups = fold_of[train_rows]
    estimator, space = estimator_and_space(kind, seed)
    t0 = time.perf_counter()
    results: list[dict] = []
    if forest is not None:
        if kind not in FOREST_KINDS:
            raise SettingsError(f"a fixed forest is for the {', '.join(FOREST_KINDS)} models, "
                                f"not {kind}")
        best = forest.hyperparameters()
    else:
        search = RandomizedSearchCV(estimator, space, n_iter=n_iter, cv=cv,
                                    scoring="balanced_accuracy", random_state=seed, n_jobs=jobs,
                                    refit=False, verbose=1 if verbose else 0)
        search.fit(x, y, groups=groups)
        best = cheapest_within(search.cv_results_, kind)
        results = [{"params": {k: (v if isinstance(v, (int, float, str)) else str(v))
                               for k, v in p.items()},
                    "mean_balanced_accuracy": float(s)}
                   for p, s in zip(search.cv_results_["params"],
                                   search.cv_results_["mean_test_score"], strict=True)]
    judged = train_rows if threshold_rows is None else np.asarray(threshold_rows)
    judged_groups = fold_of[judged]
    oof = np.zeros(len(judged), np.float32)
    for tr, va in cv.split(x, y, groups):
        held_out = np.isin(judged_groups, np.unique(groups[va]))
        m = estimator.__class__(**{**estimator.get_params(), **best}).fit(x[tr], y[tr])
        oof[held_out] = m.predict_proba(samples.x[judged[held_out]][:, columns])[:, 1]
    threshold = metrics.no_harm_threshold(samples.label[judged], oof, samples.source[judged],
                                          kept=kept)
    final = estimator.__class__(**{**estimator.get_params(), **best}).fit(x, y)
    seconds = time.perf_counter() - t0
    return FitResult(final, to_ensemble(final), {k: (v.item() if hasattr(v, "item") else v)
                                                 for k, v in best.items()},
                     threshold, seconds, results, judged, oof)


def write_model(path, result: FitResult, feature_names: list[str], orb: OrbSettings,
                data_summary: dict, validation: dict, name: str, check_x: np.ndarray) -> str:
    """Write the node's model file with the metadata it and its users need, and self-check rows:
    ``check_x`` with scikit-learn's own ``predict_proba`` for them."""
    metadata = {
        "name": name,
        "feature_schema": features.FEATURE_SCHEMA,
        "feature_names": list(feature_names),
        "orb": orb.to_dict(),
        "operating_threshold": result.operating_threshold,
        "estimator": type(result.estimator).__name__,
        "hyperparameters": result.best_params,
        "training_data": data_summary,
        "validation": validation,
        "library_versions": {"sky_filter_ros": sky_filter_ros.__version__,
                             "scikit-learn": sklearn.__version__, "numpy": np.__version__,
                             "opencv": cv2.__version__, "joblib": joblib.__version__,
                             "python": platform.python_version()},
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    check_p = result.estimator.predict_proba(check_x)[:, 1]
    return model.save(path, result.ensemble, metadata, check_x, check_p)
