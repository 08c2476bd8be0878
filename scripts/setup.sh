#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment in .venv and install the project with its
# test extra. Idempotent: a second run only checks that everything is installed.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
py="${PYTHON:-}"
if [ -z "$py" ]; then
  for cand in python3.11 python3.12 python3.13 python3; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
      py="$cand"; break
    fi
  done
fi
[ -n "$py" ] || { echo "setup: need Python >= 3.11" >&2; exit 1; }
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $py" >&2
  "$py" -m venv .venv
fi
stamp=.venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)
if [ ! -f "$stamp" ]; then
  echo "setup: installing the project and its dependencies into .venv" >&2
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip >/dev/null 2>&1 || true
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -e '.[test]' 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -c 'import numpy, osqp, zenoh, pymavlink, filterpy, scipy, matplotlib, cryptography, aiohttp, playwright, pytest' \
    || { echo "setup: dependency import failed" >&2; exit 1; }
  rm -f .venv/.installed-*
  touch "$stamp"
fi
# MAVProxy for the third-party GCS tests (tests/integration/test_third_party_gcs.py). Its declared
# dependencies (vtk, opencv-python, quantized-mesh-tile for its 3-D map, ...) are not needed by the
# console modules the tests use, and pyproject cannot say --no-deps: install it alone (pymavlink, pyserial
# come with the project and its test extra). Own stamp; reinstalled whenever the project is.
mavproxy_version=1.8.75
mp_stamp=.venv/.installed-mavproxy-$mavproxy_version
if [ ! -f "$mp_stamp" ]; then
  echo "setup: installing MAVProxy $mavproxy_version (--no-deps) into .venv" >&2
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps "MAVProxy==$mavproxy_version" 2>&1 \
    | grep -v '^WARNING: Location' || true
  .venv/bin/python -c 'import MAVProxy, serial, pymavlink' \
    || { echo "setup: MAVProxy import failed" >&2; exit 1; }
  rm -f .venv/.installed-mavproxy-*
  touch "$mp_stamp"
fi
# The browser of the gcs-web tests and of the main job's screenshot: Debian's chromium, driven by
# Playwright by its path (nothing downloads a browser build). Installed with apt when we are root
# and it is missing; otherwise the browser tests skip, saying why (gcs_tools/web/browser.py).
if ! command -v chromium >/dev/null 2>&1 && [ -z "${SETUP_NO_BROWSER:-}" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing chromium (apt) for the gcs-web browser tests" >&2
    export DEBIAN_FRONTEND=noninteractive
    { apt-get install -y -q chromium >/dev/null 2>&1 \
        || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium >/dev/null 2>&1; }; } \
      || echo "setup: warning: could not install chromium; the gcs-web browser tests will skip" >&2
  else
    echo "setup: note: no chromium (install Debian's 'chromium' package); the gcs-web browser tests will skip" >&2
  fi
fi
# Compiled kernels (numba, cache=True): compile them once here, so that no stack process or test
# pays the first compile (tens of seconds on this kind of machine) and concurrent first starts do
# not all compile at once. A no-op load (~1 s) when the cache is current.
.venv/bin/python -c '
from autopilot import frames_kernels
from sitl import kernels as plant_kernels
from autopilot.control import kernels as control_kernels
from autopilot.estimation import kernels as ekf_kernels
from autopilot.navigation import kernels as trajectory_kernels
frames_kernels.warm_up(); plant_kernels.warm_up(); control_kernels.warm_up(); ekf_kernels.warm_up(); trajectory_kernels.warm_up()
' || { echo "setup: compiling the numba kernels failed" >&2; exit 1; }
