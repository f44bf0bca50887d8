"""sky-filter evaluate: exact counts on hand-made inputs, and the CLI on the samples."""

from __future__ import annotations

import json
import subprocess

import cv2
import numpy as np
import pytest
from helpers import SAMPLES, console_script

from sky_filter_ros.filter import model
from sky_filter_ros.filter.features import FEATURE_SCHEMA, OrbSettings
from sky_filter_ros.filter.fov import FovSettings, whole_frame
from sky_filter_ros.filter.pipeline import FilterSettings, SkyFilter
from sky_filter_training.evaluation import evaluate as evaluation
from sky_filter_training.evaluation import scoring, sky_detector
from sky_filter_training.evaluation.datasets import mask_folder


def test_scores_of_known_decisions():
    label = np.array([True, True, False, False, False])
    predicted = np.array([True, False, False, False, True])
    s = evaluation._method_scores(label, predicted, np.full(5, 10.0))["all"]
    assert s["confusion"] == {"tn": 2, "fp": 1, "fn": 1, "tp": 1}
    assert s["sky_removed_share"] == 0.5
    assert s["non_sky_kept_share"] == pytest.approx(2 / 3)
    assert s["balanced_accuracy"] == pytest.approx((0.5 + 2 / 3) / 2)
    assert s["sky_precision"] == 0.5
    band = evaluation._method_scores(label, predicted, np.array([1, 10, 10, 1, 10.0]))
    assert band["outside_boundary_band"]["keypoints"] == 3


def blue_stump(path) -> None:
    """A one-split model: sky exactly when the keypoint's centre pixel has blue > 128."""
    ensemble = model.from_trees("mean_probability", [{
        "feature": np.array([0, 0, 0]), "threshold": np.array([128.0, -2, -2]),
        "left": np.array([1, -1, -1]), "right": np.array([2, -1, -1]),
        "value": np.array([0.0, 0.0, 1.0])}], n_features=1)
    model.save(path, ensemble, {"name": "blue_stump", "feature_schema": FEATURE_SCHEMA,
                                "feature_names": ["centre_b"], "orb": OrbSettings().to_dict(),
                                "operating_threshold": 0.5})


def test_evaluate_gives_exact_counts_on_a_hand_made_image(tmp_path):
    rng = np.random.default_rng(4)
    cells = rng.integers(0, 2, (24, 32)).astype(bool)
    pattern = np.kron(cells, np.ones((10, 10), bool))  # 240 x 320 squares
    image = np.zeros((240, 320, 3), np.uint8)
    image[:, :160][pattern[:, :160]] = (255, 0, 0)  # left: blue squares on black
    image[:, 160:][pattern[:, 160:]] = (0, 0, 255)  # right: red squares on black
    sky = np.zeros((240, 320), np.uint8)
    sky[:, :160] = 255  # the left half is "sky"
    root = tmp_path / "hand"
    (root / "images").mkdir(parents=True)
    (root / "sky_masks").mkdir()
    cv2.imwrite(str(root / "images" / "a.png"), image)
    cv2.imwrite(str(root / "sky_masks" / "a.png"), sky)
    blue_stump(tmp_path / "stump.joblib")
    f = SkyFilter(model.load(tmp_path / "stump.joblib"),
                  FilterSettings(OrbSettings(n_features=500), FovSettings(mode="none"), 0.5))
    points = f.process(image).points
    xs, ys = points[:, 0].astype(int), points[:, 1].astype(int)
    left, blue = xs < 160, image[ys, xs, 0] > 128
    expected = {"tp": int((left & blue).sum()), "fn": int((left & ~blue).sum()),
                "fp": int((~left & blue).sum()), "tn": int((~left & ~blue).sum())}
    assert expected["fp"] == 0 and min(expected["tp"], expected["fn"], expected["tn"]) > 10
    summary = evaluation.evaluate(f, mask_folder(root).items, tmp_path / "out")
    assert summary["total"]["model"]["all"]["confusion"] == expected
    nf = summary["total"]["no_filter"]["all"]
    assert nf["sky_removed_share"] == 0.0 and nf["non_sky_kept_share"] == 1.0
    assert (tmp_path / "out" / "hand__a_overlay.png").exists()
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["images"] == 1


def test_shen_wang_finds_a_flat_sky_above_texture():
    rng = np.random.default_rng(5)
    image = np.zeros((120, 160, 3), np.uint8)
    image[:50] = (230, 180, 120)  # smooth sky
    image[50:] = rng.integers(0, 255, (70, 160, 3), dtype=np.uint8)  # textured ground
    pts = np.array([[80, 20], [10, 40], [80, 90], [150, 110]], np.float32)
    np.testing.assert_array_equal(sky_detector.classify(image, pts, whole_frame(160, 120)),
                                  [True, True, False, False])


@pytest.mark.slow  # a real training / a full data scan: left out by --fast
def test_evaluate_cli_on_the_samples(tmp_path):
    run = subprocess.run([console_script("sky-filter"), "evaluate", str(SAMPLES), "--out",
                          str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["images"] == 8
    for method in ("model", "no_filter", "static_mask", "shen_wang"):
        assert method in summary["total"]
    # do no harm: the model keeps more of the non-sky keypoints than a static mask, and still
    # removes sky
    model = summary["per_source"]["fisheye_gnss_sky"]["model"]["all"]
    static = summary["per_source"]["fisheye_gnss_sky"]["static_mask"]["all"]
    assert model["non_sky_kept_share"] > static["non_sky_kept_share"]
    assert model["sky_removed_share"] > 0
    assert "total / model" in run.stdout
    # scored the way the shipped model learnt its labels, unless told otherwise
    assert summary["label_convention"] == SkyFilter.load().model.label_convention == "tree"
    assert "label convention: tree;" in run.stdout
    # the trade-off over sky_threshold: at the node's threshold it is the model's own score,
    # and a higher threshold never keeps fewer non-sky keypoints nor removes more sky ones
    threshold = f"{summary['sky_threshold']:.2f}"
    for source, rows in summary["thresholds"].items():
        if source == "pooled":
            continue
        model = summary["per_source"][source]["model"]["all"]
        assert rows[threshold]["balanced_accuracy"] == pytest.approx(model["balanced_accuracy"])
        assert rows[threshold]["non_sky_kept"] == pytest.approx(model["non_sky_kept_share"])
        kept = [r["non_sky_kept"] for r in rows.values()]
        removed = [r["sky_recall"] for r in rows.values()]
        assert kept == sorted(kept) and removed == sorted(removed, reverse=True)
        suggested = summary["suggested_sky_threshold"][source]
        assert f"{suggested:.2f}" in rows and suggested >= scoring.THRESHOLD_FLOOR
        assert f"suggested sky_threshold for {source}: {suggested:.2f}" in run.stdout


def test_evaluate_a_bag_with_masks(tmp_path):
    import shutil

    from sky_filter_ros.ros import sample_bag

    bag = sample_bag.write(tmp_path / "bag")
    masks = tmp_path / "masks"
    masks.mkdir()
    for i, (_, _, mask_path) in enumerate(sample_bag.sample_images()):
        if i % 2 == 0:  # only some frames are labelled
            shutil.copy(mask_path, masks / f"{i:06d}.png")
    run = subprocess.run([console_script("sky-filter"), "evaluate", "--bag", str(bag), "--masks",
                          str(masks), "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["images"] == 3


def test_tree_convention_turns_sky_between_branches_into_tree():
    """A 200x200 mask: open sky above row 60, a crown below with a 3 px wide gap of sky through
    it and a 40x40 clearing. The gap becomes tree; open sky and the clearing (wider than twice
    the 2 px disc radius of a 200 px frame) stay sky."""
    from sky_filter_training.evaluation.labels import tree_convention

    sky = np.zeros((200, 200), bool)
    sky[:60] = True
    sky[60:200, 100:103] = True  # a narrow gap through the crown
    sky[120:160, 20:60] = True  # a clearing
    tree = tree_convention(sky)
    assert tree[:58].all() and tree[122:158, 22:58].all()  # open sky and the clearing
    assert not tree[70:200, 100:103].any()  # the gap is tree now
    assert not (tree & ~sky).any()  # nothing becomes sky
