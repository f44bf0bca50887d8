"""The keypoint model and the mask's cell map together: do they rank better on a camera left out?

    python research/fused_keypoints/study.py ../shared/data --store work/train_tree

Why (the do-no-harm issue: ROC AUC >= 0.90 on every source left out, and the mean sky removed
at 95% non-sky kept, both short because of the ranking): the keypoint model reads a keypoint's
neighbourhood (boxes up to 96 px); the mask's cell forest reads the 16 px cells of the whole
frame at a quarter of its size. The cell map alone ranks worse than the keypoint model on
every source (``research/cell_keypoints``), but the two see different things, so their errors
may not coincide. This study scores the keypoint model's left-out probabilities (the
``loso_probabilities.npz`` of ``sky-filter-train run --loso``: each source scored by a model
fitted without it) beside the cell map's P at the same keypoints (a mask forest of the
shipped recipe fitted without that source, P bilinearly between cell centres) and fusions of
the two. Printed per source: ROC AUC, and non-sky kept / sky removed at the threshold keeping
95% of the non-sky keypoints (each source's own: an oracle, as in the no-harm study).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from sklearn.metrics import roc_auc_score

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from research.cell_keypoints.study import interpolated, oracle_95  # noqa: E402
from sky_filter_ros.filter import dense_mask, model  # noqa: E402
from sky_filter_ros.filter.fov import detect_fov  # noqa: E402
from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH  # noqa: E402
from sky_filter_training import loso, mask, samples  # noqa: E402
from sky_filter_training.cli import LOSO_FILE  # noqa: E402
from sky_filter_training.convert import to_ensemble  # noqa: E402
from sky_filter_training.evaluation import datasets  # noqa: E402


def _logit(p: np.ndarray) -> np.ndarray:
    q = np.clip(p, 1e-4, 1 - 1e-4)
    return np.log(q / (1 - q))


#: the scores compared: each maps (keypoint P, cell P) to a ranking score
FUSIONS: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "keypoint model": lambda k, c: k,
    "cell map": lambda k, c: c,
    "mean": lambda k, c: (k + c) / 2,
    "0.7 keypoint + 0.3 cell": lambda k, c: 0.7 * k + 0.3 * c,
    "logit mean": lambda k, c: _logit(k) + _logit(c),
    "product": lambda k, c: k * c,
    "min": np.minimum,
}


def store_points(store_dir: Path) -> np.ndarray:
    """Every store row's keypoint (x, y), in ``samples.load_store``'s row order."""
    files = sorted((store_dir / "samples").glob("*.npz"))
    parts = []
    for f in files:
        with np.load(f) as d:
            parts.append(d["points"])
    return np.concatenate(parts)


def cell_p_at_rows(store: samples.Samples, points: np.ndarray, rows: np.ndarray,
                   forest: model.TreeEnsemble, items: dict[str, datasets.LabelledImage]
                   ) -> np.ndarray:
    """The cell map's P(sky) at each of ``rows``' keypoints, each image classified once."""
    out = np.empty(len(rows), np.float32)
    images = store.image[rows]
    for i in np.unique(images):
        bgr, _, _ = items[store.image_ids[i]].load()
        h, w = bgr.shape[:2]
        inside = dense_mask.fov_mask(detect_fov(bgr), h, w)
        cell_p = dense_mask.sky_probability(forest, bgr, dense_mask.cells_inside(inside))
        mine = np.flatnonzero(images == i)
        out[mine] = interpolated(cell_p, points[rows[mine]])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path)
    ap.add_argument("--store", type=Path, required=True,
                    help="the --out of `sky-filter-train run --loso` (its sample store)")
    args = ap.parse_args()
    store = samples.load_store(args.store)
    points = store_points(args.store)
    held = {h.source: h for h in loso.load(args.store / LOSO_FILE)}
    all_items = datasets.open_any(args.data).items
    items = {i.image_id: i for i in all_items}
    params = dict(model.load(DEFAULT_MODEL_PATH).mask_metadata["hyperparameters"])
    frames = mask.extract(all_items, progress=False)
    names = list(FUSIONS)
    lines = [f"The keypoint model's left-out P beside the cell map's, each source left out "
             f"({len(all_items)} images; mask forest {params}; store {args.store}).", "",
             "ROC AUC:", "",
             "| left-out source | keypoints | sky share | " + " | ".join(names) + " |",
             "|---" * (3 + len(names)) + "|"]
    oracle = ["", "At each source's own 95%-kept threshold (an oracle): threshold: non-sky "
              "kept / sky removed (the score's own scale):", "",
              "| left-out source | " + " | ".join(names) + " |", "|---" * (1 + len(names)) + "|"]
    for source in sorted(held):
        h = held[source]
        others = [f for f in frames if f.item.source != source]
        x, y, g = mask.training_rows(others, 6000, 0)
        fold, _ = mask.fit(x, y, g, 0, 0, 1, params)
        cell = cell_p_at_rows(store, points, h.rows, to_ensemble(fold), items)
        labels = store.label[h.rows]
        scores = {n: f(h.probability, cell) for n, f in FUSIONS.items()}
        lines.append(f"| {source} | {len(labels)} | {labels.mean():.3f} | "
                     + " | ".join(f"{roc_auc_score(labels, s):.3f}" for s in scores.values())
                     + " |")
        oracle.append(f"| {source} | " + " | ".join(
            oracle_95(labels, (s - s.min()) / max(float(s.max() - s.min()), 1e-9))
            for s in scores.values()) + " |")
        print(lines[-1], file=sys.stderr)
    print("\n".join(lines + oracle))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
