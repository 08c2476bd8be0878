#!/usr/bin/env bash
# The main job: set up (if needed), start the SITL stack (plant + autopilot), fly the paper's
# helix as a MAVLink mission with gcs-helix, land, stop the stack, and print where the tlog,
# CSV, figures and summary are. Options pass through, e.g. --disturbed or --speedup 1.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
scripts/setup.sh
export OPENBLAS_NUM_THREADS=1 MAVLINK20=1 PYTHONUNBUFFERED=1
exec .venv/bin/python -m gcs_tools.demo "$@"
