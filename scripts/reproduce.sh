#!/usr/bin/env bash
# Set up and run the main job (the README's first command): every thesis case in
# configs/ into results/<case>/ (NetCDF, metrics, figures) and results/summary.md.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check -e .
formation-jax reproduce --out "${1:-results}"
