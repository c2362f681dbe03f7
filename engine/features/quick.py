"""Quick features for a performer: onset strength and loudness over a quarter to half a second
(docs/features.md, "Quick features"), beside the paper's 5 s windows, which answer a drop seconds late.

- onset: the mean of the beat tracker's onset function (engine/features/beat.py) over the last
  ONSET_WINDOW_S; it rises as soon as notes start and falls when they stop.
- loudness: the RMS level of the last LOUDNESS_WINDOW_S in dBFS, floored at LOUDNESS_FLOOR_DB and
  mapped linearly onto 0..1 (0: the floor or silence, 1: 0 dBFS), read from the pulse-clarity frame
  powers the stream already computes (engine/features/paper.py), so it costs 30 additions an output.
"""

from __future__ import annotations

import math

from numba import njit

from engine.features.beat import BEAT_RATE_HZ, ODF_RING

ONSET_WINDOW_S = 0.25  # s of onset function averaged
ONSET_WINDOW_FRAMES = int(round(ONSET_WINDOW_S * BEAT_RATE_HZ))  # 25 ODF frames
LOUDNESS_WINDOW_S = 0.4  # s: 30 envelope hops of 10 ms plus the 0.1 s frame
LOUDNESS_POWER_FRAMES = 30  # pulse-clarity frame powers averaged (one per 10 ms)
LOUDNESS_FLOOR_DB = -80.0  # dBFS mapped to 0


@njit(cache=True)
def onset_strength(odf_ring, frames_done):
    """Mean of the newest ONSET_WINDOW_FRAMES values of odf_ring (ODF_RING,), frames before the start 0."""
    acc = 0.0
    for k in range(ONSET_WINDOW_FRAMES):
        i = frames_done - 1 - k
        if i >= 0:
            acc += odf_ring[i & (ODF_RING - 1)]
    return acc / ONSET_WINDOW_FRAMES


@njit(cache=True)
def loudness(p_ring, pos, power_norm):
    """Level 0..1 of the last LOUDNESS_POWER_FRAMES frame powers of p_ring (W,), pos its next write index;
    power_norm turns a frame power into a mean square (docs/features.md §3.1)."""
    w = p_ring.shape[0]
    acc = 0.0
    for k in range(LOUDNESS_POWER_FRAMES):
        acc += p_ring[(pos - 1 - k) % w]
    ms = max(acc / LOUDNESS_POWER_FRAMES / power_norm, 0.0)
    db = 10.0 * math.log10(ms + 1e-30)
    return min(max((db - LOUDNESS_FLOOR_DB) / -LOUDNESS_FLOOR_DB, 0.0), 1.0)
