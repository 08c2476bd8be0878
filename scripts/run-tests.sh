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
# Bytecode caches on: with PYTHONDONTWRITEBYTECODE (set on some CI images) pytest re-rewrites
# every test module's asserts and every stack process re-compiles the project at each start.
unset PYTHONDONTWRITEBYTECODE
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
# The default tier on two pytest-xdist workers (the tests that share a stack stay on one, see
# tests/conftest.py); the soak tier one test at a time (its free-running runs need the cores).
workers=()
[ "$tier" = default ] && workers=(-n "${TEST_WORKERS:-2}" --dist loadgroup)
exec .venv/bin/python -m pytest -q -p no:cacheprovider --tier "$tier" ${workers[@]+"${workers[@]}"} \
  ${args[@]+"${args[@]}"} "${paths[@]}"
