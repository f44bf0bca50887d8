#!/usr/bin/env bash
# The main job on a fresh machine: set-up (idempotent), then the live node over DDS on the
# committed fisheye frames, printing per-frame kept / removed counts and writing overlay PNGs.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
cd "$root"
exec .venv/bin/sky-filter demo --out "${1:-out/demo}"
