#!/usr/bin/env bash
# The whole test suite on a fresh machine: set-up (idempotent), ruff, mypy, then pytest.
# Tests that need ../shared/data skip with a reason when it is absent.
#   scripts/test.sh [pytest args]          everything (the README's command; .ci/run calls it)
#   scripts/test.sh --fast [pytest args]   units and the pipeline: no DDS, no slow run, no study
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
cd "$root"
select=()
if [ "${1:-}" = "--fast" ]; then
  shift
  select=(-m "not slow and not dds and not study")
fi
.venv/bin/ruff check sky_filter_ros training test benchmarks launch scripts research
.venv/bin/mypy
.venv/bin/python -m pytest test ${select[@]+"${select[@]}"} "$@"
