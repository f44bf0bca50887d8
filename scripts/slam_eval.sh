#!/usr/bin/env bash
# The SLAM judge: ORB-SLAM3 (monocular, CPU) on a real sequence, raw frames against the node's
# masked image, a fixed band and (with --sweep) the settings a user tunes; many interleaved runs.
#   scripts/slam_eval.sh SEQUENCE_DIR [--runs N] [--out DIR] [--vocabulary PATH] [--sweep] [--live]
# SEQUENCE_DIR in the layout of ../shared/sequences (images/, timestamps.txt, calib.yaml,
# groundtruth_tum.txt). Sets up .venv/ and the optional pyorbslam3 (GPL-3.0, never a
# dependency of the package); builds the ORB vocabulary from ../shared/data once (cached in
# work/slam/) unless --vocabulary names one. Output: OUT/summary.json, summary.md,
# trajectories.png, masks.png (default OUT: work/slam_eval/<sequence>).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
if ! "$root/.venv/bin/python" -c "import pyorbslam3" 2>/dev/null; then
  echo "slam_eval.sh: installing the optional ORB-SLAM3 bindings (benchmarks/requirements-slam.txt)" >&2
  "$root/.venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    -r "$root/benchmarks/requirements-slam.txt"
fi
if [ $# -lt 1 ]; then
  echo "usage: scripts/slam_eval.sh SEQUENCE_DIR [--runs N] [--out DIR] [--vocabulary PATH] [--sweep] [--live]" >&2
  exit 2
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec "$root/.venv/bin/python" "$root/benchmarks/slam_eval.py" "$@"
