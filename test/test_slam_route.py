"""The SLAM route, end to end: the node's masked image of real car frames into a real
ORB-SLAM3 (the optional ``pyorbslam3``, which .ci/run installs), which must initialise and
track. Not a figure (those come from ``scripts/slam_eval.sh``): a check that the route works.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest
from helpers import ROOT, SHARED_DATA

KITTI = SHARED_DATA.parent / "sequences" / "kitti_residential_grey"

pytestmark = pytest.mark.slow
#: here ORB-SLAM3 tracked 58 of the 60 masked frames in every run, ATE 0.13 m over 25 m: a
#: broken route (a black or all-masked image, a lost stamp) tracks far less
TRACKS = 0.8


def _needs_orb_slam3() -> None:
    if importlib.util.find_spec("pyorbslam3") is None:
        if os.environ.get("CI"):
            pytest.fail("pyorbslam3 is not installed: .ci/run installs "
                        "benchmarks/requirements-slam.txt")
        pytest.skip("pyorbslam3 is not installed (pip install -r benchmarks/requirements-slam.txt)")


def test_orb_slam3_initialises_and_tracks_on_the_masked_frames(tmp_path):
    _needs_orb_slam3()
    if not (KITTI / "images").is_dir():
        pytest.skip(f"the KITTI drive is not at {KITTI} (CI has ../shared)")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from slam import conditions, report, vocabulary
    from slam.sequence import Sequence

    seq = Sequence.open(KITTI, 0, 60)
    # a vocabulary of the drive's own first frames: seconds to build, and a quantiser only
    vocab = vocabulary.ensure(tmp_path / "vocabulary.txt", seq.images[:60])
    masked = conditions.prepare_masked(seq, tmp_path)
    assert 0.02 < masked.summary()["masked_share_median"] < 0.6  # a mask, not all or nothing
    stamps = tmp_path / "stamps.txt"
    stamps.write_text("\n".join(f"{t:.6f}" for t in seq.stamps))
    settings = seq.orb_slam3_settings(tmp_path / "orb_slam3.yaml")
    runs = []
    for attempt in range(3):  # ORB-SLAM3 is not deterministic: one good run of three
        out = tmp_path / f"run{attempt}.json"
        done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "slam" / "one_run.py"),
                               str(masked.frames), str(stamps), str(vocab), str(settings),
                               str(out)], capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        runs.append(report.run_metrics(json.loads(out.read_text()), seq.groundtruth))
        assert runs[-1]["initialised_at_frame"] is not None and \
            runs[-1]["initialised_at_frame"] < 10, runs
        if runs[-1]["tracked_share"] >= TRACKS:
            break
    best = max(runs, key=lambda r: r["tracked_share"])
    assert best["tracked_share"] >= TRACKS, runs
    assert best["ate_rmse_m"] is not None and best["ate_rmse_m"] < 1.0, runs


def test_slam_eval_writes_its_summary_table_and_figures(tmp_path):
    """The benchmark's command on a short stretch: every output the docs cite, in the layout
    that ``summary.json`` promises (a run list and medians per condition)."""
    _needs_orb_slam3()
    if not (KITTI / "images").is_dir():
        pytest.skip(f"the KITTI drive is not at {KITTI} (CI has ../shared)")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from slam import vocabulary
    from slam.sequence import Sequence

    vocab = vocabulary.ensure(tmp_path / "vocabulary.txt",
                              Sequence.open(KITTI, 0, 40).images)
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "slam_eval.py"), str(KITTI),
                          "--runs", "1", "--count", "40", "--out", str(out), "--vocabulary",
                          str(vocab)], capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["conditions"]) == {"raw", "masked", "static"}
    for name, c in summary["conditions"].items():
        assert len(c["runs"]) == 1 and 0 <= c["tracked_share_median"] <= 1, name
        assert "ate_rmse_m_median" in c
    assert summary["conditions"]["static"]["masked_share_median"] == pytest.approx(
        summary["conditions"]["masked"]["masked_share_median"], abs=0.01)
    for name in ("summary.md", "trajectories.png", "masks.png"):
        assert (out / name).stat().st_size > 0, name
