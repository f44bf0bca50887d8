"""The keypoint-learners study (research/keypoint_learners): its frame-relative columns read
each keypoint against its own frame only, ties counted half, and its table reports every
variant and seed it ran."""

from __future__ import annotations

import numpy as np
import pytest

from research.keypoint_learners import study
from sky_filter_ros.filter import features
from sky_filter_training.samples import Samples

pytestmark = pytest.mark.study  # a study's code (research/), not the product


def test_a_share_at_or_below_counts_ties_half():
    shares = study._share_at_or_below(np.array([1.0, 2.0, 2.0, 3.0]), np.array([0, 1, 2, 3, 4]))
    np.testing.assert_allclose(shares, [0.0, 0.125, 0.5, 0.875, 1.0])


def test_ranks_are_taken_within_each_frame():
    n = 7
    x = np.zeros((2 * n, len(features.FEATURE_NAMES)), np.float32)
    column = features.FEATURE_INDEX[study.RANKED[0]]
    x[:n, column] = np.arange(n)  # frame 0: 0..6
    x[n:, column] = np.arange(n)[::-1] + 100  # frame 1: the same order reversed, brighter
    store = Samples(x, np.zeros(2 * n, bool), np.zeros(2 * n, np.float32),
                    np.zeros(2 * n, np.float32), np.repeat([1, 0], n).astype(np.int32),
                    ["a", "b"], ["s", "s"], ["s/g", "s/g"], ["a.png", "b.png"])
    ranks = study.rank_columns(store)[:, 0]
    expected = (np.arange(n) + 0.5) / n
    np.testing.assert_allclose(ranks[:n], expected)  # a frame's brightness does not matter
    np.testing.assert_allclose(ranks[n:], expected[::-1])
    assert np.all(study.rank_columns(store)[:, 1:] == 0.5)  # all tied: the middle


def test_the_table_gives_every_variant_and_seed():
    per = {s: {"auc": 0.9, "threshold": 0.9, "non_sky_kept": 0.97, "sky_removed": 0.2,
               "oracle_sky_removed": 0.5} for s in ("a", "b")}
    text = study.markdown({"rf, shipped": {"0": per, "1": per}, "hgb, ranks": {"0": per}})
    rows = [line for line in text.splitlines() if line.startswith("| rf") or
            line.startswith("| hgb")]
    assert len(rows) == 3
    assert rows[0].endswith("| 0.200 | 0.970 | 0.500 | 2 |")
