"""sky-filter pose-eval: bearings, ground truth, and relative pose on real all-sky frames."""

from __future__ import annotations

import math
import shutil
import subprocess

import cv2
import numpy as np
import pytest
from helpers import SAMPLES, console_script, load_sample, sample_rows

from sky_filter_ros.filter.fov import Circle, FieldOfView
from sky_filter_training.evaluation import pose_eval


def test_equidistant_bearings():
    cam = pose_eval.Camera.from_fov(FieldOfView(480, 450, (Circle(240.0, 225.0, 200.0),)))
    assert cam.fx == pytest.approx(200 / (math.pi / 2))
    rays = cam.bearings(np.array([[240.0, 225.0], [440.0, 225.0], [240.0, 125.0]]))
    np.testing.assert_allclose(rays[0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(rays[1], [1, 0, 0], atol=1e-12)  # the rim: 90 degrees
    np.testing.assert_allclose(rays[2], [0, -math.sin(math.pi / 4), math.cos(math.pi / 4)],
                               atol=1e-12)  # half-way to the rim: 45 degrees


def test_tum_poses_and_relative_motion(tmp_path):
    s = math.sqrt(0.5)
    (tmp_path / "gt.tum").write_text("# t tx ty tz qx qy qz qw\n"
                                     "1.0 0 0 0 0 0 0 1\n"
                                     f"2.0 1 0 0 0 0 {s} {s}\n")  # 90 degrees about z
    poses = pose_eval.read_tum(tmp_path / "gt.tum")
    np.testing.assert_allclose(poses[2.0][0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    r, t = pose_eval.relative_motion(poses[1.0], poses[2.0])
    # a world point at the first camera's origin seen from the second camera
    np.testing.assert_allclose(r @ np.zeros(3) + t, poses[2.0][0].T @ (np.zeros(3) -
                                                                       poses[2.0][1]))
    assert pose_eval._angle_deg(r) == pytest.approx(90.0)


def _allsky() -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    return [load_sample(row) for row in sample_rows() if row["source"] == "wsiseg_allsky"]


def test_a_known_rotation_is_recovered_on_a_real_frame(sky_filter):
    """Turning an all-sky frame 4 degrees about its lens centre is a camera rotation of 4
    degrees about the optical axis (equidistant lens, axis at the circle centre): with the sky
    masked by the ground truth, the estimate is within a fraction of a degree of it."""
    image, sky, void = _allsky()[0]
    fov = sky_filter.reconfigure().field_of_view(image)
    turn = cv2.getRotationMatrix2D((fov.center_x, fov.center_y), 4.0, 1.0)
    size = (image.shape[1], image.shape[0])
    turned = cv2.warpAffine(image, turn, size, flags=cv2.INTER_LINEAR)
    turned_sky = cv2.warpAffine(sky.astype(np.uint8), turn, size, flags=cv2.INTER_NEAREST) > 0
    frames = [pose_eval.Frame("a", 0.0, image, sky, void),
              pose_eval.Frame("b", 1.0, turned, turned_sky, None)]
    a = math.radians(4.0)  # image-plane rotation by +4 deg (counter-clockwise on screen)
    rz = np.array([[math.cos(a), math.sin(a), 0], [-math.sin(a), math.cos(a), 0], [0, 0, 1]])
    poses = {0.0: (np.eye(3), np.zeros(3)), 1.0: (rz.T, np.zeros(3))}
    results = pose_eval.evaluate_pairs(sky_filter.reconfigure(), frames,
                                       pose_eval.Camera.from_fov(fov), poses=poses)
    by_method = {r.method: r for r in results}
    assert set(by_method) == set(pose_eval.METHODS)
    best = by_method["ground_truth_mask"]
    assert best.solved and best.rotation_error_deg < 0.3, best
    assert by_method["no_filter"].solved
    # ORB detected anew with the dense mask: fewer keypoints than all of them, none in the sky
    # the mask removes (the keypoint counts are of on-plane keypoints of the first frame)
    assert 0 < by_method["dense_mask"].keypoints < by_method["no_filter"].keypoints


def test_cli_on_a_folder_of_static_all_sky_frames(tmp_path):
    """The two committed all-sky frames (one fixed camera, 50 frames apart) as a plain folder."""
    frames = tmp_path / "frames"
    frames.mkdir()
    for row in sample_rows():
        if row["source"] == "wsiseg_allsky":
            shutil.copy(SAMPLES / row["image"], frames)
    out = tmp_path / "pose"
    run = subprocess.run([console_script("sky-filter"), "pose-eval", str(frames),
                          "--static-camera", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "camera equidistant" in run.stdout
    assert "ground_truth_mask" not in run.stdout  # no masks in a plain folder
    rows = (out / "pairs.csv").read_text().splitlines()
    assert rows[0].startswith("first,second,method") and len(rows) == 5  # 4 methods, 1 pair
    methods = [r.split(",")[2] for r in rows[1:]]
    assert methods.count("no_filter") == 1 and "ground_truth_mask" not in methods
    assert (out / "summary.md").exists() and (out / "rotation_error_cdf.png").exists()
