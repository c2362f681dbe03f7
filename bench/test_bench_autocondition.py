"""Cost of an auto-conditioned training update against the plain one, measured in the same run.

The small preset at one thread, the default batch of 32 x 300 frames: `rollout` with GT,GEN (GT stretches as
one nn.LSTM call, GEN frames one step each) over the plain whole-sequence update. The task's budget
is ~2-3x; measured 1.7x for 5,5 on a shared 2-core machine (32 x 300 frames, real data).

    NUMBA_CACHE_DIR=.numba_cache .venv/bin/python -m pytest bench/test_bench_autocondition.py --benchmark-only -q
"""

from __future__ import annotations

import pytest
import torch

from export.model import MDRNN, PRESETS, mdn_nll
from export.train.autocondition import autoconditioned_rollout
from timing import bench_median_s, paired_ratio  # noqa: E402

BATCH, SEQ_LEN = 32, 300  # the default batch: per-step overhead is fixed, so a smaller batch costs relatively more
ROUNDS = 3
MAX_RATIO = 3.0  # the task's ceiling for an auto-conditioned epoch against a plain one


def _update(model, opt, x, y, gt, gen):
    loss = mdn_nll(*autoconditioned_rollout(model, x, gt, gen), y)
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    opt.step()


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
        plain, auto = (lambda: _update(model, opt, x, y, SEQ_LEN, 0)), (lambda: _update(model, opt, x, y, gt, gen))
        # the asserted ratio: each round times both back to back (after one warm-up call each: oneDNN
        # primitive creation); the table's figure is pytest-benchmark's own rounds of the update
        ratio, plain_s = paired_ratio(auto, plain, ROUNDS)
        bench_median_s(benchmark, auto, rounds=1 if benchmark.disabled else ROUNDS, warmup=0)  # the figure only
        benchmark.extra_info["plain_frames_per_s"] = BATCH * SEQ_LEN / plain_s
        benchmark.extra_info["auto_conditioned_over_plain"] = ratio
        assert ratio < MAX_RATIO
    finally:
        torch.set_num_threads(previous)
