"""Per-run metrics, per-condition medians and spread, the Markdown table and the top-view plot
of the SLAM benchmark."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from . import metrics

#: a run that tracked at least this share of the frames has its ATE and RPE counted
ATE_MIN_TRACKED = 0.9
#: a run whose map was reset this often after initialising fell into a loop of resets
RESET_LOOP = 2


def run_metrics(raw: dict[str, Any], groundtruth: np.ndarray | None) -> dict[str, Any]:
    """What one run did: tracked share, resets, first tracked frame, ATE, RPE, ms per frame."""
    frames = raw["frames"]
    valid = [f["valid"] for f in frames]
    initialised, resets = False, 0
    segments: list[list[dict[str, Any]]] = [[]]  # the poses of each map, split at its resets
    for f in frames:
        if f["valid"]:
            initialised = True
            segments[-1].append(f)
        elif initialised and f["state"] == "NOT_INITIALIZED":
            resets += 1  # the map was reset: tracking starts over, in a new frame
            initialised = False
            segments.append([])
    tracked = float(np.mean(valid)) if frames else 0.0
    longest = max(segments, key=len)
    out: dict[str, Any] = {
        "tracked_share": round(tracked, 4), "map_resets": resets,
        "reset_loop": resets >= RESET_LOOP,
        "initialised_at_frame": next((i for i, v in enumerate(valid) if v), None),
        "ms_per_frame": round(float(raw["ms_per_frame"]), 2),
        "ate_rmse_m": None, "rpe_1s_m": None, "rpe_1s_deg": None}
    out["longest_map_share"] = round(len(longest) / max(len(frames), 1), 4)
    # poses of two maps share no frame: the ATE is taken on one map that tracked most frames
    if groundtruth is not None and len(longest) >= ATE_MIN_TRACKED * len(frames) > 0:
        estimate = np.array([f["tum"] for f in longest])
        ate = metrics.ate_rmse(estimate, groundtruth)
        rpe_m, rpe_deg = metrics.rpe(estimate, groundtruth)
        out.update(ate_rmse_m=None if ate is None else round(ate, 4),
                   rpe_1s_m=None if rpe_m is None else round(rpe_m, 4),
                   rpe_1s_deg=None if rpe_deg is None else round(rpe_deg, 3))
    return out


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def _spread(values: list[float]) -> list[float] | None:
    return [float(np.min(values)), float(np.max(values))] if values else None


def condition_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    tracked = [r["tracked_share"] for r in runs]
    ates = [r["ate_rmse_m"] for r in runs if r["ate_rmse_m"] is not None]
    return {
        "runs": runs, "n_runs": len(runs),
        "tracked_share_median": _median(tracked),
        "tracked_share_range": _spread(tracked),
        "runs_in_reset_loops": sum(r["reset_loop"] for r in runs),
        "runs_tracking_90": sum(r["longest_map_share"] >= ATE_MIN_TRACKED for r in runs),
        "ate_rmse_m_median": _median(ates), "ate_rmse_m_range": _spread(ates),
        "rpe_1s_m_median": _median([r["rpe_1s_m"] for r in runs
                                    if r["rpe_1s_m"] is not None]),
        "ms_per_frame_median": _median([r["ms_per_frame"] for r in runs]),
    }


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown(summary: dict[str, Any]) -> str:
    lines = [f"# ORB-SLAM3 monocular on {summary['sequence']}", "",
             f"{summary['frames']} frames, {summary['runs']} runs per condition, interleaved; "
             f"vocabulary {summary['vocabulary']}. ATE after Sim(3) alignment, of the runs whose "
             f"one map tracked at least {ATE_MIN_TRACKED:.0%} of the frames; a reset loop is "
             f"{RESET_LOOP} or more map resets after initialising.", "",
             "| condition | masked share (median) | tracked share: median (range) | runs tracking "
             ">= 90% | runs in reset loops | ATE RMSE m: median (range) | RPE 1 s m | ms / frame |",
             "|---|---|---|---|---|---|---|---|"]
    for name, c in summary["conditions"].items():
        rng = c["tracked_share_range"] or [None, None]
        ate_rng = c["ate_rmse_m_range"]
        lines.append(
            f"| {name} | {c.get('masked_share_median', 0):.3f} | "
            f"{_fmt(c['tracked_share_median'])} ({_fmt(rng[0])}-{_fmt(rng[1])}) | "
            f"{c['runs_tracking_90']} of {c['n_runs']} | {c['runs_in_reset_loops']} | "
            f"{_fmt(c['ate_rmse_m_median'])}"
            + (f" ({_fmt(ate_rng[0])}-{_fmt(ate_rng[1])})" if ate_rng else "")
            + f" | {_fmt(c['rpe_1s_m_median'])} | {_fmt(c['ms_per_frame_median'], 1)} |")
    return "\n".join(lines) + "\n"


def plot(summary: dict[str, Any], run_files: dict[str, list[Path]],
         groundtruth: np.ndarray | None, path: Path) -> Path | None:
    """Top view (x, z of the camera frame) of the ground truth and of each condition's median
    run (by ATE where runs qualify, else by tracked share), Sim(3)-aligned."""
    if groundtruth is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(groundtruth[:, 1], groundtruth[:, 3], "k-", lw=2, label="ground truth (GPS/INS)")
    for name, c in summary["conditions"].items():
        runs = c["runs"]
        scored = [i for i, r in enumerate(runs) if r["ate_rmse_m"] is not None]
        field = "ate_rmse_m" if scored else "tracked_share"
        order = sorted(scored or range(len(runs)), key=lambda i, rs=runs, f=field: rs[i][f])
        if not order:
            continue
        chosen = order[len(order) // 2]
        frames = json.loads(run_files[name][chosen].read_text())["frames"]
        est = np.array([f["tum"] for f in frames if f["valid"]])
        if len(est) < 3:
            continue
        e, g = metrics.associate(est, groundtruth)
        if len(e) < 3:
            continue
        s, r, t = metrics.umeyama_sim3(e[:, 1:4], g[:, 1:4])
        aligned = (s * (r @ est[:, 1:4].T)).T + t
        ax.plot(aligned[:, 0], aligned[:, 2], lw=1, label=f"{name} (tracked "
                f"{runs[chosen]['tracked_share']:.0%})")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z, forward (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.set_title(f"{summary['sequence']}: median run per condition")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
