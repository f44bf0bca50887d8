"""Trajectory metrics of a monocular run against ground truth: ATE RMSE after a Sim(3)
Umeyama alignment (a monocular map has no metric scale), and RPE over a fixed time step."""

from __future__ import annotations

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of quaternions (N, 4) given as x y z w."""
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def associate(estimate: np.ndarray, groundtruth: np.ndarray,
              max_dt: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Rows of both (TUM: t x y z qx qy qz qw) paired by nearest stamp within ``max_dt``."""
    idx = np.searchsorted(groundtruth[:, 0], estimate[:, 0])
    idx = np.clip(idx, 1, len(groundtruth) - 1)
    left, right = groundtruth[idx - 1, 0], groundtruth[idx, 0]
    idx = np.where(np.abs(estimate[:, 0] - left) <= np.abs(estimate[:, 0] - right), idx - 1, idx)
    ok = np.abs(groundtruth[idx, 0] - estimate[:, 0]) <= max_dt
    return estimate[ok], groundtruth[idx[ok]]


def umeyama_sim3(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Scale s, rotation R, translation t minimising |target - (s R source + t)|^2."""
    mu_s, mu_t = source.mean(0), target.mean(0)
    xs, xt = source - mu_s, target - mu_t
    cov = xt.T @ xs / len(source)
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1
    r = u @ sign @ vt
    var = (xs ** 2).sum() / len(source)
    s = float(np.trace(np.diag(d) @ sign) / var) if var > 0 else 1.0
    return s, r, mu_t - s * r @ mu_s


def ate_rmse(estimate: np.ndarray, groundtruth: np.ndarray) -> float | None:
    """ATE RMSE in metres after Sim(3) alignment; None with fewer than 3 paired poses."""
    est, gt = associate(estimate, groundtruth)
    if len(est) < 3:
        return None
    s, r, t = umeyama_sim3(est[:, 1:4], gt[:, 1:4])
    aligned = (s * (r @ est[:, 1:4].T)).T + t
    return float(np.sqrt(((aligned - gt[:, 1:4]) ** 2).sum(1).mean()))


def rpe(estimate: np.ndarray, groundtruth: np.ndarray,
        delta_s: float = 1.0) -> tuple[float | None, float | None]:
    """RPE over ``delta_s`` seconds: (translation RMSE in metres after the Sim(3) scale,
    rotation RMSE in degrees); None where no pair of poses is that far apart."""
    est, gt = associate(estimate, groundtruth)
    if len(est) < 3:
        return None, None
    s, _, _ = umeyama_sim3(est[:, 1:4], gt[:, 1:4])
    re, rg = quat_to_matrix(est[:, 4:8]), quat_to_matrix(gt[:, 4:8])
    j = np.searchsorted(est[:, 0], est[:, 0] + delta_s)
    ok = j < len(est)
    i, j = np.nonzero(ok)[0], j[ok]
    if len(i) == 0:
        return None, None
    trans, rot = [], []
    for a, b in zip(i, j, strict=True):
        de_r = re[a].T @ re[b]
        de_t = re[a].T @ (est[b, 1:4] - est[a, 1:4]) * s
        dg_r = rg[a].T @ rg[b]
        dg_t = rg[a].T @ (gt[b, 1:4] - gt[a, 1:4])
        err_r = dg_r.T @ de_r
        trans.append(np.linalg.norm(dg_r.T @ (de_t - dg_t)))
        rot.append(np.degrees(np.arccos(np.clip((np.trace(err_r) - 1) / 2, -1, 1))))
    return (float(np.sqrt(np.mean(np.square(trans)))),
            float(np.sqrt(np.mean(np.square(rot)))))
