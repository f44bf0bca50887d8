#!/usr/bin/env bash
# The whole test suite on a fresh machine: set-up (idempotent), ruff, then pytest.
# Tests that need ../shared/data skip with a reason when it is absent.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
cd "$root"
.venv/bin/ruff check sky_filter_ros training test benchmarks launch scripts
.venv/bin/python -m pytest test "$@"
