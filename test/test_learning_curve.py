"""What more cameras, or more frames of the same ones, buy on a camera left out of training:
which rows each fit trains on, that it is scored on the left-out source's own keypoints, and
the command on the sample store with the shipped model's recipe."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from helpers import RESEARCH, ROOT, STUDY_COUNTS, study_store

from research.studies import learning_curve
from sky_filter_ros.errors import SettingsError
from sky_filter_ros.filter import model as model_file

pytestmark = pytest.mark.study  # a study's code (research/), not the product

SHIPPED = ROOT / "sky_filter_ros" / "models" / "sky_filter_default.joblib"
def test_a_share_of_images_takes_whole_images_of_each_source():
    store = study_store()
    rng = np.random.default_rng(0)
    for share, images_each in ((0.5, 1), (1.0, 2), (0.1, 1)):  # at least one image a source
        rows = learning_curve.image_share(store, ("a", "c"), share, rng)
        picked = np.unique(store.image[rows])
        assert sorted(np.asarray(store.sources)[picked].tolist()) == ["a"] * images_each + \
            ["c"] * images_each
        assert np.array_equal(rows, np.flatnonzero(np.isin(store.image, picked)))  # whole images
    for share in (0.0, 1.5):
        with pytest.raises(SettingsError, match="share of images"):
            learning_curve.image_share(store, ("a",), share, rng)


def test_every_fit_trains_on_its_subset_and_scores_the_left_out_source(monkeypatch):
    tree = {"n_estimators": 2, "max_depth": 2}
    fits = []
    real_fit = learning_curve.fit.fixed_fit_probability
    monkeypatch.setattr(learning_curve.fit, "fixed_fit_probability",
                        lambda *args: fits.append(args[1]) or real_fit(*args))
    # refused before any fit: a fit with these hyperparameters would fail with another error
    with pytest.raises(SettingsError, match="got 0"):
        learning_curve.run(study_store(), np.arange(1), {"n_estimators": -1}, 0.5,
                           shares=(1.0, 0.0), seeds=1)
    points = learning_curve.run(study_store(inverted=("d",)), np.arange(1), tree, 0.5,
                                shares=(0.5, 1.0), seeds=1)
    # per left-out source: 7 subsets of the other three on two axes, and two shares
    assert len(points) == 4 * (7 + 7 + 2)
    # all three others at all their frames is one fit for two axes
    assert len(fits) == 4 * (7 + 7 + 2 - 1)
    for p in points:
        assert p.held not in p.trained_on
        assert p.scores.keypoints == 2 * sum(STUDY_COUNTS[p.held])  # every keypoint of it
    # d's feature is its label's opposite: a forest that never saw d gets every keypoint wrong
    assert {p.scores.balanced_accuracy for p in points if p.held == "d"} == {0.0}
    # and a forest that never saw d is exact on the others
    assert {p.scores.balanced_accuracy for p in points
            if p.held != "d" and "d" not in p.trained_on} == {1.0}
    rows = {(p.axis, p.trained_on, p.share): p.rows for p in points if p.held == "d"}
    # more cameras: every source gives the smallest class of the subset (b: 80, c: 90)
    assert rows[("sources", ("b", "c"), 1.0)] == 2 * 2 * 80
    assert rows[("sources", ("a", "b", "c"), 1.0)] == 3 * 2 * 60
    # no more rows: the smallest one-source fit's 60 per class shared out among the sources
    assert {n for (axis, _, _), n in rows.items() if axis == "sources_fixed_rows"} == {2 * 60}
    # half the frames: one image of each, whose smallest class is a's 30
    assert rows[("frames", ("a", "b", "c"), 0.5)] == 3 * 2 * 30
    table = learning_curve.markdown(points, 0.5)
    for title in ("## More cameras\n", "## More cameras, no more rows\n",
                  "## More frames of the same cameras\n"):
        assert title in table
    figures = learning_curve.summary(points)  # d is always wrong, on every axis and point
    assert {v for axis in figures.values() for x in axis["d"].values()
            for v in x["balanced_accuracy"]} == {0.0}
    assert table.count("A guide beyond the data") == 2  # the two axes of sources


def test_learning_curve_cli_with_the_shipped_recipe(tmp_path, tree_sample_store):
    store = tree_sample_store
    report = tmp_path / "curve.md"
    run = subprocess.run([*RESEARCH, "learning-curve", "--out",
                          str(store), "--model", str(SHIPPED), "--shares", "0.5,1", "--seeds",
                          "1", "--report", str(report)], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    assert report.read_text() in run.stdout
    figures = json.loads(report.with_suffix(".json").read_text())
    # the model file's own threshold (its recipe)
    assert figures["threshold"] == model_file.load(SHIPPED).operating_threshold
    assert set(figures["per_axis"]) == set(learning_curve.AXES)
    held = {"camvid", "fisheye_gnss_sky", "wsiseg_allsky"}
    assert set(figures["per_axis"]["sources"]) == held
    # two other sources: one of them (two subsets) or both (one)
    assert [len(v["balanced_accuracy"]) for v in
            figures["per_axis"]["sources"]["camvid"].values()] == [2, 1]
    assert set(figures["per_axis"]["frames"]["camvid"]) == {"0.5", "1"}
    run = subprocess.run([*RESEARCH, "learning-curve", "--out",
                          str(store), "--model", str(SHIPPED), "--shares", "half"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 2 and "--shares: comma-separated shares" in run.stderr


def test_the_saturating_fit_recovers_a_curve_it_can_hold():
    m = np.array([1.0, 2.0, 3.0])
    a, b = learning_curve.inverse_fit(m, 0.9 - 0.2 / m)
    assert (round(a, 9), round(b, 9)) == (0.9, 0.2)
    # a straight line, which it cannot hold: its misses are those of least squares, with no
    # part left along either term (the normal equations)
    line = np.array([0.7, 0.8, 0.9])
    a, b = learning_curve.inverse_fit(m, line)
    miss = line - (a - b / m)
    assert np.abs(miss).max() > 0.01
    assert np.isclose(miss.sum(), 0.0, atol=1e-12) and np.isclose((miss / m).sum(), 0.0,
                                                                   atol=1e-12)
