"""The model file: exact inference from node arrays, and refusal of every kind of bad file."""

from __future__ import annotations

import os
import pickle

import joblib
import numpy as np
import pytest
from sklearn.ensemble import (
    ExtraTreesClassifier,
    HistGradientBoostingClassifier,
    RandomForestClassifier,
)

from sky_filter_ros.filter import model
from sky_filter_ros.filter.pipeline import (
    BLUR_MODEL_PATH,
    DEFAULT_MODEL_PATH,
    MONO_MODEL_PATH,
    SkyFilter,
)
from sky_filter_training.convert import to_ensemble
from sky_filter_training.paired_forest import PairedForest


def data(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 8)).astype(np.float32)
    x[:, 3] = np.round(x[:, 3] * 4)  # ties at thresholds
    y = (x[:, 0] + x[:, 1] * x[:, 2] + 0.3 * rng.normal(size=n)) > 0
    return x, y


@pytest.mark.parametrize("estimator", [
    RandomForestClassifier(n_estimators=15, max_depth=9, random_state=0),
    RandomForestClassifier(n_estimators=5, random_state=0),  # unlimited depth
    ExtraTreesClassifier(n_estimators=10, max_depth=8, random_state=0),
    PairedForest(n_estimators=11, max_depth=7, random_state=0),  # 6 + 5 trees
    HistGradientBoostingClassifier(max_iter=30, max_depth=5, random_state=0),
])
def test_numpy_traversal_equals_scikit_learn(estimator):
    x, y = data()
    estimator.fit(x[:2000], y[:2000])
    ensemble = to_ensemble(estimator)
    expected = estimator.predict_proba(x[2000:])[:, 1]
    np.testing.assert_allclose(ensemble.predict_proba(x[2000:]), expected, atol=1e-6, rtol=0)
    # ties: rows whose value equals a split threshold exactly go left, as in scikit-learn
    internal = np.flatnonzero(np.isfinite(ensemble.threshold))
    at = np.repeat(x[2000:2001], len(internal), axis=0)
    at[np.arange(len(internal)), ensemble.feature[internal]] = ensemble.threshold[internal]
    assert len(at) > 20
    np.testing.assert_allclose(ensemble.predict_proba(at), estimator.predict_proba(at)[:, 1],
                               atol=1e-6, rtol=0)


@pytest.mark.parametrize("estimator", [
    RandomForestClassifier(n_estimators=15, max_depth=9, random_state=0),
    HistGradientBoostingClassifier(max_iter=30, max_depth=5, random_state=0),
])
def test_the_complete_tree_walk_equals_the_pointer_walk(estimator, monkeypatch):
    """The two traversals land every sample on the same leaf: the complete layout serves every
    model the training search can make, the file's pointers serve deeper ones (unlimited
    depth above)."""
    x, y = data()
    estimator.fit(x[:2000], y[:2000])
    rows = np.vstack([x[2000:], np.full((1, 8), np.nan, np.float32)])
    complete = to_ensemble(estimator)
    assert complete.complete_layout() is not None
    monkeypatch.setattr(model, "MAX_LAYOUT_SLOTS", 0)
    pointers = to_ensemble(estimator)
    assert pointers.complete_layout() is None
    np.testing.assert_array_equal(complete.predict_proba(rows), pointers.predict_proba(rows))


def test_a_tree_deeper_than_its_stated_depth_is_refused(tmp_path, saved):
    _, est, _ = saved
    ensemble = to_ensemble(est)
    ensemble.depth -= 1
    path = tmp_path / "deep.joblib"
    model.save(path, ensemble, {"name": "t"})
    with pytest.raises(model.ModelError, match="deeper than"):
        model.load(path)


@pytest.mark.parametrize("path", [DEFAULT_MODEL_PATH, MONO_MODEL_PATH, BLUR_MODEL_PATH],
                         ids=lambda p: p.stem)
def test_shipped_model_reproduces_scikit_learn(path):
    """Each shipped file carries rows and scikit-learn's own probabilities for them."""
    raw = joblib.load(path)
    assert {"check_x", "check_p"} <= set(raw["arrays"])
    m = model.load(path)
    spec_x, spec_p = raw["arrays"]["check_x"], raw["arrays"]["check_p"]
    x = np.frombuffer(spec_x["data"], spec_x["dtype"]).reshape(spec_x["shape"])
    p = np.frombuffer(spec_p["data"], spec_p["dtype"]).reshape(spec_p["shape"])
    assert len(x) >= 200
    np.testing.assert_allclose(m.ensemble.predict_proba(x), p, atol=1e-6, rtol=0)
    for key in ("feature_schema", "feature_names", "orb", "training_data", "validation",
                "library_versions", "operating_threshold"):
        assert key in m.metadata


@pytest.fixture
def saved(tmp_path):
    x, y = data()
    est = RandomForestClassifier(n_estimators=4, max_depth=5, random_state=0).fit(x, y)
    path = tmp_path / "m.joblib"
    model.save(path, to_ensemble(est), {"name": "t"}, x[:50], est.predict_proba(x[:50])[:, 1])
    return path, est, x


def test_save_load_round_trip(saved):
    path, est, x = saved
    m = model.load(path)
    np.testing.assert_allclose(m.ensemble.predict_proba(x), est.predict_proba(x)[:, 1], atol=1e-6)
    assert m.metadata["name"] == "t" and len(m.sha256) == 64
    # a file that records no label convention was trained on the masks as they are
    assert m.label_convention == "as-labelled" and m.input_kind == "colour"


def test_missing_file(tmp_path):
    with pytest.raises(model.ModelError, match="cannot read"):
        model.load(tmp_path / "none.joblib")


def test_truncated_file(saved):
    path, _, _ = saved
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(model.ModelError, match="truncated or corrupted"):
        model.load(path)


def test_tampered_bytes_fail_the_checksum(saved):
    path, _, _ = saved
    raw = bytearray(path.read_bytes())
    payload = joblib.load(path)
    # change one byte inside the threshold array's data, keeping the pickle well formed
    data_bytes = payload["arrays"]["threshold"]["data"]
    at = bytes(raw).index(data_bytes) + 5
    raw[at] ^= 0x40
    path.write_bytes(bytes(raw))
    with pytest.raises(model.ModelError, match="SHA-256"):
        model.load(path)


def test_corrupted_random_bytes(saved):
    path, _, _ = saved
    raw = bytearray(path.read_bytes())
    rng = np.random.default_rng(0)
    for i in rng.integers(0, len(raw), 40):
        raw[i] = rng.integers(0, 256)
    path.write_bytes(bytes(raw))
    with pytest.raises(model.ModelError):
        model.load(path)


class _Exploit:
    def __reduce__(self):
        import pathlib
        return (pathlib.Path.touch, (pathlib.Path(self.target),))


def test_a_file_that_would_run_code_is_refused_unexecuted(tmp_path):
    marker = tmp_path / "pwned"
    exploit = _Exploit()
    exploit.target = str(marker)
    path = tmp_path / "evil.joblib"
    path.write_bytes(pickle.dumps({"format": model.FILE_FORMAT, "x": exploit}))
    with pytest.raises(model.ModelError, match="refused"):
        model.load(path)
    assert not marker.exists()


def test_a_pickled_sklearn_estimator_is_refused(tmp_path):
    x, y = data(200)
    path = tmp_path / "sk.joblib"
    joblib.dump(RandomForestClassifier(n_estimators=2).fit(x, y), path)
    with pytest.raises(model.ModelError, match="refused"):
        model.load(path)


def test_self_check_catches_arrays_that_disagree(tmp_path, saved):
    _, est, x = saved
    ensemble = to_ensemble(est)
    path = tmp_path / "bad.joblib"
    model.save(path, ensemble, {"name": "t"}, x[:20], np.zeros(20))
    with pytest.raises(model.ModelError, match="self-check"):
        model.load(path)


def test_out_of_range_node_indices_are_refused(tmp_path, saved):
    _, est, _ = saved
    ensemble = to_ensemble(est)
    ensemble.left[0] = 10**6
    path = tmp_path / "idx.joblib"
    model.save(path, ensemble, {"name": "t"})
    with pytest.raises(model.ModelError, match="out of range"):
        model.load(path)


def test_pipeline_refuses_a_model_of_another_feature_set(tmp_path, saved):
    _, est, _ = saved
    path = tmp_path / "other.joblib"
    model.save(path, to_ensemble(est), {"name": "t", "feature_schema": "woodscape-bits-only",
                                       "feature_names": [f"bit_{i:03d}" for i in range(8)]})
    with pytest.raises(model.ModelError, match="feature schema"):
        SkyFilter.load(path)


def test_a_written_model_file_is_readable_by_others(tmp_path, sky_filter):
    m = sky_filter.model
    path = tmp_path / "m.joblib"
    model.save(path, m.ensemble, m.metadata, m.checks["check_x"], m.checks["check_p"])
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


@pytest.mark.parametrize("path", [DEFAULT_MODEL_PATH, MONO_MODEL_PATH, BLUR_MODEL_PATH],
                         ids=lambda p: p.stem)
def test_the_compiled_walk_equals_the_numpy_walk_bit_for_bit(path, fisheye_frames):
    """Both forests of each shipped file, on the features of real frames (keypoints and mask
    cells), plus rows lying exactly on split thresholds and NaN rows: the compiled walk gives
    the numpy walk's probabilities exactly, so a robot without a compiler filters the same."""
    from sky_filter_ros.filter import dense_mask, features

    if model.WALK != "compiled":
        pytest.skip("the compiled walk is not built here (no C compiler at install)")
    m = model.load(path)
    image = fisheye_frames[0][0]
    _, x_keypoints, _ = features.extract(image, features.OrbSettings(),
                                         columns=features.column_indices(m.feature_names))
    assert m.mask is not None
    for forest, x in ((m.ensemble, x_keypoints), (m.mask, dense_mask.cell_features(image))):
        internal = np.flatnonzero(np.isfinite(forest.threshold))
        ties = np.repeat(x[:1], len(internal), axis=0)
        ties[np.arange(len(internal)), forest.feature[internal]] = forest.threshold[internal]
        rows = np.vstack([x, ties, np.full((3, x.shape[1]), np.nan, np.float32)])
        assert len(rows) > 1000
        compiled = forest.predict_proba(rows, walk="compiled")
        np.testing.assert_array_equal(compiled, forest.predict_proba(rows, walk="numpy"))
        assert len(np.unique(compiled)) > 20  # real decisions, not one leaf
    # fewer rows than the kernel walks at once (eight): the remainder loop
    np.testing.assert_array_equal(m.ensemble.predict_proba(x_keypoints[:5], walk="compiled"),
                                  m.ensemble.predict_proba(x_keypoints[:5], walk="numpy"))


def test_the_compiled_walk_is_built_where_a_compiler_is():
    """The extension is optional at install (setup.py), so a broken build would pass silently
    into the 4x slower numpy walk: wherever a C compiler exists it must have been built."""
    import shutil

    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler here: the numpy walk serves")
    assert model.WALK == "compiled"


def test_the_compiled_walk_refuses_arrays_it_would_read_past():
    """Its checks keep a damaged layout from reading outside its arrays: a clear error."""
    if model.WALK != "compiled":
        pytest.skip("the compiled walk is not built here")
    from sky_filter_ros.filter import _forest_kernel

    x, y = data()
    ensemble = to_ensemble(RandomForestClassifier(n_estimators=3, max_depth=4,
                                                  random_state=0).fit(x, y))
    layout = ensemble.complete_layout()
    assert layout is not None
    xt = np.ascontiguousarray(x[:10].T)
    out = np.empty(10)
    args = [xt, layout.feature, layout.threshold, layout.value, layout.base.ravel(), 4, out]
    _forest_kernel.leaf_sums(*args)
    np.testing.assert_array_equal((out / 3).astype(np.float32),
                                  ensemble.predict_proba(x[:10], walk="numpy"))
    for i, bad, message in ((0, xt.astype(np.float64), "xt must be"),
                            (5, 5, "outside the layout"),
                            (0, np.ascontiguousarray(x[:10, :2].T), "reads a feature"),
                            (6, np.empty(10, np.float32), "out must be")):
        broken = list(args)
        broken[i] = bad
        with pytest.raises((TypeError, ValueError), match=message):
            _forest_kernel.leaf_sums(*broken)


def test_a_paired_forest_is_both_forests_averaged_tree_by_tree():
    """The pair's probability is the mean of its RandomForest's and its ExtraTrees forest's
    trees (weighted by their counts), and the file stores all of them, the RandomForest's
    first: what the node walks is what training scored."""
    x, y = data()
    pair = PairedForest(n_estimators=9, max_depth=6, min_samples_leaf=3, random_state=1)
    pair.fit(x[:2000], y[:2000])
    forest, extra = pair.forests_
    assert (len(forest.estimators_), len(extra.estimators_)) == (5, 4)
    assert isinstance(forest, RandomForestClassifier) and isinstance(extra, ExtraTreesClassifier)
    assert forest.max_depth == extra.max_depth == 6 and extra.min_samples_leaf == 3
    expected = (forest.predict_proba(x[2000:]) * 5 + extra.predict_proba(x[2000:]) * 4) / 9
    np.testing.assert_allclose(pair.predict_proba(x[2000:]), expected, atol=1e-12, rtol=0)
    assert pair.estimators_[:5] == forest.estimators_
    ensemble = to_ensemble(pair)
    assert ensemble.kind == "mean_probability" and ensemble.n_trees == 9
    # the two kinds differ: the pair is not either forest alone
    assert not np.allclose(forest.predict_proba(x[2000:]), extra.predict_proba(x[2000:]))
    with pytest.raises(ValueError, match="at least 2 trees"):
        PairedForest(n_estimators=1).fit(x[:100], y[:100])
