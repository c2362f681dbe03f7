#!/usr/bin/env bash
# Set up everything the tests need (Debian packages, .venv with torch==2.13.0) and run them.
# Extra arguments go to pytest, e.g. scripts/test.sh -k features
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --dev
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.numba_cache}"
.venv/bin/python -m pytest -q "$@"
# The whole run (no arguments, as CI's .ci/run) ends with a short pass of the benchmarks: each runs
# once (--benchmark-disable), its ratio to the same run's baseline still asserted (bench/README.md);
# ~1.5 minutes on 2 vCPUs. DANCER_BENCH_SECONDS and DANCER_BENCH_VIEWER_BLOCKS shorten the paced passes.
# The beat trackers' comparison over the whole rendered corpus (bench/test_bench_beat_corpus.py,
# ~2 minutes with the rendering) is left to a full bench run; the suite checks the tracker on four
# rendered songs (tests/export/test_beat_on_rendered_songs.py).
if [ $# -eq 0 ]; then
    DANCER_BENCH_SECONDS="${DANCER_BENCH_SECONDS:-2}" DANCER_BENCH_VIEWER_BLOCKS="${DANCER_BENCH_VIEWER_BLOCKS:-12}" \
        .venv/bin/python -m pytest -q bench --benchmark-disable --ignore=bench/test_bench_beat_corpus.py
fi
