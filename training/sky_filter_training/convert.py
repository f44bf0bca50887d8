"""scikit-learn tree ensembles -> the version-independent node arrays of
sky_filter_ros.filter.model.

Only fitted estimators' public tree attributes (RandomForest / ExtraTrees ``tree_``, both
forests' of a paired forest) and the fitted predictors of HistGradientBoosting are read;
what the node needs is copied into plain arrays, so a model file outlives the scikit-learn
version that trained it.
"""

from __future__ import annotations

import numpy as np
from sklearn.ensemble import (
    ExtraTreesClassifier,
    HistGradientBoostingClassifier,
    RandomForestClassifier,
)

from sky_filter_ros.errors import ModelError
from sky_filter_ros.filter.model import TreeEnsemble, from_trees
from sky_filter_training.paired_forest import PairedForest


def _forest_trees(forest: RandomForestClassifier | ExtraTreesClassifier | PairedForest
                  ) -> list[dict]:
    sky_column = list(forest.classes_).index(True) if True in list(forest.classes_) else 1
    trees = []
    for estimator in forest.estimators_:
        t = estimator.tree_
        counts = t.value[:, 0, :]
        fraction = counts[:, sky_column] / np.maximum(counts.sum(axis=1), 1e-300)
        trees.append({"feature": t.feature, "threshold": t.threshold, "left": t.children_left,
                      "right": t.children_right, "value": fraction})
    return trees


def _boosting_trees(model: HistGradientBoostingClassifier) -> tuple[list[dict], float]:
    if model.n_trees_per_iteration_ != 1:
        raise ModelError("only binary HistGradientBoosting models are supported")
    if getattr(model, "is_categorical_", None) is not None and np.any(model.is_categorical_):
        raise ModelError("categorical features are not supported")
    trees = []
    for (predictor,) in model._predictors:
        nodes = predictor.nodes
        leaf = nodes["is_leaf"].astype(bool)
        trees.append({"feature": nodes["feature_idx"].astype(np.int64),
                      "threshold": nodes["num_threshold"].astype(np.float64),
                      "left": np.where(leaf, -1, nodes["left"]).astype(np.int64),
                      "right": np.where(leaf, -1, nodes["right"]).astype(np.int64),
                      "value": nodes["value"].astype(np.float64)})
    return trees, float(np.ravel(model._baseline_prediction)[0])


def to_ensemble(estimator) -> TreeEnsemble:
    """The node-array form of a fitted RandomForest, ExtraTrees, paired forest or
    HistGradientBoosting model."""
    n_features = int(estimator.n_features_in_)
    if isinstance(estimator, (RandomForestClassifier, ExtraTreesClassifier, PairedForest)):
        return from_trees("mean_probability", _forest_trees(estimator), n_features)
    if isinstance(estimator, HistGradientBoostingClassifier):
        trees, baseline = _boosting_trees(estimator)
        return from_trees("logit_sum", trees, n_features, baseline)
    raise ModelError(f"cannot convert {type(estimator).__name__}")
