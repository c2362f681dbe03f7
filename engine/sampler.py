"""Draw poses from the model's diagonal Gaussian mixture (the contract's sampler), in numba.

Per dancer b and frame (docs contract, "Sampling"):

    p = softmax(pi_logits[b] / temperature)          (K,)
    k ~ Categorical(p)                                 cumulative sum against u * total
    pose = mu[b, k] + sigma[b, k] * sqrt(sigma_temperature) * N(0, 1)    (D,)

Every dancer has its own xoshiro256** stream, seeded from `numpy.random.SeedSequence([seed, b])`,
so dancer b draws the same numbers whatever the batch size, and streams never overlap in practice.
Each draw consumes the same count of random numbers (one uniform + D normals) whatever the
temperatures, so changing a temperature live does not shift the stream.

- temperature <= TEMPERATURE_ARGMAX is the 0-limit of the softmax: the most likely component.
- sigma_temperature == 0 returns mu of the chosen component exactly.
- Non-finite input never crashes: NaN/+inf logits are ignored and flagged, -inf is a zero weight
  (no usable logit -> component 0); NaN/inf
  means become UNIT_MID (the middle of the normalised pose range), bad spreads become 0; the row
  is flagged in `.last_bad` so the engine can react (e.g. reset the state).

Allocation-free per call: the output buffer (B, D) float32 is owned by the sampler and returned.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from engine.contract import POSE_DIM

TEMPERATURE_ARGMAX = 1e-6  # below this mixture temperature the draw is the argmax (0-limit)
UNIT_MID = 0.5  # normalised-pose value used for a non-finite mean: the middle of the 0..1 range
_U53_SCALE = 1.0 / 9007199254740992.0  # 2**-53: top 53 bits of a uint64 -> [0, 1)
_TWO_PI = 2.0 * math.pi


@numba.njit(cache=True, inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@numba.njit(cache=True, inline="always")
def _next_u64(s):
    """xoshiro256** (Blackman & Vigna 2018) on one dancer's state row s (4,) uint64."""
    s0, s1, s2, s3 = s[0], s[1], s[2], s[3]
    result = _rotl(s1 * np.uint64(5), 7) * np.uint64(9)
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    s[0], s[1], s[2], s[3] = s0, s1, s2, s3
    return result


@numba.njit(cache=True, inline="always")
def _uniform(s):
    """[0, 1) float64 with 53 random bits."""
    return float(_next_u64(s) >> np.uint64(11)) * _U53_SCALE


@numba.njit(cache=True, nogil=True)
def _sample_kernel(pi_logits, mu, sigma, temperature, sigma_temperature, rng, out, bad):
    """pi_logits (B, K), mu/sigma (B, K, D) float32; rng (B, 4) uint64; out (B, D) float32; bad (B,) bool."""
    n_batch, n_comp = pi_logits.shape
    n_dim = mu.shape[2]
    scale = math.sqrt(sigma_temperature) if sigma_temperature > 0.0 else 0.0
    argmax_mode = not (temperature > TEMPERATURE_ARGMAX)  # also catches NaN temperature
    inv_t = 1.0 / temperature if not argmax_mode else 0.0
    for b in range(n_batch):
        s = rng[b]
        row_bad = False
        # Component choice. The max over finite logits keeps exp() in range at any temperature.
        best = -1
        best_logit = -np.inf
        for k in range(n_comp):
            v = pi_logits[b, k]
            if math.isfinite(v):
                if best < 0 or v > best_logit:
                    best = k
                    best_logit = v
            elif not v < 0.0:  # NaN or +inf is a broken model; -inf is a valid zero weight
                row_bad = True
        u = _uniform(s)
        if best < 0:
            chosen = 0
        elif argmax_mode:
            chosen = best
        else:
            total = 0.0
            for k in range(n_comp):
                v = pi_logits[b, k]
                if math.isfinite(v):
                    total += math.exp((v - best_logit) * inv_t)
            target = u * total
            chosen = -1
            acc = 0.0
            last_ok = best
            for k in range(n_comp):
                v = pi_logits[b, k]
                if math.isfinite(v):
                    last_ok = k
                    acc += math.exp((v - best_logit) * inv_t)
                    if target < acc:
                        chosen = k
                        break
            if chosen < 0:  # round-off left target >= the accumulated sum: the last component
                chosen = last_ok
        # Pose: Box-Muller pairs; always D normals drawn so the stream advance is fixed.
        d = 0
        while d < n_dim:
            u1 = 1.0 - _uniform(s)  # (0, 1]: log() stays finite
            u2 = _uniform(s)
            radius = math.sqrt(-2.0 * math.log(u1))
            for j in range(2):
                if d + j >= n_dim:
                    break
                z = radius * (math.cos(_TWO_PI * u2) if j == 0 else math.sin(_TWO_PI * u2))
                m = mu[b, chosen, d + j]
                sd = sigma[b, chosen, d + j]
                if not math.isfinite(m):
                    m = UNIT_MID
                    row_bad = True
                if not (math.isfinite(sd) and sd >= 0.0):
                    sd = 0.0
                    row_bad = True
                if scale == 0.0:
                    out[b, d + j] = m
                else:
                    out[b, d + j] = m + sd * scale * z
            d += 2
        bad[b] = row_bad


def stream_state(seed: int, dancer: int) -> np.ndarray:
    """(4,) uint64 xoshiro256** state of dancer `dancer` for `seed` (never all zero)."""
    state = np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, int(dancer)]).generate_state(4, dtype=np.uint64)
    if not state.any():
        state[0] = 1
    return state


class MixtureSampler:
    """Seeded mixture draws for `batch` dancers, each with its own reproducible stream."""

    def __init__(self, seed: int = 0, batch: int = 1, n_dim: int = POSE_DIM):
        self.n_dim = int(n_dim)
        self.reset(seed=seed, batch=batch)

    def reset(self, seed: int | None = None, batch: int | None = None) -> None:
        """Restart every dancer's stream (optionally with a new seed and/or batch size)."""
        if seed is not None:
            self.seed = int(seed)
        if batch is not None:
            if int(batch) < 1:
                raise ValueError(f"batch must be >= 1, got {batch}")
            self.batch = int(batch)
        self._rng = np.stack([stream_state(self.seed, b) for b in range(self.batch)])  # (B, 4) uint64
        self._out = np.zeros((self.batch, self.n_dim), dtype=np.float32)
        self.last_bad = np.zeros(self.batch, dtype=np.bool_)  # (B,) True where the last draw saw NaN/inf

    def sample(self, pi_logits: np.ndarray, mu: np.ndarray, sigma: np.ndarray,
               temperature: float = 1.0, sigma_temperature: float = 1.0) -> np.ndarray:
        """pi_logits (B, K), mu (B, K, D), sigma (B, K, D) -> poses (B, D) float32, normalised space.

        The returned array is the sampler's own buffer, overwritten by the next call: copy to keep.
        """
        if mu.shape[0] != self.batch or mu.shape[2] != self.n_dim or pi_logits.shape != mu.shape[:2] \
                or sigma.shape != mu.shape:
            raise ValueError(f"sampler for batch {self.batch}, D {self.n_dim} got pi_logits {pi_logits.shape}, "
                             f"mu {mu.shape}, sigma {sigma.shape}")
        _sample_kernel(_as_f32(pi_logits), _as_f32(mu), _as_f32(sigma), float(temperature),
                       float(sigma_temperature), self._rng, self._out, self.last_bad)
        return self._out

    @property
    def any_bad(self) -> bool:
        """True when the last draw of any dancer met a non-finite input."""
        return bool(self.last_bad.any())


def _as_f32(array: np.ndarray) -> np.ndarray:
    # A no-op for onnxruntime's float32 C-contiguous outputs, so the hot path stays allocation-free.
    if array.dtype == np.float32 and array.flags.c_contiguous:
        return array
    return np.ascontiguousarray(array, dtype=np.float32)


def warm_up() -> None:
    """Compile (or load from NUMBA_CACHE_DIR) the kernel before the first real frame."""
    sampler = MixtureSampler(seed=0, batch=1, n_dim=2)
    zeros = np.zeros((1, 2, 2), dtype=np.float32)
    sampler.sample(np.zeros((1, 2), np.float32), zeros, zeros + 1.0)
