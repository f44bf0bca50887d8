"""``sky-filter pose-eval``: what removing sky keypoints does to relative pose estimation.

For frame pairs (k, k+n) of one camera: ORB as the node detects it, descriptor matching with a
ratio test, then the relative pose by RANSAC on the essential matrix of undistorted bearings,
once per keypoint set: no filter, the model's non-sky keypoints, ORB detecting anew with the
node's dense mask (what a SLAM given ``~/mask`` sees), the static-mask baseline, and, where sky
masks exist, the ground-truth mask (the best case). Errors are against ground-truth
poses (TUM format) or, for a camera known to stand still, against no motion at all.

ROS-free: a bag's frames reach :func:`evaluate_pairs` already decoded (``cli.py`` reads bags).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros.errors import DatasetError, SettingsError
from sky_filter_ros.filter.features import to_bgr
from sky_filter_ros.filter.fov import FieldOfView
from sky_filter_ros.filter.pipeline import SkyFilter
from sky_filter_training.evaluation.evaluate import static_region
from sky_filter_training.evaluation.labels import label_keypoints

METHODS = ("no_filter", "model", "dense_mask", "static_mask", "ground_truth_mask")
RATIO_TEST = 0.8
MIN_MATCHES = 8
#: bearings further than this from the optical axis are left out: the essential-matrix solver
#: works on the normalised image plane, where such rays run off to infinity
MAX_OFF_AXIS_DEG = 85.0
RANSAC_PX = 1.5  # RANSAC threshold, pixels at the image centre's scale


@dataclass(frozen=True)
class Camera:
    """Intrinsics: ``equidistant`` (r = f theta, no distortion: a fisheye lens circle),
    ``fisheye`` (OpenCV's Kannala-Brandt, four coefficients) or ``pinhole`` (OpenCV's
    radial-tangential coefficients)."""

    model: str
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()

    @classmethod
    def from_fov(cls, fov: FieldOfView, field_deg: float = 180.0) -> Camera:
        """An equidistant camera whose lens circle spans ``field_deg``."""
        if not fov.is_circle:
            raise SettingsError("no lens circle was found: give the camera (--camera cam.yaml)")
        f = fov.radius / math.radians(field_deg / 2)
        return cls("equidistant", f, f, fov.center_x, fov.center_y)

    @classmethod
    def from_yaml(cls, path: str | Path) -> Camera:
        """``model``, ``fx``, ``fy``, ``cx``, ``cy`` and optional ``distortion`` (a list)."""
        import yaml

        d = yaml.safe_load(Path(path).read_text()) or {}
        try:
            camera = cls(str(d["model"]), float(d["fx"]), float(d["fy"]), float(d["cx"]),
                         float(d["cy"]), tuple(float(v) for v in d.get("distortion", ())))
        except (KeyError, TypeError, ValueError) as exc:
            raise SettingsError(f"{path}: a camera needs model, fx, fy, cx, cy: {exc}") from exc
        if camera.model not in ("equidistant", "fisheye", "pinhole"):
            raise SettingsError(f"{path}: model must be equidistant, fisheye or pinhole")
        return camera

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    def bearings(self, points: np.ndarray) -> np.ndarray:
        """Unit viewing rays (N, 3) of pixel points (N, 2)."""
        p = np.asarray(points, np.float64).reshape(-1, 1, 2)
        if self.model == "equidistant":
            x = (p[:, 0, 0] - self.cx) / self.fx
            y = (p[:, 0, 1] - self.cy) / self.fy
            theta = np.hypot(x, y)
            phi = np.arctan2(y, x)
            return np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                                    np.cos(theta)])
        d = np.array(self.distortion or (0.0,) * (4 if self.model == "fisheye" else 5))
        undistort = cv2.fisheye.undistortPoints if self.model == "fisheye" \
            else cv2.undistortPoints
        n = undistort(p, self.matrix, d).reshape(-1, 2)
        rays = np.column_stack([n, np.ones(len(n))])
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def read_tum(path: str | Path) -> dict[float, tuple[np.ndarray, np.ndarray]]:
    """TUM trajectory ``t tx ty tz qx qy qz qw`` (camera to world) -> {t: (R, t)}."""
    poses = {}
    for line in Path(path).read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        v = [float(x) for x in line.split()]
        if len(v) != 8:
            raise DatasetError(f"{path}: a TUM line has 8 numbers: {line!r}")
        qx, qy, qz, qw = v[4:]
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
        r = np.array([
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])
        poses[v[0]] = (r, np.array(v[1:4]))
    return poses


def relative_motion(pose_a: tuple[np.ndarray, np.ndarray],
                    pose_b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) taking points from camera a's frame to camera b's (x_b = R x_a + t), as
    cv2.recoverPose gives it, from two camera-to-world poses."""
    (ra, ta), (rb, tb) = pose_a, pose_b
    return rb.T @ ra, rb.T @ (ta - tb)


@dataclass(frozen=True)
class Frame:
    """One frame of the sequence: its image, time, and sky mask where one exists."""

    name: str
    stamp: float
    image: np.ndarray
    sky: np.ndarray | None = None
    void: np.ndarray | None = None


@dataclass
class PairResult:
    first: str
    second: str
    method: str
    keypoints: int
    matches: int
    inliers: int
    solved: bool  # a relative pose came out of RANSAC
    rotation_error_deg: float  # nan when not solved or without ground truth
    translation_error_deg: float  # nan when not solved or without ground-truth translation

    @property
    def failed(self) -> bool:
        return not self.solved


@dataclass
class _Detected:
    points: np.ndarray
    descriptors: np.ndarray
    bearings: np.ndarray
    keep: dict[str, np.ndarray] = field(default_factory=dict)  # method -> keypoint subset
    #: methods with a detection of their own (ORB run again with the dense mask)
    own: dict[str, _Detected] = field(default_factory=dict)


def _angle_deg(r: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))))


def _on_plane(bearings: np.ndarray) -> np.ndarray:
    return bearings[:, 2] > math.cos(math.radians(MAX_OFF_AXIS_DEG))


def _detect(sky_filter: SkyFilter, frame: Frame, camera: Camera,
            static_fraction: float, orb: cv2.ORB | None) -> _Detected:
    """The keypoints of one frame and each method's subset; ``orb``: the node's detector, to
    run again with the dense mask (None when the model file has no mask forest)."""
    result = sky_filter.process(frame.image, with_mask=orb is not None)
    bearings = camera.bearings(result.points)
    on_plane = _on_plane(bearings)
    static_sky = static_region(result.fov.radius_norm(result.points),
                               result.points[:, 1] / frame.image.shape[0],
                               result.fov.is_circle, static_fraction)
    keep = {"no_filter": on_plane, "model": on_plane & ~result.is_sky,
            "static_mask": on_plane & ~static_sky}
    if frame.sky is not None:
        labels = label_keypoints(result.points, frame.sky, frame.void)
        keep["ground_truth_mask"] = on_plane & ~labels.is_sky
    own = {}
    if orb is not None and result.usable is not None:
        grey = cv2.cvtColor(to_bgr(frame.image), cv2.COLOR_BGR2GRAY)
        kps, desc = orb.detectAndCompute(grey, result.usable)
        points = (cv2.KeyPoint_convert(kps).astype(np.float32) if kps
                  else np.zeros((0, 2), np.float32))
        desc = desc if desc is not None else np.zeros((0, 32), np.uint8)
        masked_bearings = camera.bearings(points)
        own["dense_mask"] = _Detected(points, desc, masked_bearings,
                                      {"dense_mask": _on_plane(masked_bearings)})
    return _Detected(result.points, result.descriptors, bearings, keep, own)


def _relative_pose(a: _Detected, b: _Detected, ia: np.ndarray, ib: np.ndarray,
                   threshold: float) -> tuple[int, int, np.ndarray | None, np.ndarray | None]:
    """(matches, inliers, R, t) from the keypoints ``ia`` of a and ``ib`` of b."""
    if len(ia) < 2 or len(ib) < 2:
        return 0, 0, None, None
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(a.descriptors[ia], b.descriptors[ib], k=2)
    good = [m for m, *rest in (p for p in pairs if p)
            if rest and m.distance < RATIO_TEST * rest[0].distance]
    if len(good) < MIN_MATCHES:
        return len(good), 0, None, None
    ra = a.bearings[ia[[m.queryIdx for m in good]]]
    rb = b.bearings[ib[[m.trainIdx for m in good]]]
    pa, pb = ra[:, :2] / ra[:, 2:], rb[:, :2] / rb[:, 2:]
    e, mask = cv2.findEssentialMat(pa, pb, np.eye(3), method=cv2.RANSAC, prob=0.999,
                                   threshold=threshold)
    if e is None or e.shape != (3, 3):
        return len(good), 0, None, None
    # inliers of the RANSAC model (recoverPose's cheirality count means nothing when the
    # camera did not move: there is nothing to triangulate)
    inliers = int(mask.sum()) if mask is not None else 0
    _, r, t, _ = cv2.recoverPose(e, pa, pb, np.eye(3), mask=mask.copy() if mask is not None
                                 else None)
    return len(good), inliers, r, t.ravel()


def evaluate_pairs(sky_filter: SkyFilter, frames: Sequence[Frame], camera: Camera | None = None,
                   step: int = 1, poses: dict[float, tuple[np.ndarray, np.ndarray]] | None = None,
                   static_camera: bool = False, static_fraction: float = 0.85,
                   max_stamp_gap: float = 0.02, seed: int = 0) -> list[PairResult]:
    """Every pair (k, k + step) of ``frames`` (one camera, in time order), for every method.

    Ground truth: ``poses`` (matched to frames by nearest stamp within ``max_stamp_gap`` s), or
    ``static_camera`` (no motion at all), else none (only counts are reported).
    """
    cv2.setRNGSeed(seed)
    if len(frames) < step + 1:
        raise DatasetError(f"pose-eval needs more than {step} frames, got {len(frames)}")
    camera = camera or Camera.from_fov(sky_filter.field_of_view(to_bgr(frames[0].image)))
    threshold = RANSAC_PX / camera.fx
    stamps = np.array(sorted(poses)) if poses else np.zeros(0)
    orb = sky_filter.settings.orb.create() if sky_filter.has_mask else None
    detected = [_detect(sky_filter, f, camera, static_fraction, orb) for f in frames]

    def truth(k: int) -> tuple[np.ndarray, np.ndarray] | None:
        if static_camera:
            return np.eye(3), np.zeros(3)
        if poses is None or not len(stamps):
            return None
        j = int(np.argmin(np.abs(stamps - frames[k].stamp)))
        return poses[float(stamps[j])] if abs(stamps[j] - frames[k].stamp) <= max_stamp_gap \
            else None

    out = []
    for k in range(len(frames) - step):
        a, b = detected[k], detected[k + step]
        ta, tb = truth(k), truth(k + step)
        rel = relative_motion(ta, tb) if ta is not None and tb is not None else None
        for method in METHODS:
            da, db = a.own.get(method, a), b.own.get(method, b)
            if method not in da.keep or method not in db.keep:
                continue
            ia, ib = np.flatnonzero(da.keep[method]), np.flatnonzero(db.keep[method])
            matches, inliers, r, t = _relative_pose(da, db, ia, ib, threshold)
            rot = trans = float("nan")
            if r is not None and t is not None and rel is not None:
                rot = _angle_deg(r @ rel[0].T)
                if np.linalg.norm(rel[1]) > 1e-9:
                    cos = float(np.dot(t, rel[1]) / np.linalg.norm(t) / np.linalg.norm(rel[1]))
                    trans = math.degrees(math.acos(np.clip(cos, -1.0, 1.0)))
            out.append(PairResult(frames[k].name, frames[k + step].name, method,
                                  int(len(ia)), matches, inliers, r is not None, rot, trans))
    return out


@dataclass(frozen=True)
class MethodSummary:
    method: str
    pairs: int
    failures: int
    rotation_median_deg: float
    rotation_mean_deg: float
    rotation_p90_deg: float
    translation_median_deg: float
    inlier_ratio_median: float
    matches_median: float
    within_1deg: float  # share of all pairs (failures included) with rotation error <= 1 deg


def summarise(results: Iterable[PairResult]) -> list[MethodSummary]:
    """Per method: failures, rotation error statistics, translation direction error, inliers."""
    results = list(results)
    out = []
    for method in METHODS:
        rows = [r for r in results if r.method == method]
        if not rows:
            continue
        ok = [r for r in rows if not r.failed]
        rot = np.array([r.rotation_error_deg for r in ok
                        if not math.isnan(r.rotation_error_deg)])
        if not len(rot):
            rot = np.full(1, np.nan)
        trans = np.array([r.translation_error_deg for r in ok
                          if not math.isnan(r.translation_error_deg)])
        ratios = [r.inliers / r.matches for r in rows if r.matches]
        out.append(MethodSummary(
            method, len(rows), len(rows) - len(ok), float(np.median(rot)), float(np.mean(rot)),
            float(np.percentile(rot, 90)),
            float(np.median(trans)) if len(trans) else float("nan"),
            float(np.median(ratios)) if ratios else float("nan"),
            float(np.median([r.matches for r in rows])),
            sum(1 for r in ok if r.rotation_error_deg <= 1.0) / len(rows)))
    return out


def table(summary: list[MethodSummary]) -> str:
    lines = ["| method | pairs | failures | pairs within 1 deg | rotation error median / mean / "
             "p90 (deg) | translation direction error median (deg) | inlier ratio median | "
             "matches median |", "|---|---|---|---|---|---|---|---|"]
    for s in summary:
        trans = "n/a" if math.isnan(s.translation_median_deg) else f"{s.translation_median_deg:.2f}"
        lines.append(f"| {s.method} | {s.pairs} | {s.failures} | {s.within_1deg:.0%} | "
                     f"{s.rotation_median_deg:.3f} / "
                     f"{s.rotation_mean_deg:.3f} / {s.rotation_p90_deg:.3f} | {trans} | "
                     f"{s.inlier_ratio_median:.2f} | {s.matches_median:.0f} |")
    return "\n".join(lines)


def write_outputs(out_dir: Path, results: list[PairResult], summary: list[MethodSummary]) -> None:
    """pairs.csv, summary.md and, where matplotlib is installed, the rotation error CDF."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with (out_dir / "pairs.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["first", "second", "method", "keypoints", "matches", "inliers", "solved",
                    "rotation_error_deg", "translation_error_deg"])
        for r in results:
            w.writerow([r.first, r.second, r.method, r.keypoints, r.matches, r.inliers,
                        int(r.solved), f"{r.rotation_error_deg:.5f}",
                        f"{r.translation_error_deg:.5f}"])
    (out_dir / "summary.md").write_text(table(summary) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for method in METHODS:
        rows = [r for r in results if r.method == method]
        errors = np.sort([r.rotation_error_deg for r in rows
                          if not r.failed and not math.isnan(r.rotation_error_deg)])
        if len(errors):  # failures never arrive: the curve ends below 1 by their share
            ax.step(np.maximum(errors, 1e-3), np.arange(1, len(errors) + 1) / len(rows),
                    where="post", label=method)
    ax.set_xlabel("rotation error (degrees; 0.001 and below drawn at 0.001)")
    ax.set_ylabel("share of all frame pairs")
    ax.set_xscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "rotation_error_cdf.png", dpi=110)
    plt.close(fig)
