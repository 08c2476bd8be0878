#!/usr/bin/env bash
# Set up (if needed) and run the whole test suite: unit, in-process closed loop, and integration
# tests that start real sitl/autopilot processes on free localhost ports.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
scripts/setup.sh
export OPENBLAS_NUM_THREADS=1 MAVLINK20=1 PYTHONUNBUFFERED=1
exec .venv/bin/python -m pytest -q -p no:cacheprovider "$@" tests
