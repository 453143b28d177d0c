# Sourced by demo.sh and test.sh: create .venv if missing, install what is missing, export
# the ROS environment. Idempotent: a stamp of requirements.txt, setup.py and the package's
# files skips pip when nothing changed.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV"
  "$PY" -m venv "$VENV"
fi
STAMP="$VENV/.dcgrasp_stamp"
# The stamp covers the package's files too: the install is a copy, and a stale copy would run
# old code after an update (git pull) of the checkout.
WANT="$(cd "$ROOT" && { cat requirements.txt setup.py; find dcgrasp_ros config msg_schemas resource \
  package.xml setup.cfg -type f ! -name '*.pyc' ! -path '*/__pycache__/*' -print0 | sort -z \
  | xargs -0 sha256sum; } | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ] || ! "$VENV/bin/python" -c 'import dcgrasp_ros' 2>/dev/null; then
  echo "[setup] installing requirements into $VENV (first run takes a few minutes)"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check -r "$ROOT/requirements.txt"
  # Non-editable install so data_files (lib/dcgrasp_ros/grasp_node, share/) exist as with
  # `ros2 run`; the tests import the installed copy's files through the ament index.
  rm -rf "$ROOT/build"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation --force-reinstall "$ROOT"
  echo "$WANT" > "$STAMP"
fi
# The typed interfaces (dcgrasp_interfaces: GenerateGrasps action, Grasp message), built with
# cmake into the venv; skipped in about a second when nothing changed.
bash "$ROOT/scripts/build_interfaces.sh"
# Optional physics for the simulation-displacement metric; skipped silently when unavailable.
if [ "${DCGRASP_WITH_PYBULLET:-0}" = "1" ] && ! "$VENV/bin/python" -c 'import pybullet' 2>/dev/null; then
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check pybullet || echo "[setup] pybullet unavailable; simulation metric will be skipped"
fi
export PATH="$VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export PYTHONUNBUFFERED=1
