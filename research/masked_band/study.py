"""The masked image's full-size passes over the masked rows only: what it would save.

    python research/masked_band/study.py ../shared/data [--frames 4] [--repeats 8]

Why: of the masked image's cost (``sky_filter_ros/filter/masked_image.py``: 3.5-3.7 ms a
1280x966 frame on one thread), about 1.5 ms are passes over the whole frame: the fill resized
from 1/8 resolution, the ramp's weights from quarter size, the blend. Pixels of rows without
a masked pixel keep the input's own, so those passes could cover only the band of rows that
holds the masked ones: on a forward camera the sky is a band at the top of the frame.

The variant here resizes to an integer scale (the small fill padded to ceil(height / 8) rows,
resized x8, then cut), so that a band's rows are those of the whole resize; the shipped fill
resizes 1/8 of 966 rows to 966 rows directly (a scale of 8.05), which no band reproduces byte
for byte (OpenCV's coordinates then round differently), so shipping it would change the fill
slightly. Printed per source (each frame resized to 1280x966, with the source's own field of
view): the shipped ``apply`` and the band variant, median ms per frame on one thread, the
largest difference of a pixel between them and the share of the frame's rows the band holds.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros import process_memory
from sky_filter_ros.filter import masked_image
from sky_filter_ros.filter.pipeline import SkyFilter

SIZE = (1280, 966)
SOURCES = ("fisheye_gnss_sky", "wsiseg_allsky", "camvid", "sea_sky", "ade20k")


def _band_rows(small: np.ndarray, scale: int, height: int, width: int, y0: int,
               y1: int) -> np.ndarray:
    """Rows ``y0:y1`` of ``small`` padded to whole blocks and resized ``scale`` times, cut to
    ``width``: one block row of margin on each side, so the band's rows are the whole's."""
    rows, cols = -(-height // scale), -(-width // scale)
    small = cv2.copyMakeBorder(small, 0, rows - small.shape[0], 0, cols - small.shape[1],
                               cv2.BORDER_REPLICATE)
    s0, s1 = max(y0 // scale - 1, 0), min(-(-y1 // scale) + 1, rows)
    part = cv2.resize(small[s0:s1], (cols * scale, (s1 - s0) * scale),
                      interpolation=cv2.INTER_LINEAR)
    return part[y0 - s0 * scale:y1 - s0 * scale, :width]


def apply_band(image: np.ndarray, usable: np.ndarray, quarter: np.ndarray) -> np.ndarray:
    """The masked image with its full-size passes over the rows holding masked pixels."""
    height, width = usable.shape
    masked8 = cv2.compare(usable, 0, cv2.CMP_EQ)
    _, y0, _, rows = cv2.boundingRect(masked8)
    if rows == 0:
        return image.copy()
    y1 = y0 + rows
    full_q = masked_image._fully_masked_quarter(masked8)
    fill = _band_rows(masked_image.small_fill(full_q, quarter), 8, height, width, y0, y1)
    depth_q = np.minimum(cv2.distanceTransform(full_q, cv2.DIST_L2, 3), 256.0) * 4.0 + 2.0
    alpha = masked_image._ALPHA
    weight_q = alpha[np.minimum(depth_q, len(alpha) - 1).astype(np.intp)]
    weight = cv2.bitwise_and(_band_rows(weight_q, 4, height, width, y0, y1), masked8[y0:y1])
    out = image.copy()
    out[y0:y1] = masked_image.blend_u8(image[y0:y1], np.ascontiguousarray(fill),
                                       np.ascontiguousarray(weight))
    return out


def _frames(folder: Path, count: int) -> list[np.ndarray]:
    paths = sorted(p for p in folder.glob("*") if p.suffix.lower() in (".jpg", ".png"))
    paths = paths[:: max(1, len(paths) // count)][:count]
    return [cv2.resize(cv2.imread(str(p)), SIZE, interpolation=cv2.INTER_AREA) for p in paths]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", type=Path)
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=8)
    args = parser.parse_args()
    process_memory.reuse_frame_buffers()  # as the node's worker runs
    cv2.setNumThreads(1)
    print("| source | shipped apply, ms | rows-band variant, ms | largest pixel difference | "
          "band's share of the rows, per frame |")
    print("|---|---|---|---|---|")
    for source in SOURCES:
        f = SkyFilter.load()  # each source its own field of view
        shipped, band, diff, shares = [], [], 0, []
        for image in _frames(args.data / source / "images", args.frames):
            while f.fov_settling():
                f.field_of_view(image)
            r = f.process(image, with_mask=True, with_keypoints=False)
            assert r.usable is not None and r.quarter is not None
            a = masked_image.apply(image, r.usable, r.quarter)
            b = apply_band(image, r.usable, r.quarter)
            diff = max(diff, int(np.abs(a.astype(np.int16) - b).max()))
            _, _, _, rows = cv2.boundingRect(cv2.compare(r.usable, 0, cv2.CMP_EQ))
            shares.append(f"{rows / image.shape[0]:.2f}")
            for _ in range(args.repeats):  # interleaved
                t = time.perf_counter()
                masked_image.apply(image, r.usable, r.quarter)
                shipped.append(time.perf_counter() - t)
                t = time.perf_counter()
                apply_band(image, r.usable, r.quarter)
                band.append(time.perf_counter() - t)
        print(f"| {source} | {np.median(shipped) * 1e3:.2f} | {np.median(band) * 1e3:.2f} | "
              f"{diff} | {', '.join(shares)} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
