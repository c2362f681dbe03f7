"""Free-run training, `dancer train --free-run W`: each update the model also dances on its own for a
few seconds, fed its own sampled poses put back on the skeleton (as the engine's bone lock does),
and that free run is scored by what a free run must keep: the dancer's speed, part by part and
second by second, and a body shape and place inside the training set's ranges. W weighs it against
the per-frame NLL.

Why: the NLL scores only one step from a true history. Free-running, the bare model's motion
gains energy until a limb swings into the body and the shape folds (models/default.md, "Why the
bare model falls"). Nothing in a one-step loss sees that growth; a loss on the model's own rollout
does. The rollout is differentiable: a component is drawn (no gradient), the pose is its mean plus
its spread times a standard normal draw (the reparameterisation), and the gradient flows back
through the fed-back poses and the recurrent state, truncated every CHUNK_FRAMES frames (the bare
model's dynamics depend on the last few poses).

The bone lock belongs in the loop: measured on the previous default (64 validation windows, 8.7 s
free runs), without it the free run's eighth second is 6 % faster than the dancer's and its body
measures leave the training range by 4.5 mm a frame on average; with it, 27 % faster and 60 mm.
A free-run loss without the lock trained the wrong dynamics (the bare model fell no later: 7.5-8.8 s against 8.8 s, 96 runs); with
it, the fall moved to 39 s within two epochs.

Where the run starts: from a true moment of the window (after WARMUP_FRAMES true frames), then
`lead` frames unscored, so the scored part starts from the model's own drifted state; or, with
`FreeRunPool` (`--free-run-minutes`), where the same dancer's previous update left off, so the loss
meets states minutes into a free run.

The speed term compares, per second and per body part (both hands, both ankles, all joints, and
the root's bounce over the feet), log(mean speed) of the free run with the dancer's own over the
same frames and music: a free run may dance differently from the recording but not faster or
calmer. With `--free-run-rhythm R` it also asks for the dancer's rhythm: R times one minus the
correlation of the two runs' part speeds frame by frame (`FreeRunScore.rhythm_term`), which only a
dance whose pulses fall on the dancer's, and so on the beat, lowers. With `--free-run-phase Q` also Q
times one minus the correlation of the two runs' beat-synchronous speed profiles
(`FreeRunScore.phase_term`): each run's part speeds averaged by where in the beat they fall, the
beat as the model hears it (beat_sin, beat_cos), so only the pulses that come back beat after beat
at the same phase count, and the draws' jitter and the phrases' swells average out. Pool dancers that hear silence or noise (`--free-run-hear`) have no dancer to match and
are scored on the body term alone; with `--free-run-still S` also on a floor: each second's mean
joint speed at least S times the speed the same dancer had over those frames to its own music (a
hinge on the log ratio, nothing above it), because nothing else in the loss tells stillness from
calm, and `dancer evaluate` calls a window under 0.1x the dancers' speed frozen. The body term is the distance
in metres (uprightness in cos) by which each measure of engine.plausibility leaves the training
set's [lo, hi], plus by how far each coordinate leaves the training range (the engine's two
bad-output rules, without their margins), summed per frame and averaged.
"""

from __future__ import annotations

import numpy as np
import torch

from engine.contract import FPS, JOINT_SHAPE, POSE_DIM, SAMPLE_RATE
from engine.plausibility import DISTANCE_JOINTS
from engine.skeleton import FK_ORDER, FOOT_JOINTS, INDEX, PARENTS
from export.model import MDRNN, mixture_sample

CHUNK_FRAMES = 30  # truncated backpropagation: state and fed-back pose are cut every this many frames
BLOCK_FRAMES = FPS  # the speed term compares one second at a time
RHYTHM_SMOOTH_FRAMES = 3  # the rhythm term's moving average of the speeds: the draws' frame-to-frame jitter out,
#                           rhythms up to 10 Hz kept (a speed pulses at twice a step's rate: 6 Hz at 180 BPM)
PHASE_BINS = 8  # the phase term's profile: mean speed at 8 phases of the beat (an eighth of a beat, 62 ms at 120 BPM)
PHASE_KAPPA = 4.0  # von Mises concentration of each phase bin's weights: neighbouring bins overlap, none is empty
PHASE_MIN_BEATS = 2.0  # a row that heard fewer beats (its phase's advance, confidence-weighted) has no profile
RHYTHM_STILL_M2PS2 = 1e-6  # a part whose speed varies less than this (mean square, (m/s)^2) has no pulse to match
SPEED_FLOOR_MPS = 0.05  # added inside the log: a still dancer's second is not infinitely far from 0.01 m/s
BODY_WEIGHT = 30.0  # per metre of body excess against one unit of squared log speed ratio
WARMUP_FRAMES = 30  # true frames the rollout's state has seen before it starts, at least
HEAR_OTHER = 0.375  # --free-run-hear's default: of 8 pool dancers, about one each on another song, silence, noise
NOISE_SECONDS = 60.0  # the pool's white noise, looped
TRAIN_NOISE_SEED = 1  # engine.music.make_stimulus's seed; dancer evaluate's noise condition uses 0
_PARTS = {"hands": ("l_hand", "r_hand"), "feet": ("l_ankle", "r_ankle")}
EVERY_JOINT = len(_PARTS)  # part_speeds' column of every joint's mean speed (after the _PARTS, before the bounce)


def lock_to_bones(noisy: torch.Tensor, clean: torch.Tensor, span: torch.Tensor, pose_min: torch.Tensor) -> torch.Tensor:
    """The engine's bone lock (engine.skeleton.project_to_bones) in torch, differentiable:
    noisy, clean (..., 66) normalised units -> (..., 66) units, `noisy` with every bone at `clean`'s
    length, directions and the root kept. span, pose_min (66,) metres per unit and the range's
    minimum."""
    old = (noisy * span + pose_min).unflatten(-1, JOINT_SHAPE)
    ref = (clean * span + pose_min).unflatten(-1, JOINT_SHAPE)
    new = [None] * len(PARENTS)
    for j in FK_ORDER:
        p = PARENTS[j]
        if p < 0:
            new[j] = old[..., j, :]
            continue
        bone = old[..., j, :] - old[..., p, :]
        length = (ref[..., j, :] - ref[..., p, :]).norm(dim=-1, keepdim=True)
        new[j] = new[p] + bone * (length / bone.norm(dim=-1, keepdim=True).clamp_min(1e-9))
    return ((torch.stack(new, dim=-2).flatten(-2) - pose_min) / span).to(noisy.dtype)


def roll(model: MDRNN, feats: torch.Tensor, state, pose: torch.Tensor, lead: int, frames: int,
         on_bones=lambda pose: pose, chunk: int = CHUNK_FRAMES):
    """The free run itself: from `state` and the last pose (B, 66), the model hears feats (B, >= lead
    + frames, F) and is fed its own draws, each through `on_bones` (the lock): `lead` frames without
    a gradient, then `frames` with one, truncated every `chunk` -> (anchor (B, 66) the pose the
    scored part starts from, drawn (B, frames, 66), the state after, the last pose)."""
    with torch.no_grad():
        for t in range(lead):
            pi, mu, sigma, state = model.step(torch.cat([pose, feats[:, t]], dim=-1), state)
            pose = on_bones(mixture_sample(pi, mu, sigma))
    anchor, out = pose, []
    for t in range(lead, lead + frames):
        if (t - lead) % chunk == 0:
            state = [(h.detach(), c.detach()) for h, c in state]
            pose = pose.detach()
        pi, mu, sigma, state = model.step(torch.cat([pose, feats[:, t]], dim=-1), state)
        pose = on_bones(mixture_sample(pi, mu, sigma))
        out.append(pose)
    return anchor, torch.stack(out, dim=1), state, pose


def free_run(model: MDRNN, x: torch.Tensor, start: int, frames: int, chunk: int = CHUNK_FRAMES,
             lead: int = 0, lock: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """x (B, T, 66 + F) true inputs; the model reads x[:, :start] as given, then feeds back its own
    draws with x's features: first `lead` frames without a gradient (the free run's own drifted
    states, where a bare model falls), then `frames` frames with one ->
    (anchor (B, 66), drawn (B, frames, 66)) normalised units: the pose the scored part starts from
    (frame start + lead) and the draws for frames start + lead + 1 on. No gradient reaches the
    warm-up or the lead. lock (span, pose_min) (66,) each: every draw goes back onto the start
    pose's bone lengths before it is fed back and scored, as the engine's bone lock does
    (`lock_to_bones`)."""
    bones = x[:, start, :POSE_DIM]
    with torch.no_grad():
        _, _, _, state = model(x[:, :start])
    anchor, drawn, _, _ = roll(model, x[:, start:, POSE_DIM:], state, x[:, start, :POSE_DIM], lead, frames,
                               (lambda p: p) if lock is None else (lambda p: lock_to_bones(p, bones, *lock)), chunk)
    return anchor, drawn


def _pearson(g: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """g, t (B, N, P) -> (the Pearson r of each row's and column's g and t over N, (B, P); t's summed
    squared deviation over N, (B, P), for telling a part that does not vary)."""
    g, t = g - g.mean(1, keepdim=True), t - t.mean(1, keepdim=True)
    t_power = t.square().sum(1)
    r = (g * t).sum(1) / (g.square().sum(1) * t_power + 1e-18).sqrt()  # + eps inside: no NaN gradient at 0
    return r, t_power


class FreeRunScore:
    """The free run's score against the true motion of the same frames. span, pose_min (66,) metres
    per unit and the training range's minimum; body_lo, body_hi (6,) the training set's range of
    each BODY_MEASURES measure (engine.plausibility.fit_body_range)."""

    def __init__(self, span: np.ndarray, pose_min: np.ndarray, body_lo, body_hi, device=None, rhythm: float = 0.0,
                 still: float = 0.0, phase: float = 0.0, beat_columns: tuple[int, int] | None = None):
        self.rhythm = float(rhythm)  # the rhythm term's weight inside the speed term (--free-run-rhythm)
        self.phase = float(phase)  # the phase term's weight inside the speed term (--free-run-phase)
        # beat_sin's and beat_cos's columns among the model's features (clipped, not z-scored: the
        # phase circle as heard); None: the model does not hear the beat, and the phase term is off
        self.beat_columns = beat_columns
        if self.phase > 0 and beat_columns is None:
            raise ValueError("the phase term needs a model that hears beat_sin and beat_cos")
        self.still = float(still)  # untimed rows' speed floor, a fraction of the dancer's own (--free-run-still)
        f = lambda a: torch.as_tensor(np.asarray(a, np.float64), dtype=torch.float32, device=device)  # noqa: E731
        self.span, self.pose_min = f(span), f(pose_min)
        self.lo, self.hi = f(body_lo), f(body_hi)
        self.parts = [torch.tensor([INDEX[j] for j in joints], device=device) for joints in _PARTS.values()]
        self.dist = torch.tensor([INDEX[j] for j in DISTANCE_JOINTS], device=device)  # BODY_MEASURES' order
        self.feet = torch.tensor(FOOT_JOINTS, device=device)  # the bounce's floor (export.measures.root_height)

    def metres(self, units: torch.Tensor) -> torch.Tensor:
        """(..., 66) units -> (..., 22, 3) metres."""
        return (units * self.span + self.pose_min).unflatten(-1, JOINT_SHAPE)

    def part_speeds(self, p: torch.Tensor, eps: float = 0.0) -> torch.Tensor:
        """p (B, T, 22, 3) metres -> (B, T - 1, 4) speed m/s frame by frame of the hands, the feet,
        every joint, and the bounce (the root's height over the lower foot, export.measures.root_bounce):
        the bounce is a music coupling of its own (flux_low), small beside the joints' speeds, so it is
        kept apart rather than lost in "every joint". eps > 0: sqrt(|d|^2 + eps), so a still joint's
        speed has a gradient (a norm's at 0 is NaN in a correlation's denominator)."""
        d = p[:, 1:] - p[:, :-1]
        v = ((d.square().sum(-1) + eps).sqrt() if eps else d.norm(dim=-1)) * FPS  # (B, T - 1, 22)
        height = p[..., INDEX["root"], 2] - p[..., self.feet, 2].min(-1).values  # (B, T)
        bounce = (height[:, 1:] - height[:, :-1]).abs() * FPS
        return torch.stack([v[..., j].mean(-1) for j in self.parts] + [v.mean(-1), bounce], dim=-1)

    def speeds(self, p: torch.Tensor) -> torch.Tensor:
        """p (B, T, 22, 3) metres -> (B, T // BLOCK_FRAMES, 4) part_speeds' mean per second."""
        v = self.part_speeds(p)
        n = v.shape[1] // BLOCK_FRAMES * BLOCK_FRAMES
        return v[:, :n].unflatten(1, (-1, BLOCK_FRAMES)).mean(2)

    def frame_speeds(self, p: torch.Tensor) -> torch.Tensor:
        """p (B, T, 22, 3) metres -> (B, T - RHYTHM_SMOOTH_FRAMES, 4) part_speeds frame by frame, each
        a moving average over RHYTHM_SMOOTH_FRAMES frames (still joints differentiable)."""
        return self.part_speeds(p, eps=1e-12).unfold(1, RHYTHM_SMOOTH_FRAMES, 1).mean(-1)

    def rhythm_term(self, gen: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
        """gen, true (B, T, 22, 3) metres, the same frames and music -> scalar: 1 - the Pearson r
        between the free run's part speeds and the dancer's, frame by frame over the scored frames,
        averaged over rows and the parts whose speed the dancer varies (a still part has no pulse
        to match). The speed term's per-second means cannot tell a dance on the
        beat from one at its own rate; the dancers' speeds pulse with the beat (a step, a bounce),
        so only a free run whose pulses fall where the dancer's do correlates. A correlation, not
        a difference: it asks for the rhythm and its phase, not a copy of the dancer's amplitude
        (which a mean-squared error would shrink towards the average of the dances it might be)."""
        g, t = self.frame_speeds(gen), self.frame_speeds(true)
        r, t_power = _pearson(g, t)
        pulsing = (t_power > RHYTHM_STILL_M2PS2 * t.shape[1]).to(r.dtype)
        return ((1.0 - r) * pulsing).sum() / pulsing.sum().clamp_min(1.0)

    def phase_term(self, gen: torch.Tensor, true: torch.Tensor, heard: torch.Tensor) -> torch.Tensor:
        """gen, true (B, T, 22, 3) metres, the same frames and music; heard (B, T, F) the features the
        free run heard at those frames (normalised) -> scalar: 1 - the Pearson r, over PHASE_BINS
        phases of the beat, between the two runs' beat-synchronous speed profiles, averaged over the
        rows that heard at least PHASE_MIN_BEATS beats and the parts whose profile the dancer varies.

        A profile is each part's frame speed averaged with von Mises weights around each bin's phase,
        the weights scaled by the tracker's confidence (|(beat_sin, beat_cos)|: no beat, no weight).
        Why beside the rhythm term: a frame-by-frame correlation is mostly the draws' jitter and the
        swell of a phrase; the profile keeps only what returns at the same phase every beat, which is
        what a beat-alignment score counts. The heard phase, not an annotation: any dataset has it."""
        g, t = self.frame_speeds(gen), self.frame_speeds(true)  # (B, T - RHYTHM_SMOOTH_FRAMES, 4)
        n = g.shape[1]
        # frame_speeds' j spans frames j..j + RHYTHM_SMOOTH_FRAMES: the phase of its middle frame
        mid = heard[:, RHYTHM_SMOOTH_FRAMES // 2 + 1:RHYTHM_SMOOTH_FRAMES // 2 + 1 + n]
        s, c = mid[..., self.beat_columns[0]], mid[..., self.beat_columns[1]]
        confidence = (s.square() + c.square()).sqrt()  # (B, n)
        angle = torch.atan2(s, c)
        centres = torch.arange(PHASE_BINS, device=gen.device, dtype=gen.dtype) * (2 * np.pi / PHASE_BINS)
        w = torch.exp(PHASE_KAPPA * (torch.cos(angle.unsqueeze(-1) - centres) - 1.0)) * confidence.unsqueeze(-1)  # (B, n, K)
        mass = w.sum(1)  # (B, K)
        g_prof = torch.einsum("bnk,bnp->bkp", w, g) / mass.unsqueeze(-1).clamp_min(1e-9)  # (B, K, 4)
        t_prof = torch.einsum("bnk,bnp->bkp", w, t) / mass.unsqueeze(-1).clamp_min(1e-9)
        r, t_power = _pearson(g_prof, t_prof)
        step = torch.atan2(torch.sin(angle[:, 1:] - angle[:, :-1]), torch.cos(angle[:, 1:] - angle[:, :-1]))
        heard_beats = (step.abs() * confidence[:, 1:]).sum(1) / (2 * np.pi)  # (B,) beats, confidence-weighted
        counts = ((t_power > RHYTHM_STILL_M2PS2 * PHASE_BINS) & (heard_beats >= PHASE_MIN_BEATS).unsqueeze(-1)).to(r.dtype)
        return ((1.0 - r) * counts).sum() / counts.sum().clamp_min(1.0)

    def still_term(self, gen: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
        """gen, true (B, T, 22, 3) metres, the free run on silence or noise and the dancer's own
        motion over the same frames (danced to its music) -> scalar: the mean over rows and seconds
        of relu(log(still x the dancer's mean joint speed) - log(the free run's in that second))^2,
        SPEED_FLOOR_MPS inside both logs as in the speed term. 0 for any second at or above the floor."""
        floor = self.still * self.part_speeds(true)[..., EVERY_JOINT].mean(1, keepdim=True)  # (B, 1) m/s
        got = self.speeds(gen)[..., EVERY_JOINT]  # (B, seconds) m/s
        return torch.relu(torch.log(floor + SPEED_FLOOR_MPS) - torch.log(got + SPEED_FLOOR_MPS)).square().mean()

    def body_excess(self, p: torch.Tensor) -> torch.Tensor:
        """p (..., 22, 3) metres -> (..., 6): how far each body measure is outside [lo, hi] (0 inside)."""
        root = p[..., INDEX["root"], :]
        d = (p[..., self.dist, :] - root.unsqueeze(-2)).norm(dim=-1)
        spine = p[..., INDEX["neck"], :] - root
        up = spine[..., 2] / spine.norm(dim=-1).clamp_min(1e-6)
        m = torch.cat([d, up.unsqueeze(-1)], dim=-1)
        return torch.relu(self.lo - m) + torch.relu(m - self.hi)

    def range_excess(self, p: torch.Tensor) -> torch.Tensor:
        """p (..., 22, 3) metres -> (..., 66): how far each coordinate is outside the training range
        (0 inside), the engine's other rule (engine.loop.range_bounds_m, here without its margin)."""
        flat = p.flatten(-2)
        return torch.relu(self.pose_min - flat) + torch.relu(flat - (self.pose_min + self.span))

    def __call__(self, anchor: torch.Tensor, drawn: torch.Tensor, true_from: torch.Tensor,
                 timed: torch.Tensor | None = None, heard: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """anchor (B, 66) and drawn (B, T, 66) the free run's units (free_run's outputs), true_from
        (B, T + 1, 66) the true poses of the same frames -> (speed term, body term), scalars: the
        mean squared log ratio of the per-second part speeds, and per frame the mean summed excess
        of the body measures and of the coordinates over their training ranges. timed (B,) bool:
        the rows whose true poses were danced to what the free run heard (default all); only they
        have a speed to keep (silence and noise have no recorded dance), every row has a body; with
        `still` > 0 the other rows' still_term is added to the speed term. heard (B, T + 1, F): the
        features heard at those frames, for the phase term (with `phase` > 0; without heard it is 0)."""
        gen = self.metres(torch.cat([anchor.unsqueeze(1), drawn], dim=1))
        excess = self.body_excess(gen[:, 1:]).sum(-1) + self.range_excess(gen[:, 1:]).sum(-1)
        if timed is None:
            timed = torch.ones(gen.shape[0], dtype=torch.bool, device=gen.device)
        still = (self.still_term(gen[~timed], self.metres(true_from[~timed])) if self.still > 0 and not bool(timed.all())
                 else gen.new_zeros(()))
        if not bool(timed.any()):
            return still, excess.mean()
        true = self.metres(true_from[timed])
        log_ratio = torch.log(self.speeds(gen[timed]) + SPEED_FLOOR_MPS) - torch.log(self.speeds(true) + SPEED_FLOOR_MPS)
        speed = (log_ratio ** 2).mean()
        if self.rhythm > 0:
            speed = speed + self.rhythm * self.rhythm_term(gen[timed], true)
        if self.phase > 0 and heard is not None:
            speed = speed + self.phase * self.phase_term(gen[timed], true, heard[timed])
        return speed + still, excess.mean()


def free_run_terms(model: MDRNN, x: torch.Tensor, score: FreeRunScore, frames: int, lead: int = 0,
                   generator_start: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """One update's free run: from a random start frame (at least WARMUP_FRAMES in, leaving
    lead + frames true frames after it; drawn from torch's global generator unless generator_start
    is given), `lead` unscored frames then `frames` scored, on the skeleton as the engine runs ->
    score's (speed term, body term).
    x (B, T, 66 + F) the window's clean inputs, normalised."""
    T = x.shape[1]
    latest = T - lead - frames - 1
    if latest < WARMUP_FRAMES:
        raise ValueError(f"windows of {T} frames are too short for a free run of {lead} + {frames} frames")
    start = generator_start if generator_start is not None else int(torch.randint(WARMUP_FRAMES, latest + 1, ()))
    anchor, drawn = free_run(model, x, start, frames, lead=lead, lock=(score.span, score.pose_min))
    frames_x = x[:, start + lead:start + lead + frames + 1]
    return score(anchor, drawn, frames_x[..., :POSE_DIM], heard=frames_x[..., POSE_DIM:])


class FreeRunPool:
    """Free runs that carry on across updates, for `--free-run-minutes M`: `rows` dancers, each
    dancing alone through a training recording (looped, as `dancer evaluate` loops the music), each
    update taking up where its last left off, until after M minutes of its own dancing (or, with
    probability RESTART_P per update, sooner, so the ages stay spread) it is put back at a true
    moment. Why: a window's free run reaches at most its length (10 s at --seq-len 300); a model
    trained there falls minutes later (measured: a median of 173 s), from states no window holds,
    and then stays fallen. Here the loss meets the model's own state at every age, fallen ones
    included, and the body and range terms pull it back from there.

    With `hear_other` P (`--free-run-hear`), a restarted dancer goes on, with probability P, to
    something other than its own music, each alike likely: another training recording's song (its
    speed is then scored against that recording's dancer), or one of `sounds` (silence, noise), with
    no recorded dance to it, so only its body and place are scored. Why: a pool that only ever
    hears the training songs keeps the bare model up on music, yet in silence it still fell within
    seconds in 6 of 9 ten-minute runs (models/default.md): silence and noise are inputs it never
    heard in a free run.

    frames: each training recording's model inputs (T_r, 66 + F) float32, normalised. sounds:
    (T_s, F) normalised feature tracks with no dance to them (looped)."""

    RESTART_P = 0.02

    def __init__(self, frames: list[np.ndarray], rows: int, max_minutes: float, device=None,
                 sounds: list[np.ndarray] = (), hear_other: float = 0.0, switch: float = 0.0):
        self.seqs = [torch.as_tensor(f, device=device) for f in frames]
        self.switch = switch
        self.sounds = [torch.as_tensor(s, device=device) for s in sounds]
        self.hear_other = hear_other
        self.rows, self.max_frames = rows, int(max_minutes * 60 * FPS)
        self.rec = torch.zeros(rows, dtype=torch.long)  # the recording whose song (and dance) it hears
        self.sound = torch.full((rows,), -1)  # -1: that song; k: sounds[k] instead (no dance to it)
        self.pos = torch.zeros(rows, dtype=torch.long)  # the next frame each dancer hears
        self.age = torch.full((rows,), self.max_frames)  # frames danced alone; at the maximum: restart
        self.state, self.pose, self.bones = None, None, None

    def _inputs(self, n: int) -> torch.Tensor:
        """(rows, n, 66 + F): each dancer's recording from its position on, looped, with a sound's
        features in place of the song's where it hears one."""
        ahead = torch.arange(n)
        x = torch.stack([self.seqs[int(r)][(p + ahead) % len(self.seqs[int(r)])] for r, p in zip(self.rec, self.pos)])
        for row in torch.nonzero(self.sound >= 0)[:, 0]:
            track = self.sounds[int(self.sound[row])]
            x[row, :, POSE_DIM:] = track[(self.pos[row] + ahead) % len(track)]
        return x

    def _hear_other(self, idx: torch.Tensor) -> None:
        """Each restarted dancer in idx, with probability hear_other: another recording's song from a
        random frame of it, or one of the sounds."""
        choices = (len(self.seqs) > 1) + len(self.sounds)
        for row in idx[torch.rand(len(idx)) < self.hear_other] if choices else ():
            pick = int(torch.randint(choices, ()))
            if pick < len(self.sounds):
                self.sound[row] = pick
                continue
            self._to_other_song(row)

    def _to_other_song(self, row) -> None:
        """Dancer `row` hears another training recording's song from a random frame of it."""
        others = [r for r in range(len(self.seqs)) if r != int(self.rec[row])]
        self.rec[row] = others[int(torch.randint(len(others), ()))]
        self.pos[row] = int(torch.randint(len(self.seqs[int(self.rec[row])]), ()))

    def _switch_songs(self) -> None:
        """Each dancer on a training song, with probability `switch`: another recording's song from a
        random frame of it, the dancer's state, pose and skeleton kept."""
        if self.switch <= 0 or len(self.seqs) < 2:
            return
        for row in torch.nonzero((torch.rand(self.rows) < self.switch) & (self.sound < 0))[:, 0]:
            self._to_other_song(row)

    def _restart(self, model: MDRNN, which: torch.Tensor) -> None:
        """Put the dancers flagged in `which` (rows,) bool back at a random true moment, their
        state warmed up on WARMUP_FRAMES true frames before it; then some go on to other music."""
        idx = torch.nonzero(which)[:, 0]
        self.rec[idx] = torch.randint(len(self.seqs), (len(idx),))
        self.pos[idx] = torch.stack([torch.randint(WARMUP_FRAMES, len(self.seqs[int(r)]), ()) for r in self.rec[idx]])
        warm = torch.stack([self.seqs[int(r)][int(p) - WARMUP_FRAMES:int(p)] for r, p in zip(self.rec[idx], self.pos[idx])])
        with torch.no_grad():
            _, _, _, state = model(warm)
        true = torch.stack([self.seqs[int(r)][int(p), :POSE_DIM] for r, p in zip(self.rec[idx], self.pos[idx])])
        if self.state is None:
            self.state = [(h.new_zeros(self.rows, h.shape[1]), c.new_zeros(self.rows, c.shape[1])) for h, c in state]
            self.pose, self.bones = true.new_zeros(self.rows, POSE_DIM), true.new_zeros(self.rows, POSE_DIM)
        for (h, c), (h1, c1) in zip(self.state, state):
            h[idx], c[idx] = h1, c1
        self.pose[idx], self.bones[idx] = true, true
        self.age[idx] = 0
        self.sound[idx] = -1
        self._hear_other(idx)

    def terms(self, model: MDRNN, score: FreeRunScore, frames: int, lead: int,
              chunk: int = CHUNK_FRAMES) -> tuple[torch.Tensor, torch.Tensor]:
        """Every dancer on: `lead` frames unscored, then `frames` scored -> score's (speed term,
        body term); the dancers keep their new state, pose and place for the next update."""
        done = (self.age >= self.max_frames) | (torch.rand(self.rows) < self.RESTART_P)
        if bool(done.any()):
            self._restart(model, done)
        self._switch_songs()  # after the restarts: a dancer switched mid-dance has a state of its own
        x = self._inputs(lead + frames + 1)  # features heard, and the true poses for the speed term
        anchor, drawn, state, pose = roll(model, x[..., POSE_DIM:], self.state, self.pose, lead, frames,
                                          lambda p: lock_to_bones(p, self.bones, score.span, score.pose_min), chunk)
        self.state = [(h.detach(), c.detach()) for h, c in state]
        self.pose = pose.detach()
        self.pos += lead + frames
        self.age += lead + frames
        scored = x[:, lead:lead + frames + 1]
        return score(anchor, drawn, scored[..., :POSE_DIM], (self.sound < 0).to(anchor.device), scored[..., POSE_DIM:])


def pool_sounds(feature_norm: list[dict], names, seconds: float = NOISE_SECONDS) -> list[np.ndarray]:
    """The sounds a pool dancer may hear instead of music, normalised for the model: silence
    (1, F) and white noise (seconds * FPS, F), the noise drawn with TRAIN_NOISE_SEED, not the
    seed of `dancer evaluate`'s noise condition. names: the model's feature names."""
    from engine.features import VALID_FROM_J, extract
    from engine.music import make_stimulus
    from engine.normalise import apply_feature_norm

    silence = np.zeros((1, len(names)))  # what engine.features.extract gives for zeros
    warm_s = VALID_FROM_J / FPS + 1.0  # the rows before VALID_FROM_J cover silence too: dropped
    noise = extract(make_stimulus("noise", seconds + warm_s, seed=TRAIN_NOISE_SEED), SAMPLE_RATE, names=names)
    noise = noise[VALID_FROM_J:VALID_FROM_J + int(seconds * FPS)]
    return [apply_feature_norm(f, feature_norm).astype(np.float32) for f in (silence, noise)]
