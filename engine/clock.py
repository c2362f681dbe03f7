"""The frame clock (30 Hz, engine.contract.FPS) on absolute deadlines: frame k is due at t0 + k / fps.

Deadlines are computed from t0, never by adding periods, so there is no drift. The clock sleeps
until `SPIN_S` before the deadline and spins the rest (time.sleep overshoots by ~0.1 ms on Linux;
the spin keeps emission within tens of microseconds of the grid at the cost of a short busy wait).
If a frame's work ends after the next deadline, that is an overrun: it is counted and the clock
jumps to the next deadline still in the future, so a stall never comes out as a burst of frames.
"""

from __future__ import annotations

import math
import time

from engine.contract import FPS

SPIN_S = 0.0005  # seconds of busy wait before each deadline


class FrameClock:
    def __init__(self, fps: float = FPS, clock=time.perf_counter):
        self.period_s = 1.0 / fps
        self.clock = clock
        self.t0 = clock()
        self.k = 0
        self.overruns = 0

    def restart(self) -> None:
        self.t0 = self.clock()
        self.k = 0

    def deadline(self, k: int) -> float:
        return self.t0 + k * self.period_s

    def wait_next(self) -> int:
        """Advance to the next deadline and wait for it; returns its index k (time k / fps)."""
        self.k += 1
        now = self.clock()
        due = self.deadline(self.k)
        if now > due:
            self.overruns += 1
            self.k = int(math.floor((now - self.t0) / self.period_s)) + 1
            due = self.deadline(self.k)
        remaining = due - now - SPIN_S
        if remaining > 0:
            time.sleep(remaining)
        while self.clock() < due:
            pass
        return self.k
