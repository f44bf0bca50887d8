#!/usr/bin/env bash
# Creates or updates .venv/ with everything pinned and installs sky_filter_ros and its training
# package into it. Idempotent: does nothing when requirements and package files are unchanged.
# Usage: scripts/setup.sh            (PYTHON=python3.12 scripts/setup.sh to choose the interpreter)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
venv="$root/.venv"
python="${PYTHON:-python3}"
if ! command -v "$python" >/dev/null 2>&1; then
  echo "setup.sh: $python not found; install Python 3.11 or 3.12 (apt-get install python3 python3-venv)" >&2
  exit 1
fi
stamp_value="$( (cat requirements.txt setup.py setup.cfg package.xml training/pyproject.toml scripts/setup.sh sky_filter_ros/filter/*.c; "$python" --version) | sha256sum | cut -d' ' -f1)"
if [ -x "$venv/bin/python" ] && [ "$(cat "$venv/.setup-stamp" 2>/dev/null)" = "$stamp_value" ]; then
  exit 0
fi
if [ -x "$venv/bin/python" ] && [ "$("$venv/bin/python" --version)" != "$("$python" --version)" ]; then
  echo "setup.sh: $venv has $("$venv/bin/python" --version), $python is $("$python" --version): recreating it" >&2
  rm -rf "$venv"
fi
if [ ! -x "$venv/bin/python" ]; then
  echo "setup.sh: creating $venv with $("$python" --version)" >&2
  "$python" -m venv "$venv" || {
    echo "setup.sh: 'python -m venv' failed; on Debian/Ubuntu: apt-get install python3-venv" >&2
    exit 1
  }
fi
pip_quiet() {  # pip with the index-mirror noise filtered out, keeping pip's exit code
  "$venv/bin/python" -m pip --disable-pip-version-check "$@" 2>&1 | { grep -v "^WARNING: Location" || true; } >&2
  return "${PIPESTATUS[0]}"
}
echo "setup.sh: installing pinned requirements (the first run takes a minute or two)" >&2
pip_quiet install --quiet -r requirements.txt
pip_quiet install --quiet --no-deps --no-build-isolation -e . -e training
# setup.cfg puts the package's executables where `ros2 run` looks (lib/sky_filter_ros, as colcon
# needs); in the venv they belong on bin/ as well
for exe in "$venv"/lib/sky_filter_ros/*; do
  [ -e "$exe" ] && ln -sf "$exe" "$venv/bin/$(basename "$exe")"
done
for exe in sky_filter_node sky-filter sky-filter-train; do
  [ -x "$venv/bin/$exe" ] || { echo "setup.sh: $exe was not installed" >&2; exit 1; }
done
"$venv/bin/python" -c "import rclpy, sensor_msgs.msg, diagnostic_msgs.msg, cv2, sklearn, rosbags, sky_filter_ros.filter.pipeline, sky_filter_training.cli" \
  || { echo "setup.sh: the environment does not import; see the messages above" >&2; exit 1; }
echo "$stamp_value" > "$venv/.setup-stamp"
echo "setup.sh: ready ($venv)" >&2
