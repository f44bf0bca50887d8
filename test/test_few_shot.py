"""Training on a user's own camera beside shared/data: several data folders read as one, how a
small source is balanced, and what k labelled frames of a camera buy."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest
from helpers import RESEARCH, ROOT, SAMPLES, console_script, sample_rows

from research.studies import few_shot
from sky_filter_ros.errors import DatasetError, SettingsError
from sky_filter_ros.filter import model as model_file
from sky_filter_ros.filter.features import OrbSettings
from sky_filter_training import extract, samples
from sky_filter_training.evaluation import datasets

pytestmark = pytest.mark.study  # a study's code (research/), not the product

SHIPPED = ROOT / "sky_filter_ros" / "models" / "sky_filter_default.joblib"


def _synthetic_store(counts: dict[str, tuple[int, int]]) -> samples.Samples:
    """One image per source with ``(sky, non-sky)`` keypoint counts."""
    label = np.concatenate([np.r_[np.ones(s, bool), np.zeros(g, bool)]
                            for s, g in counts.values()])
    image = np.concatenate([np.full(s + g, i, np.int32)
                            for i, (s, g) in enumerate(counts.values())])
    n = len(label)
    names = list(counts)
    return samples.Samples(np.zeros((n, 1), np.float32), label, np.zeros(n, np.float32),
                           np.zeros(n, np.float32), image, [f"{s}/0" for s in names], names,
                           [f"{s}/g" for s in names], ["" for _ in names])


def _per_class(store: samples.Samples, rows: np.ndarray) -> dict[str, tuple[int, int]]:
    return {s: (int(store.label[rows][store.source[rows] == s].sum()),
                int((~store.label[rows][store.source[rows] == s]).sum()))
            for s in sorted(set(store.sources))}


def test_every_source_sets_the_equal_count_unless_told_a_small_one_does_not():
    store = _synthetic_store({"a": (3000, 9000), "b": (5000, 2500), "mine": (120, 700)})
    rows = np.arange(len(store))
    # the training command's rule: a user's few frames weigh as much as each other source
    equal = samples.Balancing().rows(store, rows, seed=0)
    assert _per_class(store, equal) == {"a": (120, 120), "b": (120, 120), "mine": (120, 120)}
    # the alternative that few-shot measures: a small source gives all it has, the others more
    apart = samples.Balancing(small_source_rows=2000).rows(store, rows, seed=0)
    assert _per_class(store, apart) == {"a": (2500, 2500), "b": (2500, 2500),
                                        "mine": (120, 120)}
    # every source small: the smallest sets the count again
    tiny = _synthetic_store({"a": (300, 900), "mine": (120, 700)})
    assert _per_class(tiny, samples.Balancing(small_source_rows=2000).rows(
        tiny, np.arange(len(tiny)), seed=0)) == {"a": (120, 120), "mine": (120, 120)}
    # a model file from before the setting was recorded: every source set the count
    assert samples.Balancing.from_dict({"per_class": None, "per_source": True,
                                        "equal_sources": True}) == samples.Balancing()
    apart_again = samples.Balancing.from_dict(samples.Balancing(small_source_rows=2000).as_dict())
    assert apart_again.small_source_rows == 2000


def _camera_folder(root, name: str, rows: list[dict[str, str]]):
    """A user's mask folder (images/ + sky_masks/) of some sample frames."""
    folder = root / name
    for sub in ("images", "sky_masks"):
        (folder / sub).mkdir(parents=True)
    for r in rows:
        stem = r["stem"]
        shutil.copy(SAMPLES / r["image"], folder / "images" / f"{stem}.png")
        shutil.copy(SAMPLES / r["sky_mask"], folder / "sky_masks" / f"{stem}.png")
    return folder


def test_several_data_folders_are_read_as_one(tmp_path):
    rows = [r for r in sample_rows() if r["source"] == "camvid"]
    mine = _camera_folder(tmp_path, "my_camera", rows)
    both = datasets.open_all([SAMPLES, mine])
    shipped = datasets.open_any(SAMPLES)
    assert len(both.items) == len(shipped.items) + len(rows)
    assert {i.source for i in both.items} == {i.source for i in shipped.items} | {"my_camera"}
    # the training command takes both: the store holds the four sources
    store = tmp_path / "store"
    run = subprocess.run([console_script("sky-filter-train"), "extract", str(SAMPLES), str(mine),
                          "--out", str(store), "--quiet", "--jobs", "1", "--n-features", "300"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert set(samples.load_store(store).sources) == {i.source for i in both.items}
    again = _camera_folder(tmp_path / "other", "my_camera", rows[:1])
    with pytest.raises(DatasetError, match="'my_camera' is in both"):
        datasets.open_all([mine, again])
    with pytest.raises(DatasetError, match="'camvid' is in both"):
        datasets.open_all([SAMPLES, _camera_folder(tmp_path / "x", "camvid", rows[:1])])
    run = subprocess.run([console_script("sky-filter-train"), "extract", str(mine), str(again),
                          "--out", str(tmp_path / "refused"), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 2 and "'my_camera' is in both" in run.stderr


def test_k_frames_come_from_the_training_groups_only(tmp_path):
    extract.run(datasets.manifest(SAMPLES / "manifest.tsv").items, OrbSettings(n_features=500),
                tmp_path, jobs=1, progress=False)
    store = samples.load_store(tmp_path)
    validation = samples.held_out_groups(store.sources, store.groups, seed=0)
    rng = np.random.default_rng(0)
    for held in sorted(set(store.sources)):
        own = [i for i, s in enumerate(store.sources) if s == held]
        training_images = [i for i in own if store.groups[i] not in validation]
        assert training_images and len(training_images) < len(own)  # the test can fail
        for k, expected in ((0, 0), (1, 1), (few_shot.ALL, len(training_images))):
            rows, images = few_shot.training_rows(store, held, k, validation, rng)
            assert images == expected
            assert np.array_equal(rows[store.source[rows] != held],
                                  np.flatnonzero(store.source != held))
            seen = set(store.image[rows][store.source[rows] == held].tolist())
            assert len(seen) == expected and seen <= set(training_images)
    with pytest.raises(SettingsError, match="frames must be"):
        few_shot.training_rows(store, "camvid", -5, validation, rng)
    # refused before any fit: a fit with these hyperparameters would fail with another error
    with pytest.raises(SettingsError, match="got -5"):
        few_shot.run(store, np.arange(3), {"n_estimators": -1}, 0.5, frames=(0, -5), seeds=1)
    trials = few_shot.run(store, np.arange(3),
                          {"n_estimators": 3, "max_depth": 3}, 0.5, frames=(0, few_shot.ALL),
                          seeds=2)
    assert len(trials) == len(set(store.sources)) * 2 * 2
    assert {t.seed for t in trials} == {0, 1}
    figures = few_shot.summary(trials)  # what the report's table shows, as figures
    assert figures["camvid"]["all"]["images"] == [1.0, 1.0]  # its one training image, each seed
    assert figures["camvid"]["0"]["images"] == [0.0, 0.0]  # left out: none of its images


def test_few_shot_cli_with_the_shipped_recipe(tmp_path, tree_sample_store):
    store = tree_sample_store
    report = tmp_path / "few.md"
    run = subprocess.run([*RESEARCH, "few-shot", "--out", str(store),
                          "--model", str(SHIPPED), "--frames", "0,all", "--seeds", "1",
                          "--report", str(report)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert report.read_text() in run.stdout
    figures = json.loads(report.with_suffix(".json").read_text())
    # the model file's own threshold (its recipe)
    assert figures["threshold"] == model_file.load(SHIPPED).operating_threshold
    assert set(figures["per_source"]) == {"camvid", "fisheye_gnss_sky", "wsiseg_allsky"}
    assert figures["per_source"]["fisheye_gnss_sky"]["all"]["images"] == [2.0]
    assert figures["per_source"]["fisheye_gnss_sky"]["0"]["images"] == [0.0]
    # a store labelled in another convention than the model's is refused, with the reason
    other = tmp_path / "as_labelled"
    subprocess.run([console_script("sky-filter-train"), "extract", str(SAMPLES), "--out",
                    str(other), "--quiet", "--jobs", "1", "--limit-per-source", "1"],
                   check=True, capture_output=True, timeout=300)
    run = subprocess.run([*RESEARCH, "few-shot", "--out", str(other),
                          "--model", str(SHIPPED)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 2 and "labelled 'as-labelled'" in run.stderr


def test_a_source_of_one_recording_is_refused_with_what_to_do():
    with pytest.raises(DatasetError, match="name its images by recording"):
        samples.held_out_groups(["mine", "mine", "a", "a"], ["mine/frame", "mine/frame",
                                                              "a/1", "a/2"])
