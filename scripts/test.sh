#!/usr/bin/env bash
# Set up everything the tests need (Debian packages, .venv with torch==2.13.0) and run them.
# Extra arguments go to pytest, one process, e.g. scripts/test.sh -k features or -m "not slow".
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --dev
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.numba_cache}"
if [ $# -gt 0 ]; then
    exec .venv/bin/python -m pytest -q "$@"
fi
# The whole run (no arguments, as CI's .ci/run), in three passes (tests/README.md):
# 1. every test but the wall-clock ones on two workers (pytest-xdist), a file to a worker (a file's
#    fixtures and counters stay in one process), torch on one thread each so they do not fight;
# 2. the `timing` and `peers` tests alone, so a wall-clock assertion meets a quiet machine;
# 3. a short pass of the benchmarks: each runs once (--benchmark-disable), its ratio to the same
#    run's baseline still asserted (bench/README.md). DANCER_BENCH_SECONDS and
#    DANCER_BENCH_VIEWER_BLOCKS shorten the paced passes. The beat trackers' comparison over the whole
#    rendered corpus (bench/test_bench_beat_corpus.py, ~2 minutes with the rendering) is left to a
#    full bench run; the suite checks the tracker on four rendered songs.
# Every pass runs; the status is the first failure's.
status=0
OMP_NUM_THREADS=1 .venv/bin/python -m pytest -q -n "${DANCER_TEST_WORKERS:-2}" --dist loadfile \
    -m "not timing and not peers" || status=$?
.venv/bin/python -m pytest -q -p no:xdist -m "timing or peers" || { s=$?; [ $status -ne 0 ] || status=$s; }
DANCER_BENCH_SECONDS="${DANCER_BENCH_SECONDS:-2}" DANCER_BENCH_VIEWER_BLOCKS="${DANCER_BENCH_VIEWER_BLOCKS:-12}" \
    .venv/bin/python -m pytest -q -p no:xdist bench --benchmark-disable --ignore=bench/test_bench_beat_corpus.py \
    || { s=$?; [ $status -ne 0 ] || status=$s; }
exit $status
