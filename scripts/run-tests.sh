#!/usr/bin/env bash
# Set up (if needed) and run the tests (README "Tests").
#
#   ./scripts/run-tests.sh            the default tier: unit, in-process closed loop and a smoke of
#                                     every user-visible path over real processes (a few minutes)
#   ./scripts/run-tests.sh --soak     the soak tier only: repeats, full helices, determinism pairs,
#                                     campaigns through the stack, namespaces, router, TLS
#   ./scripts/run-tests.sh --all      both tiers
#
# Any other argument goes to pytest (e.g. -k, -x, --durations=25, a test path).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
scripts/setup.sh
export OPENBLAS_NUM_THREADS=1 MAVLINK20=1 PYTHONUNBUFFERED=1
tier=default
args=()
paths=()
for a in "$@"; do
  case "$a" in
    --soak) tier=soak ;;
    --all) tier=all ;;
    tests|tests/*) paths+=("$a") ;;
    *) args+=("$a") ;;
  esac
done
[ ${#paths[@]} -gt 0 ] || paths=(tests)
exec .venv/bin/python -m pytest -q -p no:cacheprovider --tier "$tier" ${args[@]+"${args[@]}"} "${paths[@]}"
