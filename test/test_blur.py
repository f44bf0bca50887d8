"""Blurred frames: the degradations, their stores, and the study of what blur costs the model
and what training on blurred copies buys back."""

from __future__ import annotations

import json
import subprocess

import cv2
import numpy as np
import pytest
from helpers import RESEARCH, ROOT, SAMPLES, STUDY_COUNTS, console_script, study_store

from research.studies import blur
from sky_filter_ros.errors import DatasetError, SettingsError
from sky_filter_ros.filter import features, model
from sky_filter_training import extract, fit, samples
from sky_filter_training.evaluation import datasets
from sky_filter_training.evaluation.degrade import Degradation, motion_kernel

pytestmark = pytest.mark.study  # a study's code (research/), not the product

SHIPPED = ROOT / "sky_filter_ros" / "models" / "sky_filter_default.joblib"


def test_a_degradation_is_read_from_its_spec():
    assert Degradation.parse("gauss:1") == Degradation("gauss", 1.0)
    assert Degradation.parse(" motion:9") == Degradation("motion", 9.0)
    assert Degradation.parse("random-blur") == Degradation("random-blur")
    for spec in ("gauss:1", "gauss:0.5", "motion:9", "random-blur"):
        assert Degradation.parse(spec).spec == spec
    for bad in ("gauss", "gauss:0", "gauss:-1", "gauss:21", "motion:1", "motion:9.5",
                "motion:102", "random-blur:3", "box:3", ""):
        with pytest.raises(SettingsError, match="--degrade"):
            Degradation.parse(bad)


def test_a_motion_kernel_is_a_line_through_its_centre_summing_to_one():
    horizontal = motion_kernel(9, 0.0)
    expected = np.zeros((9, 9), np.float32)
    expected[4] = 1 / 9
    np.testing.assert_allclose(horizontal, expected, rtol=1e-6)
    np.testing.assert_allclose(motion_kernel(9, 90.0), expected.T, rtol=1e-6)
    # 45 degrees: on the diagonal, 7 px long end to end, so 5 pixels of 1/5 each
    diagonal = motion_kernel(7, 45.0)
    np.testing.assert_allclose(diagonal, np.diag([0, 1, 1, 1, 1, 1, 0]) / 5, rtol=1e-6)


def test_blur_keeps_flat_regions_and_softens_edges():
    flat = np.full((40, 50, 3), 137, np.uint8)
    step = flat.copy()
    step[:, 25:] = 20
    for spec in ("gauss:2", "motion:9", "random-blur"):
        d = Degradation.parse(spec)
        np.testing.assert_array_equal(d.apply(flat, "a"), flat)  # nothing to blur
        out = d.apply(step, "a")
        assert out.shape == step.shape and out.dtype == np.uint8
    # a horizontal motion blur of 9 px spreads a vertical edge over 9 columns, exactly
    soft = Degradation.parse("motion:9").apply(step, "a")[:, :, 0].astype(int)
    assert (soft[:, :21] == 137).all() and (soft[:, 30:] == 20).all()
    np.testing.assert_array_equal(soft[0, 21:29], np.round(137 - (137 - 20) *
                                                           np.arange(1, 9) / 9))


def test_random_blur_is_the_same_for_an_image_in_every_run_and_differs_between_images():
    image = cv2.imread(str(next((SAMPLES / "fisheye_gnss_sky" / "images").iterdir())))
    d = Degradation.parse("random-blur")
    np.testing.assert_array_equal(d.apply(image, "fisheye/1"), d.apply(image, "fisheye/1"))
    copies = [d.apply(image, f"fisheye/{i}") for i in range(6)]
    assert len({c.tobytes() for c in copies}) == 6
    assert all(not np.array_equal(c, image) for c in copies)


def test_a_blurred_copy_is_stored_with_its_blur_and_loses_edge_sharpness(tmp_path):
    item = next(i for i in datasets.manifest(SAMPLES / "manifest.tsv").items
                if i.source == "fisheye_gnss_sky")  # no void: every keypoint is stored
    sharp, soft = tmp_path / "sharp", tmp_path / "soft"
    extract.extract_one(item, features.OrbSettings(), sharp)
    extract.extract_one(item, features.OrbSettings(), soft,
                        degradation=Degradation.parse("gauss:2"))
    image, _, _ = item.load()
    _, x, _ = features.extract(Degradation.parse("gauss:2").apply(image, item.image_id),
                               features.OrbSettings())
    column = features.FEATURE_INDEX["sharp_grad_mean_7"]
    with np.load(extract.sample_path(soft, item)) as d, \
            np.load(extract.sample_path(sharp, item)) as s:
        assert str(d["degradation"]) == "gauss:2" and str(s["degradation"]) == "none"
        np.testing.assert_array_equal(d["x"], x)  # the node's own features of the copy
        # what the study is about: the blurred frame's keypoints read as much softer
        assert np.median(d["x"][:, column]) < 0.6 * np.median(s["x"][:, column])
    with pytest.raises(DatasetError, match="degradation 'gauss:2', not 'none'"):
        extract.extract_one(item, features.OrbSettings(), soft)
    with pytest.raises(DatasetError, match="degradation 'none', not 'motion:9'"):
        extract.extract_one(item, features.OrbSettings(), sharp,
                            degradation=Degradation.parse("motion:9"))


def test_the_study_trains_copies_of_training_images_only_and_scores_unseen_images_only(
        monkeypatch):
    store = study_store()
    fits = []
    real_fit = fit.fixed_fit

    def recording(pool, rows, *args):
        fits.append((pool, rows))
        return real_fit(pool, rows, *args)

    monkeypatch.setattr(fit, "fixed_fit", recording)
    small = fit.Forest(2, 2, 1).hyperparameters()
    # the blurred frames: the same images, their one feature misleading on source a only;
    # the training copies: the same images, their feature the label
    points = blur.run(store, {"gauss:1": study_store(inverted=("a",))}, study_store(),
                      np.arange(1), small, 0.5, seeds=2)
    validation = samples.held_out_groups(store.sources, store.groups)
    n = len(store)
    # per recipe: one grouped fit and two seeds per left-out source
    assert len(fits) == 2 * (1 + 4 * 2)
    sharp_fits, copy_fits = fits[:9], fits[9:]
    assert all(pool is store for pool, _ in sharp_fits)
    for pool, rows in copy_fits:
        assert len(pool) == 2 * n and (rows >= n).any()  # the copies are trained on
    for pool, rows in (sharp_fits[0], copy_fits[0]):  # grouped: no validation image, sharp or copy
        assert not np.isin(pool.group[rows], list(validation)).any()
    for recipe_fits in (sharp_fits, copy_fits):  # left out: sources in order, two seeds each
        for k, held in enumerate(sorted(STUDY_COUNTS)):
            for pool, rows in recipe_fits[1 + 2 * k:3 + 2 * k]:
                assert held not in set(pool.source[rows])
    # scored: every keypoint of a source's validation image (grouped), of the whole source
    # (left out), sharp and blurred alike, and on the blurred frames the feature misleads on a
    for p in points:
        per_image = sum(STUDY_COUNTS[p.source])
        assert p.scores.keypoints == (per_image if p.setting == "grouped" else 2 * per_image)
        wrong = p.frames == "gauss:1" and p.source == "a"
        assert p.scores.balanced_accuracy == (0.0 if wrong else 1.0)
    assert {(p.recipe, p.frames) for p in points} == {
        (r, f) for r in (blur.SHARP, blur.WITH_COPIES) for f in (blur.SHARP, "gauss:1")}
    figures = blur.summary(points)  # the report's rows, as figures
    for recipe, frames, mean in ((blur.SHARP, "gauss:1", 0.75),
                                 (blur.WITH_COPIES, blur.SHARP, 1.0)):
        for setting in ("grouped", "left_out"):
            per_source = figures[recipe][frames][setting]
            assert np.mean([np.mean(v["balanced_accuracy"]) for v in per_source.values()]) == mean


def test_copies_of_images_the_store_lacks_are_refused():
    store = study_store()
    other = study_store()
    other.groups[0] = "a/elsewhere"
    with pytest.raises(SettingsError, match=r"holds a/0 \(a/elsewhere\)"):
        blur.run(store, {"gauss:1": other}, None, np.arange(1), {}, 0.5)


@pytest.fixture(scope="module")
def blurred_stores(tmp_path_factory):
    """The committed samples blurred (gauss:2) and as training copies (random-blur), in the
    shipped models' convention."""
    made = {}
    for spec in ("gauss:2", "random-blur"):
        out = tmp_path_factory.mktemp(spec.replace(":", ""))
        run = subprocess.run([console_script("sky-filter-train"), "extract", str(SAMPLES),
                              "--out", str(out), "--label-convention", "tree", "--quiet",
                              "--jobs", "1", "--degrade", spec],
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
        made[spec] = out
    return made


def test_blur_cli_with_the_shipped_recipe(tmp_path, tree_sample_store, blurred_stores):
    report = tmp_path / "blur.md"
    run = subprocess.run([*RESEARCH, "blur", "--out",
                          str(tree_sample_store), "--model", str(SHIPPED), "--degraded",
                          str(blurred_stores["gauss:2"]), "--copies",
                          str(blurred_stores["random-blur"]), "--seeds", "1", "--report",
                          str(report)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert report.read_text() in run.stdout
    figures = json.loads(report.with_suffix(".json").read_text())
    assert figures["threshold"] == model.load(SHIPPED).operating_threshold
    assert figures["copies"] == "random-blur"
    sources = {"camvid", "fisheye_gnss_sky", "wsiseg_allsky"}
    assert set(figures["per_recipe"]) == {blur.SHARP, blur.WITH_COPIES}
    for recipe in figures["per_recipe"].values():
        assert set(recipe) == {blur.SHARP, "gauss:2"}
        for frames in recipe.values():
            assert set(frames["grouped"]) == set(frames["left_out"]) == sources
    # a sharp store given as a blurred one, and one blur given twice, are refused
    for degraded in ([str(tree_sample_store)],
                     [str(blurred_stores["gauss:2"])] * 2):
        bad = subprocess.run([*RESEARCH, "blur", "--out",
                              str(tree_sample_store), "--degraded", *degraded],
                             capture_output=True, text=True, timeout=300)
        assert bad.returncode == 2
        assert ("holds sharp frames" in bad.stderr) or ("blurred alike" in bad.stderr)
    bad = subprocess.run([console_script("sky-filter-train"), "extract", str(SAMPLES), "--out",
                          str(tmp_path / "x"), "--degrade", "gauss:0"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--degrade: gauss:SIGMA" in bad.stderr


def test_a_fit_takes_the_copies_of_its_own_training_images_only():
    store = study_store()
    copies = study_store(inverted=("b",))
    pool = samples.training_pool(store, copies)
    assert len(pool.samples) == 2 * len(store) and samples.training_pool(store).samples is store
    np.testing.assert_array_equal(pool.samples.x[:len(store)], store.x)  # the store's rows hold
    a0 = np.flatnonzero(store.group == "a/0")
    rows = pool.rows(a0)
    np.testing.assert_array_equal(rows[:len(a0)], a0)
    assert set(pool.samples.image_ids[i] for i in np.unique(pool.samples.image[rows])) == {"a/0"}
    assert len(rows) == 2 * len(a0)
    np.testing.assert_array_equal(pool.samples.label[rows[len(a0):]], store.label[a0])
    assert samples.training_pool(store).rows(a0) is a0


def test_fit_with_blurred_copies(tmp_path, tree_sample_store, blurred_stores):
    """``fit --copies`` trains the grouped fit and every left-out fold on the copies of its
    own training images too, says so in the model file and the report, and refuses the
    random split."""
    from sky_filter_ros.filter import model

    model_path, report_dir = tmp_path / "blurred.joblib", tmp_path / "report"
    command = [console_script("sky-filter-train"), "fit", "--out", str(tree_sample_store),
               "--model-out", str(model_path), "--report-dir", str(report_dir), "--forest",
               "5:3:2", "--jobs", "1", "--quiet", "--copies", str(blurred_stores["random-blur"])]
    run = subprocess.run([*command, "--loso"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    training = model.load(model_path).metadata["training_data"]
    assert training["training_copies"] == "random-blur"
    copy_rows = training["training_copy_rows"]
    assert 0 < copy_rows < training["balanced_training_rows"]
    assert f"(--copies, random-blur): {copy_rows} of the " in (report_dir / "report.md").read_text()
    assert f"({copy_rows} of degraded copies)" in run.stderr
    assert "training copies: 8 of the store's 8 images, degraded random-blur" in run.stderr
    # a store of a few of the images takes the copies of those images only (run
    # --limit-per-source), whatever else the copies' store holds
    from argparse import Namespace

    from sky_filter_training import cli

    few = samples.load_store(tree_sample_store)
    few = samples.load_store(tree_sample_store, few.image_ids[:3])
    spec, copies = cli._training_copies(Namespace(
        copies=str(blurred_stores["random-blur"]), split="group", compare_random=False,
        out=str(tree_sample_store)), few)
    assert spec == "random-blur" and copies.image_ids == few.image_ids
    bad = subprocess.run([*command, "--split", "random"], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode == 2 and "--copies: with the grouped split only" in bad.stderr
    bad = subprocess.run([*command[:-1], str(tree_sample_store)], capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and "holds sharp frames" in bad.stderr


def test_evaluate_blurred_frames_through_the_node_pipeline(tmp_path):
    """``sky-filter evaluate --degrade`` scores the blurred frames against the sharp masks; on
    the upward fisheye samples the shipped model then keeps fewer non-sky keypoints, the
    weakness the blur study measures."""
    kept = {}
    for spec in (None, "gauss:2"):
        out = tmp_path / (spec or "sharp").replace(":", "")
        run = subprocess.run([console_script("sky-filter"), "evaluate", str(SAMPLES), "--out",
                              str(out), *(["--degrade", spec] if spec else [])],
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
        summary = json.loads((out / "summary.json").read_text())
        assert summary["input"] == ("colour, blurred (gauss:2)" if spec else "colour")
        kept[spec] = summary["per_source"]["fisheye_gnss_sky"]["model"]["all"][
            "non_sky_kept_share"]
    # at the no-harm threshold: 0.97 of them blurred against 1.00 sharp on these samples
    assert kept["gauss:2"] < kept[None] - 0.02
    bad = subprocess.run([console_script("sky-filter"), "evaluate", str(SAMPLES), "--degrade",
                          "motion:1"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--degrade: gauss:SIGMA" in bad.stderr


def test_the_shipped_blur_model_keeps_more_of_a_blurred_frames_non_sky_keypoints():
    """The third shipped model: the default's recipe and features, trained also on blurred
    copies; on the blurred upward fisheye samples it keeps more non-sky keypoints than the
    default model does (README "Blurred frames" gives the figures on unseen cameras)."""
    from sky_filter_ros.filter.pipeline import BLUR_MODEL_PATH, SkyFilter
    from sky_filter_training.evaluation.evaluate import score_image

    default, blurred = SkyFilter.load(), SkyFilter.load(BLUR_MODEL_PATH)
    meta = blurred.model.metadata
    assert meta["training_data"]["training_copies"] == "random-blur"
    assert meta["training_data"]["training_copy_rows"] > 0
    assert blurred.model.feature_names == default.model.feature_names
    items = [i for i in datasets.manifest(SAMPLES / "manifest.tsv").items
             if i.source == "fisheye_gnss_sky"]
    kept = {}
    for name, f in (("default", default), ("blur", blurred)):
        scores = [score_image(f, i, "tree", degradation=Degradation.parse("gauss:2"))[0]
                  for i in items]
        label = np.concatenate([s.label for s in scores])
        called = np.concatenate([s.model for s in scores])
        kept[name] = float((~called[~label]).mean())
    # each at its no-harm threshold: the blur model throws away under half as many
    assert 1.0 - kept["blur"] < 0.5 * (1.0 - kept["default"]), kept
