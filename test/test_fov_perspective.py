"""A perspective camera has no lens circle: its field of view is the whole frame.

The bug: on the real KITTI car frames of ../shared/sequences (1392x512, grey), ``fov.mode: auto``
took the first frame's dark and flat corners for a lens border; the vote kept that circle for
240 of the 249 frames, and the keypoints and mask outside it were thrown away.
"""

from __future__ import annotations

import cv2
import pytest
from helpers import SHARED_DATA, load_sample, sample_rows

from sky_filter_ros.filter.fov import detect_fov
from sky_filter_ros.filter.pipeline import MONO_MODEL_PATH, SkyFilter

KITTI = SHARED_DATA.parent / "sequences" / "kitti_residential_grey"


def test_every_frame_of_the_kitti_drive_is_the_whole_frame():
    frames = sorted((KITTI / "images").glob("*.jpg"))
    if not frames:
        pytest.skip(f"the KITTI drive is not at {KITTI} (CI has ../shared)")
    sky_filter = SkyFilter.load(MONO_MODEL_PATH, n_features=300)  # as the node's auto model
    kinds = set()
    for path in frames:  # in order, as a node sees them: the vote over frames included
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        result = sky_filter.process(image)
        kinds.add(result.fov.describe())
        assert detect_fov(image).kind == "whole frame", path.name
    assert kinds == {"whole frame 1392x512"}


def test_the_committed_fisheye_and_car_frames_keep_their_fields_of_view():
    """The lens circle of an upward fisheye and an all-sky imager is still found; the CamVid
    car frames are whole frames."""
    for row in sample_rows():
        image = load_sample(row)[0]
        kind = detect_fov(image).kind
        expected = "whole frame" if row["source"] == "camvid" else "circle"
        assert kind == expected, (row["stem"], kind)
