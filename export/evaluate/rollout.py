"""The rollouts of `dancer evaluate`: every condition, recording and seed as one batch, one
onnxruntime `model.step` per frame, in the engine's two modes (follow and generate), and the long
free run of the bare model for the stability measure.

Generate rows follow the live engine's bad-output rule (engine/reset_rule.py, `ResetRule`), so the
evaluation measures what `dancer run` emits.
"""

from __future__ import annotations

import numpy as np

from engine.contract import FPS, JOINT_SHAPE, POSE_DIM
from engine.reset_rule import ResetRule, lock_bones
from engine.normalise import pose_to_unit
from export.evaluate import measures as em
from export.evaluate.conditions import CONDITIONS


def rollout_conditions(model, follow_frames: np.ndarray, gen_features: np.ndarray, gen_prime: np.ndarray,
                       samples: int, targets: np.ndarray | None, seed: int, temperature: float,
                       sigma_temperature: float, desc: str = "rollout", progress: bool = True,
                       guard: bool = True, steer=None) -> dict:
    """Follow and generate rows in one batch, one `model.step` per frame.

    guard: the generate rows follow the live engine's bad-output rule (engine/loop.py): a draw that
    is not finite or leaves the divergence margin puts that row's state and pose back where they
    were right after the prime (counted in `resets`, (Ng,); those that broke the body-plausibility
    rule also in `collapses`), and `generate` holds what the engine
    would emit (the ResetGlide from the last good pose), not the snapped poses it feeds back.
    guard=False is the bare model, for the stability measure.
    steer: the engine's body keeper (engine.steer.BodySteer) applied to every draw after the bone
    lock, as the engine does, or None (off); `steered` (Ng,) counts the generate rows' steered frames.

    follow_frames (Nf, T, 66+F) model inputs; each follow row's prediction is sampled `samples` times.
    gen_features (Ng, T, F) normalised features; gen_prime (Ng, P, 66) units fed before free running.
    targets (Nf, T, 66) units: the true poses the follow rows are scored against (or None).
    Returns nll (Nf, T) nats (NaN at t = 0), mean (Nf, T, 66) mixture means in units,
    follow (Nf * samples, T, 66) and generate (Ng, T, 66) sampled units, float32; row f * samples + s
    is follow row f's sample s. Frame 0 of each output is the input pose of frame 0.
    """
    from tqdm import tqdm

    from engine.sampler import MixtureSampler

    nf, T, width = follow_frames.shape
    ng, P = gen_prime.shape[0], gen_prime.shape[1]
    n_dim = width - gen_features.shape[2]
    model.reset(batch=nf + ng)
    sample_rows = np.concatenate([np.repeat(np.arange(nf), samples), nf + np.arange(ng)])
    n_follow_samples = nf * samples
    sampler = MixtureSampler(seed=seed, batch=len(sample_rows), n_dim=n_dim)
    frame = np.zeros((nf + ng, width), np.float32)
    out = _empty_outputs(follow_frames, gen_prime, samples, n_dim)
    nll, mean, follow, gen = out["nll"], out["mean"], out["follow"], out["generate"]
    rule = GenerateRule(model, nf, gen[:, max(P - 1, 0)]) if guard and ng else None
    fed = gen.copy()  # what the generate rows are fed (== gen without resets)
    for t in tqdm(range(T - 1), desc=desc, unit="frame", disable=not progress, leave=False, mininterval=1.0):
        frame[:nf] = follow_frames[:, t]
        frame[nf:, :n_dim] = fed[:, t]
        frame[nf:, n_dim:] = gen_features[:, t]
        if t >= P:  # the generate rows are fed their own draws: free-running as the engine does
            model.forget_previous_pose(slice(nf, None))
        pi, mu, sigma = model.step(frame)
        if nf:
            if targets is not None:
                nll[:, t + 1] = em.mixture_nll(pi[:nf], mu[:nf], sigma[:nf], targets[:, t + 1])
            mean[:, t + 1] = em.mixture_mean(pi[:nf], mu[:nf])
        draw = sampler.sample(pi[sample_rows], mu[sample_rows], sigma[sample_rows], temperature, sigma_temperature)
        draw_m = lock_bones(model.decode(draw), model.bone_lengths)  # metres, once: as in the engine
        if steer is not None:
            draw_m, steered = steer.apply(draw_m)
            if t + 1 >= P:
                out["steered"] += steered[n_follow_samples:]
        finite = np.isfinite(draw_m).all(axis=1)
        fed_units = pose_to_unit(draw_m[finite], model.pose_min, model.pose_max)  # what is stored and fed
        if model.carries_corrections and t + 1 >= P:  # fed the corrected draw: so is the delay line
            on = finite.copy()
            on[:n_follow_samples] = False
            model.carry_correction((fed_units - draw[finite])[on[finite]], np.flatnonzero(on) - n_follow_samples + nf)
        draw[finite] = fed_units
        follow[:, t + 1] = draw[:n_follow_samples]
        if t + 1 >= P:
            g = draw[n_follow_samples:]
            if rule is not None:
                fed[:, t + 1], gen[:, t + 1] = rule.apply(g, draw_m[n_follow_samples:], gen[:, t],
                                                          sampler.last_bad[n_follow_samples:])
            else:
                fed[:, t + 1] = g
                gen[:, t + 1] = g
    if rule is not None:
        out["resets"], out["collapses"] = rule.resets, rule.collapses
    return out


def _empty_outputs(follow_frames: np.ndarray, gen_prime: np.ndarray, samples: int, n_dim: int) -> dict:
    """rollout_conditions' outputs before the first step: frame 0 (and the generate rows' prime) filled."""
    nf, T = follow_frames.shape[:2]
    ng, P = gen_prime.shape[:2]
    follow = np.zeros((nf * samples, T, n_dim), np.float32)
    mean = np.zeros((nf, T, n_dim), np.float32)
    if nf:
        follow[:, 0] = np.repeat(follow_frames[:, 0, :n_dim], samples, axis=0)
        mean[:, 0] = follow_frames[:, 0, :n_dim]
    gen = np.zeros((ng, T, n_dim), np.float32)
    gen[:, :P] = gen_prime[:, :T]
    return {"nll": np.full((nf, T), np.nan), "mean": mean, "follow": follow, "generate": gen,
            "resets": np.zeros(ng, np.int64), "collapses": np.zeros(ng, np.int64), "steered": np.zeros(ng, np.int64)}


class GenerateRule:
    """engine.reset_rule.ResetRule for the generate rows (the model's batch rows from `first_row`
    on), in the rollout's units: the snapshot is the state and pose of the first free draw (where
    that draw is bad, the prime's last pose `primed` (Ng, D) units stands in for it), as the engine
    keeps the state right after its prime; the rows are fed units, so the snapshot holds units."""

    def __init__(self, model, first_row: int, primed: np.ndarray):
        self.model = model
        self.rule = ResetRule(model, len(primed), model.bone_lengths, rows=slice(first_row, None))
        self.last_out = model.decode(primed)  # metres, what went out last

    @property
    def resets(self) -> np.ndarray:
        return self.rule.resets

    @property
    def collapses(self) -> np.ndarray:
        return self.rule.collapses

    def apply(self, draw: np.ndarray, draw_m: np.ndarray, previous: np.ndarray,
              sampler_bad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """draw (Ng, D) units, this frame's samples (changed in place where bad), draw_m (Ng, D) the
        same decoded to metres (bone-locked); previous (Ng, D) the rows' previous output; sampler_bad
        the sampler's own bad flags -> (the poses fed back, the poses emitted), units."""
        model, rule = self.model, self.rule
        if rule.snapshot is None:
            good, _ = rule.good(draw_m, sampler_bad)
            draw[~good] = previous[~good]  # the first free pose: the prime's last where it failed
            rule.keep(draw)
        else:
            bad, _ = rule.reset_bad(draw_m, sampler_bad, self.last_out)
            draw[bad] = rule.snapshot[1][bad]
        self.last_out = rule.glide.apply(model.decode(draw))
        return draw, pose_to_unit(self.last_out, model.pose_min, model.pose_max)


def stability_run(model, recording, feats: dict, prime_units: np.ndarray, seconds: float, seeds: int, seed: int,
                  temperature: float, sigma_temperature: float, real_speed: float, progress: bool,
                  steer=None) -> dict:
    """`seconds` of free-running generate per condition x seed, one batch; the music is looped.
    The bare model (no rule) decides `stable`; the same length under the engine's rules (reset
    rule and, with `steer`, the body keeper) gives each condition's `engine` resets per minute and
    steered fraction: what `dancer run` does over minutes."""
    T = int(round(seconds * FPS))
    P = len(prime_units)
    norm = []
    for c in CONDITIONS:
        f = feats[c][0]
        looped = np.resize(f, (T, f.shape[1]))
        norm.append(model.encode(np.zeros((T, POSE_DIM)), looped)[:, POSE_DIM:])
    gen_feats = np.repeat(np.stack(norm), seeds, axis=0)  # (C * seeds, T, F)
    prime = np.repeat(prime_units[None], len(CONDITIONS) * seeds, axis=0)
    empty = np.zeros((0, T, POSE_DIM + gen_feats.shape[2]), np.float32)
    run = rollout_conditions(model, empty, gen_feats, prime, 1, None, seed + 1, temperature, sigma_temperature,
                  desc="stability", progress=progress, guard=False)  # the bare model: does it stay?
    ruled = rollout_conditions(model, empty, gen_feats, prime, 1, None, seed + 1, temperature, sigma_temperature,
                               desc="stability, engine", progress=progress, steer=steer)
    minutes = (T - P) / FPS / 60
    out = {"seconds": seconds, "seeds": seeds, "prime_recording": recording.id, "conditions": {}}
    for ci, c in enumerate(CONDITIONS):
        runs = []
        for s in range(seeds):
            u = run["generate"][ci * seeds + s]
            m = model.decode(u).reshape(T, *JOINT_SHAPE)
            runs.append(em.stability(m[P:], model.pose_min, model.pose_max, real_speed, body_bounds=model.body_bounds))
        out["conditions"][c] = {"runs": runs, "stable_fraction": float(np.mean([r["stable"] for r in runs])),
                                "in_range_fraction": em.spread([r["in_range_fraction"] for r in runs]),
                                "collapsed_fraction": em.spread([r["collapsed_fraction"] for r in runs]),
                                "engine": {"resets_per_min": em.spread(ruled["resets"][ci * seeds:(ci + 1) * seeds] / minutes),
                                           "steered_fraction": em.spread(ruled["steered"][ci * seeds:(ci + 1) * seeds] / (T - P))}}
    return out
