"""How large the mask's enclosed sky regions are: the size cap of the edge rule.

    python research/enclosed_sky/sizes.py ../shared/sequences/kitti_residential_grey \
        ../shared/data/wsiseg_allsky

Why: at ``camera.orientation: unknown`` a frame without a lens circle keeps only the sky
regions of its mask that reach an edge of the frame or cover ``ENCLOSED_SKY_MIN_SHARE`` of
it (``sky_filter_ros/filter/dense_mask.py``). The cap must lie between the enclosed regions
that are not sky (KITTI's sunlit walls, which the grey model's cell forest calls sky) and an
enclosed sky (an all-sky imager whose lens circle is not found: its frames stretched to
1280x966, as ``benchmarks/bench_masks.py`` feeds them, turn the circle into an ellipse).
For every frame, the cleaned sky regions of the cell map at the model's mask threshold that
reach no edge of the frame, each as a share of the frame's cells.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros.filter import dense_mask
from sky_filter_ros.filter.pipeline import SkyFilter


def enclosed_shares(f: SkyFilter, bgr: np.ndarray) -> list[float]:
    """The share of the frame's cells of each cleaned sky region that reaches no edge."""
    fov = f.field_of_view(bgr)
    h, w = bgr.shape[:2]
    inside = dense_mask.cells_inside(dense_mask.fov_mask(fov, h, w))
    cell_p = dense_mask.sky_probability(dense_mask.check_mask_model(f.model), bgr, inside)
    decisions = dense_mask.cell_decisions(cell_p, f.settings.mask)  # cleaned, no reach rule
    sky = (decisions.p >= f.settings.mask.threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(sky, connectivity=8)
    touching = set(dense_mask.edge_labels(labels).tolist())
    return [stats[i, cv2.CC_STAT_AREA] / sky.size for i in range(1, n) if i not in touching]


def main() -> int:
    kitti, allsky = Path(sys.argv[1]), Path(sys.argv[2])
    cases = {
        "KITTI drive, grey model, frames as recorded":
            (SkyFilter.load("sky_filter_ros/models/sky_filter_mono.joblib"),
             [cv2.imread(str(p)) for p in sorted((kitti / "images").glob("*"))]),
        "all-sky imager, colour model, frames stretched to 1280x966":
            (SkyFilter.load(),
             [cv2.resize(cv2.imread(str(p)), (1280, 966))
              for p in sorted((allsky / "images").glob("*"))[::15]]),
    }
    print("| case | frames | enclosed sky regions | their share of the frame: median / "
          "90th percentile / largest | frames whose circle was found |")
    print("|---|---|---|---|---|")
    for name, (f, frames) in cases.items():
        shares = [s for bgr in frames for s in enclosed_shares(f, bgr)]
        circles = sum(f.field_of_view(bgr).is_circle for bgr in frames)
        figure = (f"{np.median(shares):.3f} / {np.percentile(shares, 90):.3f} / "
                  f"{max(shares):.3f}") if shares else "none"
        print(f"| {name} | {len(frames)} | {len(shares)} | {figure} | {circles} |")
    print(f"\nThe cap shipped: {dense_mask.ENCLOSED_SKY_MIN_SHARE:.2f} of the frame's cells.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
