"""Stateful causal polyphase FIR resampler to the feature core's 44.1 kHz (docs/features.md §4.7).

One object serves both paths: batch runs `process` once on the whole file, streaming calls it block by
block, and the outputs are bitwise identical (every output sample is the same fixed-order dot product of
the same input samples, whatever the block boundaries). It is causal: output m depends only on input
samples up to floor(m * down / up); the group delay is about TAPS_PER_PHASE / 2 input samples
(0.33 ms at 48 kHz).

48 kHz -> 44.1 kHz: up 147, down 160, a Kaiser(8.6)-windowed sinc with 32 taps per phase and a cutoff of
0.45 * min(rate_in, rate_out) (19.8 kHz). Other rates use up/down from their gcd. 44.1 kHz is a no-op.
"""

from __future__ import annotations

from math import gcd

import numpy as np
from numba import njit

from engine.contract import SAMPLE_RATE  # Hz, the feature core's rate: what everything is resampled to

TAPS_PER_PHASE = 32  # FIR taps per polyphase branch (input-rate taps)
KAISER_BETA = 8.6  # about 86 dB stopband for the prototype
CUTOFF_FRACTION = 0.45  # cutoff in Hz = CUTOFF_FRACTION * min(rate_in, rate_out): 19.8 kHz for 48k -> 44.1k


def design_phases(up: int, down: int, rate_in: int, taps: int = TAPS_PER_PHASE) -> np.ndarray:
    """Polyphase table of the windowed-sinc prototype.

    Returns (up, taps) float64: row `phase`, column t is h[phase + t * up] * up, so that output m is
    sum_t table[(m*down) % up, t] * x[(m*down) // up - t].
    """
    rate_out = rate_in * up // down
    length = up * taps
    fs_up = float(rate_in) * up  # Hz, the virtual upsampled rate the prototype runs at
    cutoff = CUTOFF_FRACTION * min(rate_in, rate_out) / fs_up  # cycles per upsampled sample
    k = np.arange(length, dtype=np.float64) - (length - 1) / 2.0
    h = 2.0 * cutoff * np.sinc(2.0 * cutoff * k) * np.kaiser(length, KAISER_BETA)
    h *= up / h.sum()  # unity DC gain after zero-stuffing by `up`
    return np.ascontiguousarray(h.reshape(taps, up).T)


@njit(cache=True)
def _resample_kernel(x, hist, table, up, down, state, out):
    """Polyphase FIR over one block. x (n,), hist (taps-1,) last inputs, state [n_in, m_out] int64.

    Writes the new outputs to out and returns how many; updates hist and state in place.
    """
    taps = table.shape[1]
    n_in = state[0]
    m = state[1]
    n_total = n_in + x.shape[0]
    m_end = (n_total * up + down - 1) // down  # outputs whose newest input has arrived
    count = 0
    base = n_in - (taps - 1)  # absolute index of ext[0]
    ext = np.empty(taps - 1 + x.shape[0])
    ext[: taps - 1] = hist
    ext[taps - 1 :] = x
    while m < m_end:
        u = m * down
        newest = u // up - base
        phase = u % up
        acc = 0.0
        for t in range(taps):
            acc += table[phase, t] * ext[newest - t]
        out[count] = acc
        count += 1
        m += 1
    hist[:] = ext[ext.shape[0] - (taps - 1) :]
    state[0] = n_total
    state[1] = m
    return count


class Resampler:
    """Resampler(rate_in, rate_out=44100).process(block (n,) float) -> (m,) float64, chunk-invariant."""

    def __init__(self, rate_in: int, rate_out: int = SAMPLE_RATE):
        rate_in, rate_out = int(rate_in), int(rate_out)
        if rate_in <= 0 or rate_out <= 0:
            raise ValueError(f"sample rates must be positive, got {rate_in} -> {rate_out}")
        self.rate_in, self.rate_out = rate_in, rate_out
        g = gcd(rate_in, rate_out)
        self.up, self.down = rate_out // g, rate_in // g
        self.identity = self.up == self.down
        self.table = None if self.identity else design_phases(self.up, self.down, rate_in)
        self.reset()

    def reset(self) -> None:
        """Back to the state before any input (zero history)."""
        self._hist = np.zeros(TAPS_PER_PHASE - 1)
        self._state = np.zeros(2, dtype=np.int64)

    def n_out_for(self, n_in: int) -> int:
        """Number of outputs produced after n_in input samples in total: ceil(n_in * up / down)."""
        return -(-int(n_in) * self.up // self.down)

    def process(self, block: np.ndarray) -> np.ndarray:
        """block (n,) float -> (m,) float64. Identity (returns the input as float64) when rates match."""
        x = np.ascontiguousarray(block, dtype=np.float64)
        if x.ndim != 1:
            raise ValueError(f"Resampler.process takes a 1-D block, got shape {x.shape}")
        if self.identity:
            return x
        n_new = self.n_out_for(self._state[0] + x.shape[0]) - int(self._state[1])
        out = np.empty(max(n_new, 0))
        count = _resample_kernel(x, self._hist, self.table, self.up, self.down, self._state, out)
        return out[:count]
