"""The rows-band study of the masked image (research/masked_band): its band of rows is the
whole integer-scale resize's, byte for byte, so its timings compare like with like, and its
masked image keeps every pixel of the rows without a masked one."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from research.masked_band import study

pytestmark = pytest.mark.study  # a study's code (research/), not the product


def test_a_band_of_rows_is_the_whole_integer_scale_resize():
    rng = np.random.default_rng(5)
    for _ in range(60):
        height, width = int(rng.integers(20, 1000)), int(rng.integers(20, 300))
        for scale in (4, 8):
            small = rng.integers(0, 255, (max(height // scale, 1), max(width // scale, 1), 3),
                                 np.uint8)
            rows, cols = -(-height // scale), -(-width // scale)
            padded = cv2.copyMakeBorder(small, 0, rows - small.shape[0], 0,
                                        cols - small.shape[1], cv2.BORDER_REPLICATE)
            whole = cv2.resize(padded, (cols * scale, rows * scale),
                               interpolation=cv2.INTER_LINEAR)[:height, :width]
            y0 = int(rng.integers(0, height))
            y1 = int(rng.integers(y0 + 1, height + 1))
            band = study._band_rows(small, scale, height, width, y0, y1)
            assert np.array_equal(band, whole[y0:y1]), (height, width, scale, y0, y1)


def test_the_band_variant_keeps_the_rows_without_a_masked_pixel(sky_filter, fisheye_frames):
    image = cv2.resize(fisheye_frames[0][0], study.SIZE, interpolation=cv2.INTER_AREA)
    result = sky_filter.process(image, with_mask=True, with_keypoints=False)
    assert result.usable is not None and result.quarter is not None
    usable = result.usable.copy()
    usable[:400] = 255  # a sky band below the top rows
    usable[400:500] = 0
    usable[500:] = 255
    out = study.apply_band(image, usable, result.quarter)
    assert np.array_equal(out[:400], image[:400]) and np.array_equal(out[500:], image[500:])
    assert not np.array_equal(out[400:500], image[400:500])
