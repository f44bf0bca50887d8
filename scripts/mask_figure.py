"""The README's mask figure from the demo's output: the live node's ~/mask and ~/image_masked
for one sample frame, beside its ~/debug_image.

    scripts/demo.sh && .venv/bin/python scripts/mask_figure.py [out/demo] [frame]
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    demo = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "out" / "demo"
    frame = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    panels = []
    for name in ("overlay", "mask", "masked"):
        image = cv2.imread(str(demo / f"{name}_{frame:02d}.png"), cv2.IMREAD_COLOR)
        if image is None:
            print(f"no {name}_{frame:02d}.png in {demo}: run scripts/demo.sh first")
            return 1
        scale = 420 / image.shape[0]
        panels.append(cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    out = ROOT / "docs" / "images" / "mask_example.jpg"
    cv2.imwrite(str(out), np.hstack(panels), [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
