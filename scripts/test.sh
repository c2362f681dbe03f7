#!/usr/bin/env bash
# Set up everything the tests need (Debian packages, .venv with torch==2.13.0) and run them.
# Extra arguments go to pytest, e.g. scripts/test.sh -k features
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --dev
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.numba_cache}"
.venv/bin/python -m pytest -q "$@"
