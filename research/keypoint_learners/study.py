"""Keypoint learners and frame-relative columns: does another learner, or columns that read a
keypoint against its own frame, rank a camera left out of training better than the shipped
RandomForest on the shipped columns?

The do-no-harm targets (issue: first, do no harm) are short on the sky side: with the shipped
features and forest, a source left out keeps at least 95% of its non-sky keypoints but loses a
mean 0.22 of its sky, and even each source's own 95%-kept threshold (an oracle) removes only
0.63. That study blamed the ranking. This one tries what might rank better, each through the
training pipeline's own leave-one-source-out (``sky_filter_training.loso.run``: balancing,
search, the no-harm threshold chosen without the source), on the sample store of the shipped
model's recipe:

- learners: ``rf`` (shipped), ``extratrees``, ``hgb`` (HistGradientBoosting) and
  ``rf+extratrees`` (both forests averaged tree by tree, ``sky_filter_training.paired_forest``);
- columns added to the shipped 53, computed here from the store and its images (nothing in the
  product computes them):
  - ``ranks``: eight columns (large patch V, B, blue minus red and V spread, the 24 px
    gradient, the centre's V, the sharpness, ORB's response) as each keypoint's rank among the
    frame's keypoints, 0 to 1: a camera's exposure and white balance shift every keypoint
    alike, a rank not at all;
  - ``cdf``: five colour columns (large patch V, B, blue minus red, S, the centre's V) read
    against the whole frame's pixels inside the field of view (their share at or below it on
    the quarter-size copy): the same idea, with the frame's pixels as the reference, which a
    frame of few keypoints (the camera at sea: eight a frame) still has.

Per variant, seed and source left out: ROC AUC, the threshold chosen without the source, the
non-sky kept and sky removed there, and the sky removed at the source's own 95%-kept threshold
(the oracle). Usage, from the repository root (about 31 minutes a seed on two cores):

    .venv/bin/python research/keypoint_learners/study.py --out work/train_tree --seeds 0 1 \
        > research/results/keypoint_learners/table.md
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from sklearn.metrics import roc_auc_score

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from research.studies import no_harm  # noqa: E402
from sky_filter_ros.filter import features  # noqa: E402
from sky_filter_ros.filter.fov import detect_fov  # noqa: E402
from sky_filter_training import fit, loso, samples  # noqa: E402
from sky_filter_training.samples import Samples, load_store  # noqa: E402

RANKED = ("large_mean_v", "large_mean_b", "large_blue_minus_red", "large_std_v", "grad_mean_24",
          "centre_v", "sharp_grad_mean_7", "kp_response")
#: column -> the quarter-size plane it is read against
CDF = (("large_mean_v", "v"), ("large_mean_b", "b"), ("large_blue_minus_red", "b-r"),
       ("large_mean_s", "s"), ("centre_v", "v"))
VARIANTS = (("rf", "shipped"), ("extratrees", "shipped"), ("hgb", "shipped"),
            ("rf+extratrees", "shipped"), ("rf", "ranks"), ("hgb", "ranks"), ("rf", "cdf"),
            ("hgb", "cdf"))


def _by_image(store: Samples) -> list[np.ndarray]:
    """Each image's rows of the store."""
    order = np.argsort(store.image, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(store.image[order])) + 1)


def _share_at_or_below(reference: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Mid-rank share of ``reference`` below each of ``values`` (ties count half), 0 to 1."""
    ordered = np.sort(reference)
    low = np.searchsorted(ordered, values, "left")
    high = np.searchsorted(ordered, values, "right")
    return ((low + high) / (2.0 * max(len(ordered), 1))).astype(np.float32)


def rank_columns(store: Samples) -> np.ndarray:
    """(N, len(RANKED)): each keypoint's mid-rank among its frame's keypoints."""
    idx = features.column_indices(list(RANKED))
    out = np.zeros((len(store), len(RANKED)), np.float32)
    for rows in _by_image(store):
        x = store.x[rows][:, idx]
        for j in range(len(RANKED)):
            out[rows, j] = _share_at_or_below(x[:, j], x[:, j])
    return out


def cdf_columns(store: Samples) -> np.ndarray:
    """(N, len(CDF)): each keypoint's value against its frame's quarter-size pixels inside the
    field of view."""
    idx = features.column_indices([name for name, _ in CDF])
    out = np.zeros((len(store), len(CDF)), np.float32)
    for rows in _by_image(store):
        image = cv2.imread(store.image_paths[int(store.image[rows[0]])])
        if image is None:
            raise FileNotFoundError(store.image_paths[int(store.image[rows[0]])])
        quarter = features.downsample(features.downsample(image, 2), 2)
        hsv = cv2.cvtColor(quarter, cv2.COLOR_BGR2HSV)
        yy, xx = np.mgrid[0:quarter.shape[0], 0:quarter.shape[1]]
        centres = np.stack([xx.ravel() * 4 + 2, yy.ravel() * 4 + 2], 1).astype(np.float32)
        inside = detect_fov(image).inside(centres)
        blue = quarter[..., 0].ravel()[inside].astype(np.float32)
        planes = {"v": hsv[..., 2].ravel()[inside].astype(np.float32),
                  "s": hsv[..., 1].ravel()[inside].astype(np.float32), "b": blue,
                  "b-r": blue - quarter[..., 2].ravel()[inside].astype(np.float32)}
        x = store.x[rows][:, idx]
        for j, (_, plane) in enumerate(CDF):
            out[rows, j] = _share_at_or_below(planes[plane], x[:, j])
    return out


def score(store: Samples, held: list[loso.HeldOut]) -> dict[str, dict[str, float]]:
    """Per source left out: ROC AUC, kept / removed at the threshold chosen without it, and
    the sky removed at its own 95%-kept threshold (the no-harm study's oracle)."""
    out = {}
    for h in held:
        label, p = store.label[h.rows], h.probability
        kept, removed = no_harm.kept_removed(label, p >= h.threshold)
        oracle = no_harm.kept_removed(label, p > no_harm.oracle_threshold(label, p))[1]
        out[h.source] = {"auc": float(roc_auc_score(label, p)), "threshold": h.threshold,
                         "non_sky_kept": kept, "sky_removed": removed,
                         "oracle_sky_removed": oracle}
    return out


def markdown(results: dict[str, dict[str, dict[str, dict[str, float]]]]) -> str:
    lines = ["# Keypoint learners and frame-relative columns, sources left out of training", "",
             "`python research/keypoint_learners/study.py` (its docstring says what each "
             "variant is). Per source: ROC AUC / non-sky kept / sky removed at the threshold "
             "chosen without it / sky removed at its own 95%-kept threshold (oracle).", ""]
    sources = sorted(next(iter(next(iter(results.values())).values())))
    lines += ["| variant | seed | " + " | ".join(sources) + " | mean removed | lowest kept "
              "| mean oracle | sources AUC >= 0.90 |",
              "|---" * (len(sources) + 6) + "|"]
    for variant, by_seed in results.items():
        for seed, per in by_seed.items():
            cells = [f"{per[s]['auc']:.3f} / {per[s]['non_sky_kept']:.3f} / "
                     f"{per[s]['sky_removed']:.3f} / {per[s]['oracle_sky_removed']:.3f}"
                     for s in sources]
            mean_removed = np.mean([per[s]["sky_removed"] for s in sources])
            lowest = min(per[s]["non_sky_kept"] for s in sources)
            oracle = np.mean([per[s]["oracle_sky_removed"] for s in sources])
            good = sum(per[s]["auc"] >= 0.90 for s in sources)
            lines.append(f"| {variant} | {seed} | " + " | ".join(cells)
                         + f" | {mean_removed:.3f} | {lowest:.3f} | {oracle:.3f} | {good} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="work/train_tree", help="the sample store")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--variants", nargs="*", help="kind/columns pairs, e.g. rf/ranks")
    parser.add_argument("--n-iter", type=int, default=6)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args(argv)
    store = load_store(Path(args.out))
    shipped = features.column_indices(list(fit.DEFAULT_FEATURES))
    variants = ([tuple(v.split("/")) for v in args.variants] if args.variants else VARIANTS)
    extra: dict[str, np.ndarray | None] = {"shipped": None}
    if any(c == "ranks" for _, c in variants):
        extra["ranks"] = rank_columns(store)
    if any(c == "cdf" for _, c in variants):
        extra["cdf"] = cdf_columns(store)
    balancing = samples.Balancing(small_source_rows=1000)  # the shipped model's recipe
    results: dict[str, dict[str, dict[str, dict[str, float]]]] = {}
    for kind, columns in variants:
        added = extra[columns]
        widened = store if added is None else replace(store, x=np.hstack([store.x, added]))
        use = shipped if added is None else np.concatenate(
            [shipped, np.arange(store.x.shape[1], widened.x.shape[1])])
        for seed in args.seeds:
            held = loso.run(widened, use, kind, n_iter=args.n_iter, balancing=balancing,
                            seed=seed, jobs=args.jobs)
            results.setdefault(f"{kind}, {columns}", {})[str(seed)] = score(store, held)
            print(f"done: {kind}, {columns}, seed {seed}", file=sys.stderr, flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
