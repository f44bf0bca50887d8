"""How often the auto field of view goes wrong when one frame decides it, and when the vote over
``fov_consensus.VOTES`` frames does, on the real frames of shared/data.

    .venv/bin/python benchmarks/fov_consistency.py [../shared/data] \
        [--out docs/benchmarks/fov_consistency.txt]

A node decides its camera's field of view from the frames it sees first. Here every run of
``VOTES`` consecutive frames of one sequence (one camera, one place; frames in name order)
stands for the start of a run: "first frame" is the detection on its first frame alone, "vote"
the consensus over all of them (:func:`~sky_filter_ros.filter.fov_consensus.consensus`, the node's
code). The data's frames lie further apart than ``VOTE_EVERY`` frames of a live stream (about a
second for CamVid), so these are the figures for frames that differ as much as that.

What counts as wrong: on the car camera (CamVid, no lens circle) any circle; on the upward
fisheye and the all-sky imager, which are fixed cameras with one lens each, a circle more than
4 or 10 px (centre or radius) from the median of all detections of that source, or none.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros.filter.fov import FieldOfView, detect_fov
from sky_filter_ros.filter.fov_consensus import VOTES, consensus
from sky_filter_training.evaluation.datasets import manifest

LENS_SOURCES = ("fisheye_gnss_sky", "wsiseg_allsky")
NO_LENS_SOURCES = ("camvid",)


def _error(fov: FieldOfView, reference: np.ndarray) -> float:
    if len(fov.circles) != 1:
        return np.inf
    c = fov.circles[0]
    return float(np.abs(np.array([c.center_x, c.center_y, c.radius]) - reference).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", nargs="?", default="../shared/data")
    parser.add_argument("--out", help="also write the table here")
    args = parser.parse_args()
    items = manifest(Path(args.data) / "manifest.tsv").items
    sequences: dict[tuple[str, str], list[tuple[str, FieldOfView]]] = defaultdict(list)
    for item in sorted(items, key=lambda i: i.image_id):
        if item.source in LENS_SOURCES + NO_LENS_SOURCES:
            image = cv2.imread(str(item.image_path), cv2.IMREAD_COLOR)
            sequences[(item.source, item.group)].append((item.image_id, detect_fov(image)))
    lines = [f"auto field of view: one frame against the vote over {VOTES} consecutive frames "
             f"of a sequence ({args.data})", "",
             "| source | frames | runs of frames | wrong, first frame | wrong, vote |",
             "|---|---|---|---|---|"]
    for source in LENS_SOURCES + NO_LENS_SOURCES:
        seqs = [v for (s, _), v in sorted(sequences.items()) if s == source]
        frames = sum(len(v) for v in seqs)
        starts = [(v[i][1], consensus([f for _, f in v[i:i + VOTES]]))
                  for v in seqs for i in range(len(v) - VOTES + 1)]
        if source in NO_LENS_SOURCES:
            first = sum(bool(a.circles) for a, _ in starts)
            vote = sum(bool(b.circles) for _, b in starts)
            lines.append(f"| {source} | {frames} | {len(starts)} | {first} with a circle | "
                         f"{vote} with a circle |")
            continue
        circles = np.array([[c.center_x, c.center_y, c.radius] for v in seqs for _, f in v
                            for c in f.circles[:1]])
        reference = np.median(circles, axis=0)
        for px in (4, 10):
            first = sum(_error(a, reference) > px for a, _ in starts)
            vote = sum(_error(b, reference) > px for _, b in starts)
            lines.append(f"| {source} (median circle {reference[0]:.1f}, {reference[1]:.1f} r "
                         f"{reference[2]:.1f}) | {frames} | {len(starts)} | {first} off by > "
                         f"{px} px | {vote} off by > {px} px |")
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
