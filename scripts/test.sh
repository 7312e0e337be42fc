#!/usr/bin/env bash
# Set up and run the test suite (the README's second command).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check -e ".[test]"
export FORMATION_JAX_CACHE="${FORMATION_JAX_CACHE:-$HOME/.cache/formation_jax/jax}"
python3 -m pytest -p no:cacheprovider "$@"
