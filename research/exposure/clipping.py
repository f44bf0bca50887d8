"""Which regions each camera clips: the share of sky and non-sky pixels at 250 or more (grey).

    python research/exposure/clipping.py ../shared/data ../shared/sequences/kitti_residential_grey

Why: a flat clipped region has the same cell features wherever it is, so a mask forest learns
from its training cameras which side of the label clipped regions fall on. The KITTI drive has
no sky masks; two boxes of its first frame stand for a sunlit facade and the sky strip.
The upward fisheye's frames are white (255) outside the lens circle, labelled non-sky: most of
its clipped non-sky pixels are there.
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

CLIPPED = 250
#: (x0, y0, x1, y1) on frame 0000000000 of the KITTI drive (1392x512): the white house front
#: left of the street, and the sky above the roofs at the top right
KITTI_BOXES = {"sunlit facade": (500, 60, 900, 250), "sky strip": (1250, 0, 1390, 30)}


def labelled(data: Path) -> str:
    rows = list(csv.DictReader((data / "manifest.tsv").open(), delimiter="\t"))
    counts: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(4))
    for r in rows:
        grey = cv2.imread(str(data / r["image"]), cv2.IMREAD_GRAYSCALE)
        sky = cv2.imread(str(data / r["sky_mask"]), cv2.IMREAD_GRAYSCALE) > 127
        clipped = grey >= CLIPPED
        counts[r["source"]] += [(clipped & sky).sum(), sky.sum(), (clipped & ~sky).sum(),
                                (~sky).sum()]
    lines = ["| source | sky pixels clipped | non-sky pixels clipped "
             "| clipped pixels that are sky |",
             "|---|---|---|---|"]
    for source, (cs, s, cn, n) in sorted(counts.items()):
        share = f"{cs / (cs + cn):.3f}" if cs + cn else "none clipped"
        lines.append(f"| {source} | {cs / max(s, 1):.3f} | {cn / max(n, 1):.4f} | {share} |")
    return "\n".join(lines)


def kitti(sequence: Path) -> str:
    grey = cv2.imread(str(sequence / "images" / "0000000000.jpg"), cv2.IMREAD_GRAYSCALE)
    lines = ["| KITTI frame 0, box (x0, y0, x1, y1) | median grey | pixels clipped |",
             "|---|---|---|"]
    for name, (x0, y0, x1, y1) in KITTI_BOXES.items():
        box = grey[y0:y1, x0:x1]
        lines.append(f"| {name} {x0, y0, x1, y1} | {np.median(box):.0f} | "
                     f"{(box >= CLIPPED).mean():.3f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    data, sequence = Path(sys.argv[1]), Path(sys.argv[2])
    print(f"Grey pixels at {CLIPPED} or more (the colour frames greyed as the mono model sees "
          "them):\n")
    print(labelled(data))
    print("\n(fisheye_gnss_sky: white outside the lens circle, labelled non-sky)")
    print()
    print(kitti(sequence))
