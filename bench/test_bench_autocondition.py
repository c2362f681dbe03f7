"""Cost of an auto-conditioned training update against the plain one, measured in the same run.

The small preset at one thread, the default batch of 32 x 300 frames: `rollout` with GT,GEN (GT stretches as
one nn.LSTM call, GEN frames one step each) over the plain whole-sequence update. The task's budget
is ~2-3x; measured 1.7x for 5,5 on a shared 2-core machine (32 x 300 frames, real data).

    NUMBA_CACHE_DIR=.numba_cache .venv/bin/python -m pytest bench/test_bench_autocondition.py --benchmark-only -q
"""

from __future__ import annotations

import time

import pytest
import torch

from export.model import MDRNN, PRESETS, mdn_nll
from export.train.autocondition import autoconditioned_rollout
from timing import bench_median_s  # noqa: E402

BATCH, SEQ_LEN = 32, 300  # the default batch: per-step overhead is fixed, so a smaller batch costs relatively more
ROUNDS = 3
MAX_RATIO = 3.0  # the task's ceiling for an auto-conditioned epoch against a plain one


def _update(model, opt, x, y, gt, gen):
    loss = mdn_nll(*autoconditioned_rollout(model, x, gt, gen), y)
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    opt.step()


def _seconds(fn) -> float:
    times = []
    for _ in range(ROUNDS):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return sorted(times)[ROUNDS // 2]


@pytest.mark.parametrize("gt, gen", [(5, 5), (10, 5), (10, 10)])
def test_bench_auto_conditioned_update(benchmark, gt, gen):
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        model = MDRNN(PRESETS["small"])
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        g = torch.Generator().manual_seed(0)
        x, y = torch.rand(BATCH, SEQ_LEN, 69, generator=g), torch.rand(BATCH, SEQ_LEN, 66, generator=g)
        _update(model, opt, x, y, gt, gen)  # warm-up: oneDNN primitive creation
        plain_s = _seconds(lambda: _update(model, opt, x, y, SEQ_LEN, 0))
        ratio = bench_median_s(benchmark, lambda: _update(model, opt, x, y, gt, gen), rounds=ROUNDS, warmup=0) / plain_s
        benchmark.extra_info["plain_frames_per_s"] = BATCH * SEQ_LEN / plain_s
        benchmark.extra_info["auto_conditioned_over_plain"] = ratio
        assert ratio < MAX_RATIO
    finally:
        torch.set_num_threads(previous)
