"""What more or deeper trees buy on seen cameras (grouped) and on a camera left out: which rows
each fit trains on and is scored on, what it costs, and the command on the sample store with
the shipped model's recipe."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from helpers import RESEARCH, ROOT, STUDY_COUNTS, console_script, study_store

from research.studies import forest_size
from sky_filter_ros.errors import SettingsError
from sky_filter_ros.filter import model as model_file
from sky_filter_training import fit, samples

pytestmark = pytest.mark.study  # a study's code (research/), not the product

SHIPPED = ROOT / "sky_filter_ros" / "models" / "sky_filter_default.joblib"


def test_a_forest_is_read_as_trees_depth_and_leaf():
    assert fit.Forest.parse("27:7:17") == fit.Forest(27, 7, 17)
    assert fit.Forest.parse(" 100:None:1") == fit.Forest(100, None, 1)
    assert fit.Forest(100, None, 1).label == "100 trees, depth unlimited, leaf 1"
    for bad in ("27:7", "27:seven:17", "0:7:17", "27:0:17", "27:7:0", ""):
        with pytest.raises(SettingsError, match="forest"):
            fit.Forest.parse(bad)
    # the defaults parse back as the CLI gives them
    assert [fit.Forest.parse(f.spec) for f in forest_size.FORESTS] == list(forest_size.FORESTS)
    assert fit.Forest(100, None, 1).spec == "100:none:1"


def test_each_forest_is_scored_on_the_validation_groups_and_on_every_left_out_source():
    store = study_store(inverted=("d",))
    small = fit.Forest(2, 2, 1)
    points, costs = forest_size.run(store, np.arange(1), (small,), "sqrt", 0.5, seeds=2)
    validation = samples.held_out_groups(store.sources, store.groups)
    assert len(validation) == 4  # one of each source's two images
    grouped = {p.source: p for p in points if p.setting == "grouped"}
    left_out = [p for p in points if p.setting == "left_out"]
    assert sorted(grouped) == sorted(STUDY_COUNTS) and len(left_out) == 4 * 2
    for source, p in grouped.items():
        # every keypoint of the source's validation image, none of its training one
        assert p.scores.keypoints == sum(STUDY_COUNTS[source])
    for p in left_out:
        assert p.scores.keypoints == 2 * sum(STUDY_COUNTS[p.source])  # every keypoint of the source
    # the one feature is the label, but d's is its opposite: three sources of four outvote d
    # in every fit, so d is always wrong and the others always right
    for p in points:
        assert p.scores.balanced_accuracy == (0.0 if p.source == "d" else 1.0)
    # one split on the one feature: a root and two leaves per tree
    assert costs[small].nodes == 2 * 3 and costs[small].classify_ms > 0
    figures = forest_size.summary(points, costs)
    assert figures[small.label]["cost"]["nodes"] == 6
    assert figures[small.label]["grouped"]["d"]["balanced_accuracy"] == [0.0]
    for setting in ("grouped", "left_out"):  # the report's means: three sources right, d wrong
        per_source = figures[small.label][setting]
        assert np.mean([np.mean(per_source[s]["balanced_accuracy"]) for s in "abcd"]) == 0.75
        assert per_source["a"]["roc_auc"][0] == 1.0 and per_source["d"]["roc_auc"][0] == 0.0


def test_forest_size_cli_with_the_shipped_recipe(tmp_path, tree_sample_store):
    report = tmp_path / "forests.md"
    run = subprocess.run([*RESEARCH, "forest-size", "--out",
                          str(tree_sample_store), "--model", str(SHIPPED), "--forests",
                          "3:4:17,3:none:1", "--seeds", "1", "--report", str(report)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert report.read_text() in run.stdout
    figures = json.loads(report.with_suffix(".json").read_text())
    # the model file's own threshold (its recipe)
    assert figures["threshold"] == model_file.load(SHIPPED).operating_threshold
    forests = figures["per_forest"]
    assert list(forests) == ["3 trees, depth 4, leaf 17", "3 trees, depth unlimited, leaf 1"]
    sources = {"camvid", "fisheye_gnss_sky", "wsiseg_allsky"}
    for figures_of_one in forests.values():
        assert set(figures_of_one["grouped"]) == set(figures_of_one["left_out"]) == sources
        assert figures_of_one["cost"]["nodes"] >= 3
    # a tree of unlimited depth grows at least as many nodes as one cut at depth 4
    assert forests["3 trees, depth unlimited, leaf 1"]["cost"]["nodes"] > \
        forests["3 trees, depth 4, leaf 17"]["cost"]["nodes"]
    run = subprocess.run([*RESEARCH, "forest-size", "--out",
                          str(tree_sample_store), "--forests", "27:deep:1"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 2 and "--forests: comma-separated trees:depth:leaf, each at " \
        "least 1 (depth none: unlimited), got '27:deep:1'" in run.stderr


def test_a_fixed_forest_is_fitted_without_a_search(tmp_path, tree_sample_store):
    """``--forest``: the model of a camera whose frames are in training, of the size the
    few-shot study measured, fitted as given (also in each left-out fold); the report says no
    search ran."""
    model_path, report_dir = tmp_path / "fixed.joblib", tmp_path / "report"
    run = subprocess.run([console_script("sky-filter-train"), "fit", "--out",
                          str(tree_sample_store), "--model-out", str(model_path), "--report-dir",
                          str(report_dir), "--forest", "5:3:2", "--loso", "--jobs", "1",
                          "--quiet"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    from sky_filter_ros.filter import model

    loaded = model.load(model_path)
    assert loaded.metadata["hyperparameters"] == {"n_estimators": 5, "max_depth": 3,
                                                  "min_samples_leaf": 2, "max_features": "sqrt"}
    assert loaded.ensemble.n_trees == 5 and loaded.ensemble.depth <= 3
    assert loaded.metadata["training_data"]["fixed_forest"] == "5:3:2"
    report = (report_dir / "report.md").read_text()
    assert "## No hyperparameter search: the forest was fixed (--forest 5:3:2)" in report
    assert "## Hyperparameter search" not in report
    assert json.loads((report_dir / "report.json").read_text())["search"] == []
    # refused before anything is read or extracted
    run = subprocess.run([console_script("sky-filter-train"), "run", str(tmp_path / "nothing"),
                          "--out", str(tmp_path / "new"), "--model-out", str(model_path),
                          "--forest", "5:3"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "a forest is trees:depth:leaf" in run.stderr
    assert not (tmp_path / "new").exists()
