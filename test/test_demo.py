"""The README's main job, ``sky-filter demo``, from the source tree: the numbers it prints are
the live node's, for the frame they name."""

from __future__ import annotations

import re
import subprocess

from helpers import console_script

from sky_filter_ros.pipeline import SkyFilter
from sky_filter_ros.ros import sample_bag


def test_demo_prints_each_frames_counts_under_its_own_number(tmp_path):
    # 8 Hz is faster than the node finishes a frame with every output on a busy machine, so
    # some frames are superseded and the demo's replays must bring them back under their own
    # numbers (numbering by arrival once printed another frame's counts)
    demo = subprocess.run([console_script("sky-filter"), "demo", "--out", str(tmp_path),
                           "--rate", "8"], capture_output=True, text=True, timeout=240)
    assert demo.returncode == 0, demo.stdout + demo.stderr
    printed = {int(i): (int(k), int(r)) for i, k, r in
               re.findall(r"^frame (\d+): kept (\d+), removed (\d+)", demo.stdout, re.M)}
    reference = SkyFilter.load()  # the node's defaults; frames in bag order (its FoV cache too)
    expected = {}
    for i, (_, image, _) in enumerate(sample_bag.sample_images()):
        result = reference.process(image)
        expected[i] = (int((~result.is_sky).sum()), int(result.is_sky.sum()))
    assert printed == expected
    assert len({k for k, _ in expected.values()}) == len(expected)  # the frames tell apart
    for i in expected:
        for name in ("overlay", "mask", "masked"):
            assert (tmp_path / f"{name}_{i:02d}.png").is_file()
