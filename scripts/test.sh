#!/usr/bin/env bash
# Set up and run the test suite (the README's second command).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check -e ".[test]"
export FORMATION_JAX_CACHE="${FORMATION_JAX_CACHE:-$HOME/.cache/formation_jax/jax}"
# Two workers on the two cores (pytest-xdist); the heavy gradient-convergence tests are
# left out unless asked for: bash scripts/test.sh -m heavy (a later -m wins).
python3 -m pytest -p no:cacheprovider -n 2 --dist loadgroup -m "not heavy" "$@"
