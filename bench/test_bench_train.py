"""Training throughput of the small preset (frames = batch x seq_len sequence steps per second).

Each case reports frames/s in extra_info and its ratio to a forward-only pass over the same batch
measured in the same run, interleaved round by round (the baseline: a training step costs forward +
backward + Adam); asserted: the ratio is between MIN_RATIO (the backward really ran through the
LSTMs) and MAX_RATIO. The 2-thread case needs 4 CPUs: on 2 shared vCPUs it measures the neighbours.

    .venv/bin/python -m pytest bench/test_bench_train.py --benchmark-only -q
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import torch

from export.model import MDRNN, PRESETS, mdn_nll

BATCH, SEQ_LEN = 16, 300  # sequences x frames per step: the default seq_len, a half default batch
ROUNDS = 3
MIN_RATIO, MAX_RATIO = 2.0, 8.0  # train step / forward pass, same batch, same run (measured 3.4-3.7x; 1.6x with no backward through the LSTMs)


def _batch():
    g = torch.Generator().manual_seed(0)
    return torch.rand(BATCH, SEQ_LEN, 69, generator=g), torch.rand(BATCH, SEQ_LEN, 66, generator=g)


def _forward_seconds(model, x) -> float:
    with torch.no_grad():
        t = time.perf_counter()
        model(x)
    return time.perf_counter() - t


@pytest.mark.parametrize("threads", [1, 2])
def test_bench_small_preset_train_step(benchmark, threads):
    if len(os.sched_getaffinity(0)) < 2 * threads:
        pytest.skip(f"{threads} threads on {len(os.sched_getaffinity(0))} CPUs: the neighbours' load, not the step, "
                    "would set the ratio")
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        model = MDRNN(PRESETS["small"])
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        x, y = _batch()

        def train_step():
            loss = mdn_nll(*model(x)[:3], y)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()

        train_step()  # warm-up: oneDNN primitive creation
        _forward_seconds(model, x)
        benchmark.pedantic(train_step, rounds=1, iterations=1)  # one step for pytest-benchmark's table
        forwards, steps = [], []
        for _ in range(ROUNDS):  # interleaved round by round: the step and its baseline see the same load
            forwards.append(_forward_seconds(model, x))
            t = time.perf_counter()
            train_step()
            steps.append(time.perf_counter() - t)
        baseline_s, step_s = float(np.median(forwards)), float(np.median(steps))
        benchmark.extra_info["train_frames_per_s"] = BATCH * SEQ_LEN / step_s
        benchmark.extra_info["forward_frames_per_s"] = BATCH * SEQ_LEN / baseline_s
        benchmark.extra_info["train_over_forward"] = step_s / baseline_s
        print(f"\nsmall preset, {threads} thread(s): train step {1e3 * step_s:.0f} ms, forward {1e3 * baseline_s:.0f} ms "
              f"({step_s / baseline_s:.2f}x)")
        # forward + backward (through the LSTMs: about twice the forward) + Adam, against the forward alone
        assert MIN_RATIO <= step_s / baseline_s <= MAX_RATIO
    finally:
        torch.set_num_threads(previous)
