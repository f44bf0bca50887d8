"""A RandomForest and an ExtraTrees forest of one size, fitted on the same rows and averaged
tree by tree: the model kind ``rf+extratrees``.

Why two kinds of forest: a RandomForest cuts each split at the best threshold of the features
it tries, ExtraTrees at a random one, so the two err on different keypoints and their mean
might rank a camera left out of training better than either. Measured over two seeds
(``research/keypoint_learners/run.sh``): the pair ranks the car camera and the upward fisheye
left out better than the shipped RandomForest (ROC AUC 0.909-0.925 against 0.898-0.913, and
0.959-0.963 against 0.950-0.953), but removes no more sky at each source's own 95%-kept
threshold (a mean of 0.583-0.607, within the shipped forest's 0.564-0.633): an option, not
the shipped kind. The
node needs nothing new: the pair is one forest whose probability is the mean of all its
trees, as a RandomForest's is, so the model file stores it as ``mean_probability`` and the
compiled walk serves it unchanged.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.ensemble import ExtraTreesClassifier, RandomForestClassifier


class PairedForest(ClassifierMixin, BaseEstimator):
    """``n_estimators`` trees in all: ``n_estimators - n_estimators // 2`` of a RandomForest,
    the rest of an ExtraTrees forest, both with the same depth, leaf size and features per
    split. :meth:`predict_proba` is the mean over all the trees, so that it equals what the
    node's walk of their concatenation gives."""

    def __init__(self, n_estimators: int = 32, max_depth: int | None = None,
                 min_samples_leaf: int = 1, max_features: object = "sqrt",
                 random_state: int | None = None, n_jobs: int = 1) -> None:
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features
        self.random_state = random_state
        self.n_jobs = n_jobs

    def _forests(self) -> tuple[RandomForestClassifier, ExtraTreesClassifier]:
        if self.n_estimators < 2:
            raise ValueError(f"a paired forest needs at least 2 trees, got {self.n_estimators}")
        common = {"max_depth": self.max_depth, "min_samples_leaf": self.min_samples_leaf,
                  "max_features": self.max_features, "random_state": self.random_state,
                  "n_jobs": self.n_jobs}
        half = self.n_estimators // 2
        return (RandomForestClassifier(n_estimators=self.n_estimators - half, **common),
                ExtraTreesClassifier(n_estimators=half, **common))

    def fit(self, x: np.ndarray, y: np.ndarray) -> PairedForest:
        forest, extra = self._forests()
        self.forests_ = (forest.fit(x, y), extra.fit(x, y))
        self.classes_ = forest.classes_
        self.n_features_in_ = forest.n_features_in_
        return self

    @property
    def estimators_(self) -> list:
        """Every tree, the RandomForest's first: what the model file stores."""
        return [t for f in self.forests_ for t in f.estimators_]

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        sums = sum(f.predict_proba(x) * len(f.estimators_) for f in self.forests_)
        return sums / self.n_estimators

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(x), axis=1)]
