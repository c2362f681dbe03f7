"""`dancer synth-data`: a synthetic dance dataset in which the music demonstrably shapes the movement.

Layout (docs/contract.md "Dataset folder"): DIR/manifest.json, DIR/motion/ID.npy float32
(T, 22, 3) metres root-centred 30 Hz, DIR/audio/NAME.wav (44.1 kHz, 16-bit) for every stimulus of
engine.music, including `unseen` and `noise` (not danced to; for evaluation).

How a recording is made (one dancer, one stimulus, one take):

1. Features: `engine.features.extract` on the wav *as written* (so DIR/features computed later by
   export/data/dataset.py are the same numbers), aligned to the motion frames with `align_to_frames`.
2. Drives (0..1), each a *lagged causal* response to one feature, as a body responds (Burger et al.
   2013): the normalised feature delayed by `lag_s`, then a first-order low-pass with `tau_s`, so
   the dancer reacts within a few hundred ms and then keeps the new energy.
   - pulse clarity -> `body` drive: whole-body movement (steps, torso, arm swing size);
   - flux_high (3200-6400 Hz) -> `hand` drive: head and hand movement (size and a double-time swing);
   - flux_low (50-100 Hz) -> `bounce` drive: knee-bend bounce depth.
   Flux is normalised as log10(flux + 1e-4) between fixed reference levels (5th-95th percentiles
   over the training stimuli, manifest "drive_ranges").
3. Step phase: a phase oscillator at the dancer's own tempo that is pulled to the music's beat
   with a strength proportional to the `body` drive (Kuramoto coupling). With a clear pulse the
   steps and bounces lock to the beat (bounce lowest on the beat); without one the phase wanders.
4. Joint angles from the phase and drives, each dancer with its own style (amplitudes, preferred
   arm, phase habits, lean), each take with its own slow random variation; forward kinematics on
   the fixed skeleton of engine.skeleton (bone lengths exactly constant).
5. Floor: the world root height is chosen per frame so that the lowest foot joint is on the floor
   (a smooth soft-min, so feet never go below z = 0 and the motion stays smooth); the file is
   then root-centred.

The true couplings (feature, measure, joints, strength, lag, measured r) go in the manifest;
the measures are the functions of export/measures.py, so evaluation reuses them.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import soundfile as sf
from scipy import signal
from tqdm import tqdm

from engine import music
from engine.contract import AUDIO_DIR, FPS, JOINTS, MANIFEST_NAME, MOTION_DIR, N_JOINTS, SAMPLE_RATE, SPLITS
from engine.errors import UsageError
from engine.skeleton import FK_ORDER, FOOT_JOINTS, PARENTS, bone_offsets
from export import measures

DATASET_VERSION = "synth-v1"
SOFTMIN_M = 0.004  # metres: soft-min temperature of the floor contact (feet at most ~7 mm above z = 0)
PC_RANGE = (0.15, 0.80)  # pulse clarity mapped to 0..1 between these (noise ~0.15, clear beat ~0.8-0.9)
FLUX_LOW_RANGE_LOG10 = (-0.8, 1.9)  # log10(flux_low + 1e-4) mapped to 0..1 between these
FLUX_HIGH_RANGE_LOG10 = (-1.0, 1.5)  # log10(flux_high + 1e-4) mapped to 0..1 between these
COUPLING_LAG_S = 0.3  # seconds: reaction delay of every drive
COUPLING_TAU_S = 0.5  # seconds: low-pass time constant of every drive (then the body keeps the energy)
BEAT_PULL_RAD_S = 8.0  # rad/s: phase pull to the beat at full pulse clarity
N_TEST = 2

# Coupling table: drive name, feature, measure(s), joints moved, strength (gain of the drive on
# the movement amplitude: amplitude = base + strength * drive).
COUPLINGS = (
    {"drive": "body", "feature": "pulse_clarity", "measure": "body_speed", "joints": list(JOINTS), "strength": 0.8},
    {"drive": "hand", "feature": "flux_high", "measure": "hand_speed", "joints": ["l_hand", "r_hand", "l_wrist", "r_wrist"], "strength": 0.9},
    {"drive": "hand", "feature": "flux_high", "measure": "head_speed", "joints": ["head"], "strength": 0.9},
    {"drive": "bounce", "feature": "flux_low", "measure": "root_bounce", "joints": ["root"], "strength": 0.9},
)
DRIVE_BASE = {"body": 0.2, "hand": 0.1, "bounce": 0.1}


# ---------------------------------------------------------------- features and drives


def stimulus_features(audio: np.ndarray, n_frames: int) -> np.ndarray:
    """(N,) 44.1 kHz audio -> (n_frames, 3) raw features aligned to motion frames (engine.features)."""
    from engine import features

    return features.align_to_frames(features.extract(audio, SAMPLE_RATE), n_frames)


def drive_ranges() -> dict[str, tuple[float, float]]:
    """Reference range per feature, in the correlated form (pc raw, flux log10). Fixed constants (the
    5th-95th percentiles over the six training stimuli at seed 0), so a dancer's response to a
    piece does not depend on which other stimuli a dataset holds."""
    return {"pulse_clarity": PC_RANGE, "flux_low": FLUX_LOW_RANGE_LOG10, "flux_high": FLUX_HIGH_RANGE_LOG10}


def lagged_response(x: np.ndarray, lag_s: float = COUPLING_LAG_S, tau_s: float = COUPLING_TAU_S, fps: float = FPS) -> np.ndarray:
    """Causal: x delayed by lag_s (first value held), then a one-pole low-pass with time constant tau_s."""
    lag = int(round(lag_s * fps))
    delayed = np.concatenate([np.full(lag, x[0]), x[: len(x) - lag]]) if lag else x
    a = np.exp(-1.0 / (tau_s * fps))
    y, _ = signal.lfilter([1 - a], [1, -a], delayed, zi=[a * delayed[0]])
    return y


def drives(features: np.ndarray, ranges: dict) -> dict[str, np.ndarray]:
    """(T, 3) raw features -> {"body", "hand", "bounce"}: (T,) in 0..1, lagged and smoothed."""
    out = {}
    for c in COUPLINGS:
        if c["drive"] in out:
            continue
        lo, hi = ranges[c["feature"]]
        x = np.clip((measures.feature_series(features, c["feature"]) - lo) / (hi - lo), 0.0, 1.0)
        out[c["drive"]] = np.clip(lagged_response(x), 0.0, 1.0)
    return out


# ---------------------------------------------------------------- kinematics


def _rot(pitch: np.ndarray, roll: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Rz(yaw) @ Ry(roll) @ Rx(pitch), each angle (T,) radians -> (T, 3, 3).

    Pitch about X moves a hanging limb forward (+Y); roll about Y moves it to -X (the left side).
    """
    cp, sp, cr, sr, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll), np.cos(yaw), np.sin(yaw)
    r = np.empty(pitch.shape + (3, 3))
    r[:, 0, 0] = cy * cr
    r[:, 0, 1] = cy * sr * sp - sy * cp
    r[:, 0, 2] = cy * sr * cp + sy * sp
    r[:, 1, 0] = sy * cr
    r[:, 1, 1] = sy * sr * sp + cy * cp
    r[:, 1, 2] = sy * sr * cp - cy * sp
    r[:, 2, 0] = -sr
    r[:, 2, 1] = cr * sp
    r[:, 2, 2] = cr * cp
    return r


def forward_kinematics(angles: dict[str, tuple], n_frames: int, offsets: np.ndarray | None = None) -> np.ndarray:
    """Bone-rotation FK. angles: joint name -> (pitch, roll, yaw) arrays (T,) of the bone ending at that
    joint (for the root: the whole body's orientation); missing joints keep the rest direction.

    Returns (T, 22, 3) metres with the root at the origin. Bone lengths equal those of `offsets`.
    """
    offsets = bone_offsets() if offsets is None else offsets
    zero = np.zeros(n_frames)
    glob = np.empty((N_JOINTS, n_frames, 3, 3))
    pos = np.zeros((n_frames, N_JOINTS, 3))
    for j in FK_ORDER:
        p, r, y = angles.get(JOINTS[j], (zero, zero, zero))
        local = _rot(np.broadcast_to(p, (n_frames,)), np.broadcast_to(r, (n_frames,)), np.broadcast_to(y, (n_frames,)))
        parent = PARENTS[j]
        if parent < 0:
            glob[j] = local
            continue
        glob[j] = glob[parent] @ local
        pos[:, j] = pos[:, parent] + glob[j] @ offsets[j]
    return pos


def ou_walk(rng: np.random.Generator, n: int, tau_s: float, sd: float) -> np.ndarray:
    """Smooth random wander: an Ornstein-Uhlenbeck process (T,) with stationary std sd."""
    a = np.exp(-1.0 / (tau_s * FPS))
    w = rng.standard_normal(n) * sd * np.sqrt(1 - a * a)
    y, _ = signal.lfilter([1.0], [1, -a], w, zi=[rng.standard_normal() * sd * a])
    return signal.lfilter([1 - 0.8], [1, -0.8], y)  # a touch more smoothing: no frame-scale jitter


def dancer_style(dancer: int, seed: int) -> dict:
    """A dancer's habits, fixed for all its takes."""
    rng = np.random.default_rng([seed, 1000 + dancer])
    pref = rng.uniform(0.6, 1.0)
    left_pref = bool(rng.integers(0, 2))
    return {
        "tempo_ratio": float(rng.uniform(0.9, 1.1)),  # own tempo relative to the beat (or 100 BPM when none)
        "arm_gain": float(rng.uniform(0.8, 1.2)),
        "arm_l": pref if left_pref else 1.0, "arm_r": 1.0 if left_pref else pref,
        "leg_gain": float(rng.uniform(0.8, 1.2)),
        "head_gain": float(rng.uniform(0.8, 1.2)),
        "bounce_gain": float(rng.uniform(0.85, 1.15)),
        "arm_phase": float(rng.uniform(-np.pi, np.pi)),
        "head_phase": float(rng.uniform(-np.pi, np.pi)),
        "lean": float(rng.uniform(0.0, 0.12)),
        "abduction": float(rng.uniform(0.15, 0.4)),
        "elbow": float(rng.uniform(0.2, 0.6)),
    }


def step_phase(body: np.ndarray, tempo_bpm: float | None, style: dict, rng: np.random.Generator) -> np.ndarray:
    """Beat phase (T,) radians; phase 0 mod 2 pi = on the beat once locked."""
    n = len(body)
    beat_hz = (tempo_bpm or 100.0) / 60.0
    free_w = 2 * np.pi * beat_hz * style["tempo_ratio"] * (1.0 + ou_walk(rng, n, 4.0, 0.06))
    pull = BEAT_PULL_RAD_S * body if tempo_bpm else np.zeros(n)
    beat_w = 2 * np.pi * beat_hz
    dt = 1.0 / FPS
    phi = np.empty(n)
    ph = rng.uniform(0, 2 * np.pi)
    for t in range(n):  # Euler, 1800 steps: cheap next to everything else
        phi[t] = ph
        ph += dt * (free_w[t] + pull[t] * np.sin(beat_w * t * dt - ph))
    return phi


def dance(feats: np.ndarray, tempo_bpm: float | None, style: dict, ranges: dict, rng: np.random.Generator,
          phase: np.ndarray | None = None, bar_phase: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One take. feats (T, 3) raw aligned features. Returns (world motion (T, 22, 3), root-centred (T, 22, 3)).

    phase, bar_phase (T,) radians: version 2's beat-locked step phase (0 mod 2 pi on the dancer's
    beat) and bar phase (export/data/synth_v2.py); None: version 1's own oscillator and no bar sway.
    With `phase`, style["arm_ratio"] (1 or 0.5) is how many arm swings the dancer makes a bounce."""
    n = len(feats)
    d = drives(feats, ranges)
    gain = {c["drive"]: c["strength"] for c in COUPLINGS}
    body = DRIVE_BASE["body"] + gain["body"] * d["body"] * (1 + ou_walk(rng, n, 6.0, 0.08))
    hand = DRIVE_BASE["hand"] + gain["hand"] * d["hand"] * (1 + ou_walk(rng, n, 6.0, 0.08))
    bounce = DRIVE_BASE["bounce"] + gain["bounce"] * d["bounce"] * (1 + ou_walk(rng, n, 6.0, 0.08))
    phi = step_phase(d["body"], tempo_bpm, style, rng) if phase is None else phase
    half = phi / 2  # one step cycle = two beats (left step, right step)
    arm = phi if phase is None else phi * style["arm_ratio"]  # the arms' own beat (slow arms: 0.5)
    s = style
    ang: dict[str, tuple] = {}
    z = np.zeros(n)

    # Whole body: slow turning, side sway with the steps.
    sway = 0.0 if bar_phase is None else s["bar_sway"] * body * np.sin(bar_phase)  # a sway over the bar
    ang["root"] = (z, 0.08 * body * np.sin(half) + sway, ou_walk(rng, n, 8.0, 0.35) + 0.3 * body * np.sin(half + 0.5))
    ang["t10"] = (s["lean"] + 0.15 * body * np.sin(phi), 0.12 * body * np.sin(half + 1.0), 0.3 * body * np.sin(half))
    ang["neck"] = (0.03 * body * np.sin(phi + 0.5), z, z)
    # Head: nods, bigger and doubled in time with high-band activity.
    ang["head"] = (s["head_gain"] * (0.10 * body * np.sin(phi + s["head_phase"]) + 0.12 * hand * np.sin(2 * phi + s["head_phase"])),
                   0.1 * hand * np.sin(phi), 0.15 * hand * np.sin(half))
    # Arms: swing with the body, plus a double-time swing and raise driven by high-band flux.
    for side, sign in (("l", 1.0), ("r", -1.0)):
        pref = s["arm_gain"] * s[f"arm_{side}"]
        off = s["arm_phase"] + (0.0 if side == "l" else np.pi)
        swing = pref * (0.12 * body * np.sin(half + off) + 0.3 * hand * np.sin(arm + off) + 0.06 * hand * np.sin(2 * arm + off))
        raise_ = s["abduction"] + pref * (0.05 * body + 0.6 * hand * (0.5 + 0.5 * np.sin(half + off)))
        ang[f"{side}_shoulder"] = (z, sign * 0.05 * hand * np.sin(2 * phi), z)
        ang[f"{side}_elbow"] = (swing, sign * raise_, z)
        ang[f"{side}_wrist"] = (s["elbow"] + pref * (0.1 * body + 0.5 * hand) * (0.5 + 0.5 * np.sin(phi + off + 1.0)), z, z)
        ang[f"{side}_hand"] = (pref * 0.2 * hand * np.sin(2 * arm + off + 2.0), z, z)
    # Legs: alternating steps (size from the pulse) and a knee-bend bounce, deepest on the beat.
    flex = s["bounce_gain"] * 0.25 * bounce * (0.5 + 0.5 * np.cos(phi))
    for side, ph in (("l", 0.0), ("r", np.pi)):
        lift = s["leg_gain"] * 0.5 * body * np.maximum(0.0, np.sin(half + ph)) ** 2
        ang[f"{side}_knee"] = (flex + lift, z, z)  # thigh: hip flexion
        ang[f"{side}_ankle"] = (-2.0 * flex - 1.6 * lift, z, z)  # shank: knee bend
        ang[f"{side}_foot"] = (flex + 0.6 * lift, z, z)  # foot: keep the sole near level
        ang[f"{side}_toe"] = (z, z, z)

    local = forward_kinematics(ang, n)
    # Floor: lowest foot joint on z = 0 through a soft-min (never below: softmin <= min).
    fz = local[:, list(FOOT_JOINTS), 2]
    softmin = -SOFTMIN_M * np.log(np.sum(np.exp(-(fz - fz.min(axis=1, keepdims=True)) / SOFTMIN_M), axis=1)) + fz.min(axis=1)
    world = local.copy()
    world[:, :, 2] -= softmin[:, None]
    return world, local


# ---------------------------------------------------------------- dataset


def _splits(ids: list[tuple[str, str]], rng: np.random.Generator) -> dict[str, str]:
    """ids: (recording id, stimulus). Two test recordings (a clear-beat and a beatless stimulus, when
    both exist), then about 10 % of the rest for validation, the others for training."""
    out: dict[str, str] = {}
    n = len(ids)
    n_test = max(0, min(N_TEST, n - 2))
    beat = [i for i, s in ids if music.STIMULI[s]["tempo_bpm"]]
    nobeat = [i for i, s in ids if not music.STIMULI[s]["tempo_bpm"]]
    picks: list[str] = []
    if n_test >= 1:
        picks.append((beat or nobeat)[-1])
    if n_test >= 2:
        pool = [i for i in (nobeat if beat else beat) or [i for i, _ in ids] if i not in picks]
        if not pool:
            pool = [i for i, _ in ids if i not in picks]
        picks.append(pool[len(pool) // 2])
    for i in picks:
        out[i] = "test"
    rest = [i for i, _ in ids if i not in out]
    n_val = max(1, int(round(0.1 * len(rest)))) if len(rest) >= 2 else 0
    for k, idx in enumerate(rng.permutation(len(rest))):
        out[rest[idx]] = "val" if k < n_val else "train"
    return out


def _write_wav(path: Path, audio: np.ndarray) -> np.ndarray:
    """Write 16-bit 44.1 kHz; return the audio as read back (what dataset loaders will see)."""
    sf.write(str(path), audio, SAMPLE_RATE, subtype="PCM_16")
    back, _ = sf.read(str(path), dtype="float64", always_2d=False)
    return back


def coupling_summary(per_coupling: dict[int, list[float]]) -> list[dict]:
    """The manifest's "couplings": each of COUPLINGS with its settings and the r measured over the
    recordings (per_coupling: COUPLINGS index -> r of each recording)."""
    couplings = []
    for i, c in enumerate(COUPLINGS):
        r = np.array(per_coupling[i])
        couplings.append({
            "feature": c["feature"], "measure": c["measure"], "joints": c["joints"], "drive": c["drive"],
            "strength": c["strength"], "base": DRIVE_BASE[c["drive"]], "lag_s": COUPLING_LAG_S, "tau_s": COUPLING_TAU_S,
            "measured_r_mean": round(float(r.mean()), 4), "measured_r_min": round(float(r.min()), 4),
            "measured_r_max": round(float(r.max()), 4),
            "how": "amplitude = base + strength * drive; drive = lowpass(tau_s)(delay(lag_s)(normalised feature)); "
                   "r = export.measures.coupling_r(motion, features, measure, feature, lag_s=lag_s)",
        })
    return couplings


def measured_couplings(motion: np.ndarray, feats: np.ndarray) -> list[float]:
    """r of each of COUPLINGS in one recording (export/measures.py, at the couplings' lag)."""
    return [measures.coupling_r(motion, feats, c["measure"], c["feature"], FPS, lag_s=COUPLING_LAG_S) for c in COUPLINGS]


def write_dataset(out_dir, seed: int = 0, seconds: float = 60.0, dancers: int = 3, takes: int = 3,
                  stimuli: list[str] | None = None, progress: bool = True) -> Path:
    """Write the dataset folder and return its path (see the module docstring)."""
    out = Path(out_dir)
    stimuli = list(music.TRAINING_STIMULI if stimuli is None else stimuli)
    for s in stimuli:
        if s not in music.STIMULI or not music.STIMULI[s]["in_training"]:
            raise UsageError(f"{s!r} is not a training stimulus; choose from {', '.join(music.TRAINING_STIMULI)}")
    if dancers < 1 or takes < 1 or not seconds >= 1.0:
        raise UsageError(f"need dancers >= 1, takes >= 1 and seconds >= 1, got {dancers}, {takes}, {seconds}")
    try:
        (out / MOTION_DIR).mkdir(parents=True, exist_ok=True)
        (out / AUDIO_DIR).mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise UsageError(f"cannot write the dataset to {out}: {exc.strerror or exc}") from None

    n_frames = int(round(seconds * FPS))
    audio_feats: dict[str, np.ndarray] = {}
    for name in tqdm(list(music.STIMULI), desc="music + features", disable=not progress, leave=False):
        audio = _write_wav(out / AUDIO_DIR / f"{name}.wav", music.make_stimulus(name, seconds, seed))
        if name in stimuli:
            audio_feats[name] = stimulus_features(audio, n_frames)
    ranges = drive_ranges()

    jobs = [(d, s, k) for d in range(1, dancers + 1) for s in stimuli for k in range(1, takes + 1)]
    ids = [(f"d{d}_{s}_t{k}", s) for d, s, k in jobs]
    split = _splits(ids, np.random.default_rng([seed, 7]))
    recordings, per_coupling = [], {i: [] for i in range(len(COUPLINGS))}
    for (d, s, k), (rid, _) in tqdm(list(zip(jobs, ids)), desc="dancing", disable=not progress):
        rng = np.random.default_rng([seed, d, k, sum(map(ord, s))])
        _, motion = dance(audio_feats[s], music.STIMULI[s]["tempo_bpm"], dancer_style(d, seed), ranges, rng)
        np.save(out / MOTION_DIR / f"{rid}.npy", motion.astype(np.float32))
        rs = {}
        for i, (c, r) in enumerate(zip(COUPLINGS, measured_couplings(motion, audio_feats[s]))):
            rs[f"{c['measure']}~{c['feature']}"] = round(r, 4)
            per_coupling[i].append(r)
        recordings.append({"id": rid, "motion": f"{MOTION_DIR}/{rid}.npy", "audio": f"{AUDIO_DIR}/{s}.wav",
                           "dancer": f"d{d}", "stimulus": s, "take": k, "split": split[rid],
                           "frames": n_frames, "coupling_r": rs})

    couplings = coupling_summary(per_coupling)
    manifest = {
        "id": f"{DATASET_VERSION}-seed{seed}-{dancers}x{len(stimuli)}x{takes}-{seconds:g}s",
        "seed": seed, "fps": FPS, "joints": list(JOINTS), "sample_rate": SAMPLE_RATE,
        "seconds": seconds, "generator": "export/data/synth.py",
        "recordings": recordings,
        "splits": {k: sum(1 for r in recordings if r["split"] == k) for k in SPLITS},
        "couplings": couplings,
        "beat_locking": {"feature": "pulse_clarity", "pull_rad_s": BEAT_PULL_RAD_S,
                         "description": "step phase pulled to the beat with strength pull_rad_s * body drive; "
                                        "bounce deepest (root_height minimum) on the beat when locked"},
        "drive_ranges": {k: list(v) for k, v in ranges.items()},
        "stimuli": {name: {"audio": f"{AUDIO_DIR}/{name}.wav", "description": spec["description"],
                           "tempo_bpm": spec["tempo_bpm"], "key": spec["key"], "beat": spec["beat"],
                           "in_training": name in stimuli}
                    for name, spec in music.STIMULI.items()},
    }
    (out / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="dataset folder to write")
    parser.add_argument("--version", type=int, choices=(1, 2), default=2,
                        help="2 (default): songs rendered from MIDI at 60-180 BPM, dancers on the beat "
                             "(export/data/synth_v2.py); 1: the four-tempo set of synthesised tones (this module)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seconds", type=float, default=60.0, help="length of every recording")
    parser.add_argument("--dancers", type=int, default=None, help="dancers (default 6; version 1: 3)")
    parser.add_argument("--takes", type=int, default=3, help="version 1: takes per dancer and stimulus")
    parser.add_argument("--songs", type=int, default=24,
                        help="version 2: training songs (default 24), besides one test song per held-out tempo")


def main(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if args.version == 2:
        from export.data import synth_v2

        out = synth_v2.write_dataset(args.out, seed=args.seed, seconds=args.seconds,
                                     dancers=6 if args.dancers is None else args.dancers, songs=args.songs)
    else:
        out = write_dataset(args.out, seed=args.seed, seconds=args.seconds,
                            dancers=3 if args.dancers is None else args.dancers, takes=args.takes)
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"wrote {len(manifest['recordings'])} recordings to {out} ({size / 1e6:.1f} MB, "
          f"{time.perf_counter() - t0:.1f} s); splits {manifest['splits']}")
    for c in manifest["couplings"]:
        print(f"  {c['measure']:<12} ~ {c['feature']:<13} r mean {c['measured_r_mean']:+.2f} "
              f"(min {c['measured_r_min']:+.2f}, max {c['measured_r_max']:+.2f})")
    return 0
