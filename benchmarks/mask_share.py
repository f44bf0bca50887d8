"""How much of each frame of a sequence the node's ``~/mask`` takes, at given parameters.

The cheap companion of the SLAM judge (``slam_eval.py``): no SLAM, only the pipeline as the
node runs it on every frame in order, so a change to the mask can be read in a minute before
the judge spends half an hour on it. On the KITTI drive of ``shared/sequences`` the true sky is
a strip of about 5-10% of the frame at the top.

    python benchmarks/mask_share.py SEQUENCE_DIR [--set NAME=VALUE ...] [--figure PATH]
        [--gravity-from-oxts]

``--gravity-from-oxts`` (with ``--set camera.orientation=gravity``): each frame's up from the
KITTI GPS/INS roll and pitch nearest in time (``oxts/``) and the cam0 <- IMU rotation of
``calib.yaml``, with the lens of ``calib.yaml``, as the node has them from an IMU and
camera_info beside the camera.

Prints the median, 90th percentile and largest masked share over the frames, and with
``--figure`` writes three frames beside what the mask took (orange).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from slam import conditions  # noqa: E402
from slam.sequence import Sequence  # noqa: E402


def parse_values(pairs: list[str]) -> dict[str, object]:
    """``NAME=VALUE`` pairs as node parameter values (numbers and booleans parsed)."""
    values: dict[str, object] = {}
    for pair in pairs:
        name, _, text = pair.partition("=")
        values[name] = yaml.safe_load(text)  # 0.7 -> float, 8 -> int, forward -> str
    return values


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequence", type=Path)
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a node parameter (repeatable), e.g. camera.orientation=forward")
    parser.add_argument("--figure", type=Path, help="write three frames and their masks here")
    parser.add_argument("--json", type=Path, help="write the shares here")
    parser.add_argument("--gravity-from-oxts", action="store_true",
                        help="each frame's up from the sequence's oxts/ and calib.yaml")
    args = parser.parse_args(argv)
    seq = Sequence.open(args.sequence)
    values = parse_values(args.set)
    with tempfile.TemporaryDirectory() as tmp:
        masks = Path(tmp) / "masks"
        gravity = seq.gravity_from_oxts() if args.gravity_from_oxts else None
        prepared = conditions.prepare_masked(seq, Path(tmp), values=values, keep_masks=masks,
                                             gravity=gravity)
        if args.figure:
            n = len(seq.images)
            conditions.figure(seq, masks, args.figure, [0, n // 2, n - 1])
    shares = np.array(prepared.masked_share)
    summary = {"frames": len(shares), "settings": prepared.settings,
               "masked_share_median": float(np.median(shares)),
               "masked_share_p90": float(np.percentile(shares, 90)),
               "masked_share_max": float(shares.max())}
    print(f"{args.sequence.name} {values or 'defaults'}: masked share median "
          f"{summary['masked_share_median']:.3f}, p90 {summary['masked_share_p90']:.3f}, "
          f"max {summary['masked_share_max']:.3f} over {len(shares)} frames")
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
