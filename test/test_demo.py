"""The README's main job, ``sky-filter demo``, from the source tree: the numbers it prints are
the live node's, for the frame they name."""

from __future__ import annotations

import re
import subprocess
from collections import defaultdict

import pytest
from helpers import console_script

from sky_filter_ros.filter.pipeline import SkyFilter
from sky_filter_ros.ros import sample_bag


def _counts(first, image) -> tuple[int, int]:
    """Kept and removed on ``image`` by a node whose FoV for this size came from ``first``."""
    sky_filter = SkyFilter.load()  # the node's defaults
    sky_filter.process(first)
    result = sky_filter.process(image)
    return int((~result.is_sky).sum()), int(result.is_sky.sum())


@pytest.mark.dds
def test_demo_prints_each_frames_counts_under_its_own_number(tmp_path):
    # 8 Hz can be faster than the node finishes a frame with every output on a busy machine:
    # superseded frames must come back, by the demo's replays, under their own numbers
    # (numbering by arrival once printed another frame's counts)
    demo = subprocess.run([console_script("sky-filter"), "demo", "--out", str(tmp_path),
                           "--rate", "8"], capture_output=True, text=True, timeout=240)
    assert demo.returncode == 0, demo.stdout + demo.stderr
    printed = {int(i): (int(k), int(r)) for i, k, r in
               re.findall(r"^frame (\d+): kept (\d+), removed (\d+)", demo.stdout, re.M)}
    images = [im for _, im, _ in sample_bag.sample_images()]
    assert sorted(printed) == list(range(len(images)))
    cameras = defaultdict(list)
    for i, image in enumerate(images):
        cameras[image.shape].append(i)
    assert len(cameras) == 2  # upward fisheye and all-sky frames
    # auto FoV is detected on the first frame of each size the node processed, which need not
    # be the bag's first when a frame was superseded: some one frame of each camera decided
    for frames in cameras.values():
        candidates = [[_counts(images[j], images[i]) for i in frames] for j in frames]
        assert [printed[i] for i in frames] in candidates, (printed, candidates)
    # the frames tell apart (at the no-harm threshold two of the fisheye frames may keep and
    # remove the same counts; a swap of those two would not matter)
    assert len(set(printed.values())) >= len(images) - 1
    assert "field of view of 926x926 frames: circle: " in demo.stdout
    for i in printed:
        for name in ("overlay", "mask", "masked"):
            assert (tmp_path / f"{name}_{i:02d}.png").is_file()
