"""Motion-capture readers: Qualisys TSV, C3D, BVH, NPY/NPZ -> (T, 22, 3) float32 metres, Z up, root-centred.

`load_motion(path, fps=30, mapping=None, smooth_hz=None, fill_gap_s=0.5, long_gaps="error")`:

1. Read markers (name -> (T, 3) positions, metres) and the capture rate.
   - TSV: Qualisys export. Header lines `KEY<TAB>value` (NO_OF_FRAMES, NO_OF_MARKERS, FREQUENCY,
     UNITS? (mm default; "m"/"cm" accepted), MARKER_NAMES ...), then data rows: optional Frame/Time
     columns (detected by a column-name line or by the column count), then x y z per marker.
   - C3D: ezc3d; labels from POINT:LABELS, rate POINT:RATE, units POINT:UNITS.
   - BVH: own parser and forward kinematics; rotation order from each joint's channel order; a
     Y-up file (the BVH default) is turned Z up ((x, y, z) -> (x, -z, y)... see `_Y_UP_TO_Z_UP`);
     units from `units=` ("m", "cm", "mm", "in") or a heuristic (a figure taller than 10 units is cm).
   - NPY/NPZ: already (T, 22, 3) or (T, 66) metres at `fps` (NPZ: key "poses" or "motion" or the only array).
2. Map markers to the 22 joints: `mapping` (a dict or a JSON file path) joint -> marker | [markers]
   | {marker: weight} (weighted mean, the MoCap Toolbox way). Without a mapping, joints are found by
   their contract names or Qualisys short names (case-insensitive). `t10` missing = midpoint of
   neck and root.
3. Gaps (NaN, or a marker at exactly (0, 0, 0), Qualisys' "not seen") up to `fill_gap_s` are
   filled by a cubic spline through the good samples. Longer gaps raise UsageError naming the
   file, joint and gap length, unless `long_gaps="linear"` (then a warning and a linear fill).
4. Optional zero-phase 2nd-order Butterworth low-pass at `smooth_hz`.
5. Resampling to `fps` with an anti-alias filter (scipy.signal.resample_poly), then root-centred.

Every problem with the input is a one-line UsageError naming the file.
"""

from __future__ import annotations

import json
import re
import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np
from scipy import interpolate, signal

from engine.errors import UsageError
from engine.skeleton import BONES, FK_ORDER, INDEX, JOINTS, N_JOINTS, PARENTS, QUALISYS_NAMES, as_motion, root_centre

UNIT_TO_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
BVH_CM_HEURISTIC_HEIGHT = 10.0  # a BVH figure taller than this many units is taken to be in cm
SUFFIXES = (".tsv", ".c3d", ".bvh", ".npy", ".npz")


# ---------------------------------------------------------------- readers -> (markers, rate)


def _read_tsv(path: Path) -> tuple[dict[str, np.ndarray], float]:
    header: dict[str, list[str]] = {}
    rows: list[list[str]] = []
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError as exc:
        raise UsageError(f"{path}: cannot read ({exc.strerror})") from None
    column_names = None
    for line in lines:
        if not line.strip():
            continue
        parts = line.rstrip("\r\n").split("\t")
        key = parts[0].strip()
        if re.fullmatch(r"[A-Z_]+", key) and not rows:
            header[key] = [p.strip() for p in parts[1:]]
        elif key.lower() in ("frame", "time") or (not rows and re.match(r"[A-Za-z]", key)):
            column_names = [p.strip() for p in parts]
        else:
            rows.append(parts)
    names = [n for n in header.get("MARKER_NAMES", []) if n]
    if not names:
        raise UsageError(f"{path}: not a Qualisys TSV (no MARKER_NAMES header line)")
    try:
        rate = float(header["FREQUENCY"][0])
    except (KeyError, IndexError, ValueError):
        raise UsageError(f"{path}: unreadable frame rate (FREQUENCY header)") from None
    if not rate > 0:
        raise UsageError(f"{path}: unreadable frame rate (FREQUENCY {rate})")
    unit = (header.get("UNITS") or ["mm"])[0].lower() or "mm"
    if unit not in UNIT_TO_M:
        raise UsageError(f"{path}: unknown UNITS {unit!r}")
    if not rows:
        raise UsageError(f"{path}: no data rows")
    try:
        data = np.array([[float(v) if v.strip() else np.nan for v in r] for r in rows], dtype=np.float64)
    except ValueError:
        raise UsageError(f"{path}: malformed data row (non-numeric value)") from None
    except Exception:
        raise UsageError(f"{path}: malformed data rows (ragged columns)") from None
    if data.ndim != 2:
        raise UsageError(f"{path}: malformed data rows (ragged columns)")
    extra = data.shape[1] - 3 * len(names)
    if column_names is not None:
        extra = sum(1 for c in column_names if c.lower() in ("frame", "time"))
    if extra < 0 or data.shape[1] - extra != 3 * len(names):
        raise UsageError(f"{path}: {data.shape[1]} columns for {len(names)} markers (expected 3 per marker)")
    xyz = data[:, extra:].reshape(len(data), len(names), 3) * UNIT_TO_M[unit]
    return {n: xyz[:, i] for i, n in enumerate(names)}, rate


def _read_c3d(path: Path) -> tuple[dict[str, np.ndarray], float]:
    try:
        import ezc3d
    except ImportError:
        raise UsageError(f"{path}: reading C3D needs ezc3d (pip install ezc3d)") from None
    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises plain RuntimeError/IOError for bad files
        raise UsageError(f"{path}: not a readable C3D file ({str(exc).splitlines()[0] if str(exc) else 'ezc3d failed'})") from None
    point = c3d["parameters"]["POINT"]
    labels = [s.strip() for s in point["LABELS"]["value"]]
    try:
        rate = float(np.ravel(point["RATE"]["value"])[0])
    except (KeyError, IndexError, ValueError):
        raise UsageError(f"{path}: unreadable frame rate (POINT:RATE)") from None
    if not rate > 0:
        raise UsageError(f"{path}: unreadable frame rate (POINT:RATE {rate})")
    unit = str(np.ravel(point["UNITS"]["value"])[0]).strip().lower() if "UNITS" in point else "mm"
    scale = UNIT_TO_M.get(unit or "mm")
    if scale is None:
        raise UsageError(f"{path}: unknown POINT:UNITS {unit!r}")
    pts = np.asarray(c3d["data"]["points"], dtype=np.float64)[:3] * scale  # (3, markers, T)
    return {n: pts[:, i].T.copy() for i, n in enumerate(labels)}, rate


_BVH_AXES = {"Xrotation": 0, "Yrotation": 1, "Zrotation": 2}
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # (x, y, z)_Yup -> (x, -z, y)


def _axis_rot(axis: int, rad: np.ndarray) -> np.ndarray:
    c, s = np.cos(rad), np.sin(rad)
    r = np.zeros(rad.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[:, axis, axis] = 1.0
    r[:, i, i], r[:, i, j], r[:, j, i], r[:, j, j] = c, -s, s, c
    return r


def _read_bvh(path: Path, units: str | None = None, up: str = "y") -> tuple[dict[str, np.ndarray], float]:
    try:
        tokens = path.read_text(errors="replace").split()
    except OSError as exc:
        raise UsageError(f"{path}: cannot read ({exc.strerror})") from None
    if not tokens or tokens[0] != "HIERARCHY":
        raise UsageError(f"{path}: not a BVH file (no HIERARCHY)")
    names, parents, offsets, channels = [], [], [], []
    stack: list[int] = []
    pos = 1
    try:
        while tokens[pos] != "MOTION":
            tok = tokens[pos]
            if tok in ("ROOT", "JOINT"):
                names.append(tokens[pos + 1])
                parents.append(stack[-1] if stack else -1)
                offsets.append(None)
                channels.append([])
                pos += 2
            elif tok == "End":
                names.append(f"{names[stack[-1]]}_end")
                parents.append(stack[-1])
                offsets.append(None)
                channels.append([])
                pos += 2
            elif tok == "{":
                stack.append(len(names) - 1)
                pos += 1
            elif tok == "}":
                stack.pop()
                pos += 1
            elif tok == "OFFSET":
                offsets[stack[-1]] = [float(v) for v in tokens[pos + 1 : pos + 4]]
                pos += 4
            elif tok == "CHANNELS":
                k = int(tokens[pos + 1])
                channels[stack[-1]] = tokens[pos + 2 : pos + 2 + k]
                pos += 2 + k
            else:
                raise ValueError(f"unexpected token {tok!r}")
        if tokens[pos + 1] != "Frames:" or tokens[pos + 3 : pos + 5] != ["Frame", "Time:"]:
            raise ValueError("MOTION section needs 'Frames:' and 'Frame Time:'")
        n_frames = int(tokens[pos + 2])
        frame_time = float(tokens[pos + 5])
        values = np.array(tokens[pos + 6 :], dtype=np.float64)
    except (IndexError, ValueError) as exc:
        raise UsageError(f"{path}: malformed BVH ({exc})") from None
    if any(o is None for o in offsets) or not names:
        raise UsageError(f"{path}: malformed BVH (a joint without OFFSET)")
    if not frame_time > 0:
        raise UsageError(f"{path}: unreadable frame rate (Frame Time {frame_time})")
    n_ch = sum(len(c) for c in channels)
    if n_frames < 1 or values.size != n_frames * n_ch:
        raise UsageError(f"{path}: malformed BVH ({values.size} motion values for {n_frames} frames x {n_ch} channels)")
    values = values.reshape(n_frames, n_ch)
    off = np.array(offsets)
    glob_r = [None] * len(names)
    glob_p = [None] * len(names)
    col = 0
    for j, (chs, parent) in enumerate(zip(channels, parents)):  # BVH lists parents before children
        trans = np.tile(off[j], (n_frames, 1))
        rot = np.tile(np.eye(3), (n_frames, 1, 1))
        for ch in chs:
            v = values[:, col]
            col += 1
            if ch in _BVH_AXES:
                rot = rot @ _axis_rot(_BVH_AXES[ch], np.radians(v))  # channel order = multiplication order
            elif ch in ("Xposition", "Yposition", "Zposition"):
                trans[:, "XYZ".index(ch[0])] = v + (off[j]["XYZ".index(ch[0])] if parent >= 0 else 0.0)
            else:
                raise UsageError(f"{path}: unknown BVH channel {ch!r}")
        if parent < 0:
            glob_p[j], glob_r[j] = trans, rot
        else:
            glob_p[j] = glob_p[parent] + np.einsum("tij,tj->ti", glob_r[parent], trans)
            glob_r[j] = glob_r[parent] @ rot
    pos_all = np.stack(glob_p, axis=1)  # (T, J, 3) file units
    if units is None:
        rest_height = np.ptp(pos_all[0, :, 1 if up == "y" else 2])
        units = "cm" if rest_height > BVH_CM_HEURISTIC_HEIGHT else "m"
    if units not in UNIT_TO_M:
        raise UsageError(f"{path}: unknown units {units!r}; choose from {', '.join(UNIT_TO_M)}")
    pos_all = pos_all * UNIT_TO_M[units]
    if up == "y":
        pos_all = pos_all @ _Y_UP_TO_Z_UP.T
    return {n: pos_all[:, i] for i, n in enumerate(names)}, 1.0 / frame_time


# ---------------------------------------------------------------- mapping, gaps, filters


def _load_mapping(mapping, path: Path) -> dict | None:
    if mapping is None or isinstance(mapping, dict):
        return mapping
    try:
        return json.loads(Path(mapping).read_text())
    except (OSError, ValueError) as exc:
        raise UsageError(f"{mapping}: unreadable mapping JSON ({exc})") from None


def _map_joints(markers: dict[str, np.ndarray], mapping: dict | None, path: Path) -> np.ndarray:
    """markers name -> (T, 3) -> (T, 22, 3) by the mapping (weighted means) or by name."""
    lower = {k.lower(): k for k in markers}
    n = len(next(iter(markers.values())))
    out = np.full((n, N_JOINTS, 3), np.nan)
    missing = []
    for j, (name, short) in enumerate(zip(JOINTS, QUALISYS_NAMES)):
        spec = (mapping or {}).get(name)
        if spec is None:
            key = lower.get(name.lower()) or lower.get(short.lower())
            spec = key
        if spec is None:
            missing.append(name)
            continue
        weights = {spec: 1.0} if isinstance(spec, str) else ({m: 1.0 for m in spec} if isinstance(spec, list) else dict(spec))
        total, acc = 0.0, np.zeros((n, 3))
        for marker, w in weights.items():
            key = marker if marker in markers else lower.get(str(marker).lower())
            if key is None:
                raise UsageError(f"{path}: joint {name} needs marker {marker!r}, which the file does not have")
            acc = acc + float(w) * _gaps_to_nan(markers[key])
            total += float(w)
        if total <= 0:
            raise UsageError(f"{path}: joint {name} has no positive marker weight")
        out[:, j] = acc / total
    if "t10" in missing and "neck" not in missing and "root" not in missing:
        out[:, INDEX["t10"]] = 0.5 * (out[:, INDEX["neck"]] + out[:, INDEX["root"]])
        missing.remove("t10")
    if missing:
        raise UsageError(f"{path}: missing joints {', '.join(missing)} (give a mapping JSON)")
    return out


def _gaps_to_nan(xyz: np.ndarray) -> np.ndarray:
    """Qualisys writes an unseen marker as (0, 0, 0): treat it as a gap."""
    xyz = np.array(xyz, dtype=np.float64)
    xyz[np.all(xyz == 0.0, axis=1)] = np.nan
    return xyz


def fill_gaps(motion: np.ndarray, rate_hz: float, fill_gap_s: float = 0.5, long_gaps: str = "error",
              source: str = "motion") -> np.ndarray:
    """Fill NaN runs per joint: cubic spline for runs <= fill_gap_s; longer runs raise UsageError
    (or, with long_gaps="linear", a warning and a linear fill). (T, 22, 3) -> (T, 22, 3)."""
    motion = np.array(motion, dtype=np.float64)
    t = np.arange(len(motion))
    for j in range(motion.shape[1]):
        bad = np.isnan(motion[:, j]).any(axis=1)
        if not bad.any():
            continue
        good = ~bad
        if good.sum() < 4:
            raise UsageError(f"{source}: joint {JOINTS[j]} has fewer than 4 valid frames")
        edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        longest = int((ends - starts).max())
        if longest / rate_hz > fill_gap_s + 1e-9:
            if long_gaps != "linear":
                raise UsageError(f"{source}: joint {JOINTS[j]} has a {longest / rate_hz:.2f} s gap "
                                 f"(longer than {fill_gap_s} s; use long_gaps='linear' to fill it anyway)")
            warnings.warn(f"{source}: joint {JOINTS[j]}: {longest / rate_hz:.2f} s gap filled linearly")
        spline = interpolate.CubicSpline(t[good], motion[good, j], axis=0)
        for s, e in zip(starts, ends):
            if (e - s) / rate_hz > fill_gap_s + 1e-9 or s == 0 or e == len(motion):
                # long gaps and gaps at either end: linear (or held) rather than a wild extrapolation
                for c in range(3):
                    motion[s:e, j, c] = np.interp(t[s:e], t[good], motion[good, j, c])
            else:
                motion[s:e, j] = spline(t[s:e])
    return motion


def smooth(motion: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass along time. (T, ...) -> same shape."""
    if not 0 < cutoff_hz < rate_hz / 2:
        raise UsageError(f"smoothing cutoff {cutoff_hz} Hz must be between 0 and {rate_hz / 2} Hz")
    sos = signal.butter(2, cutoff_hz, fs=rate_hz, output="sos")
    return signal.sosfiltfilt(sos, motion, axis=0)


def resample(motion: np.ndarray, rate_hz: float, fps: float) -> np.ndarray:
    """Polyphase resampling with scipy's anti-alias FIR (zero phase). (T, ...) at rate_hz -> (T', ...) at fps."""
    if abs(rate_hz - fps) < 1e-9:
        return np.asarray(motion, dtype=np.float64)
    ratio = Fraction(fps / rate_hz).limit_denominator(1000)
    # padtype="line" keeps the ends in place instead of pulling them towards zero
    return signal.resample_poly(motion, ratio.numerator, ratio.denominator, axis=0, padtype="line")


# ---------------------------------------------------------------- public


def load_motion(path, fps: float = 30, mapping=None, smooth_hz: float | None = None, fill_gap_s: float = 0.5,
                long_gaps: str = "error", units: str | None = None) -> np.ndarray:
    """Read a motion file. Returns (T, 22, 3) float32 metres, Z up, root-centred, at `fps`."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise UsageError(f"{path}: unknown motion file type {suffix or '(none)'!r}; use one of {', '.join(SUFFIXES)}")
    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    if suffix in (".npy", ".npz"):
        motion, rate = _read_array(path), float(fps)
    else:
        if suffix == ".tsv":
            markers, rate = _read_tsv(path)
        elif suffix == ".c3d":
            markers, rate = _read_c3d(path)
        else:
            markers, rate = _read_bvh(path, units=units)
        motion = _map_joints(markers, _load_mapping(mapping, path), path)
    motion = fill_gaps(motion, rate, fill_gap_s, long_gaps, source=str(path))
    if smooth_hz:
        motion = smooth(motion, rate, smooth_hz)
    motion = resample(motion, rate, fps)
    return root_centre(motion).astype(np.float32)


def _read_array(path: Path) -> np.ndarray:
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise UsageError(f"{path}: unreadable array file ({type(exc).__name__})") from None
    if isinstance(data, np.lib.npyio.NpzFile):
        keys = list(data.files)
        key = next((k for k in ("poses", "motion") if k in keys), keys[0] if len(keys) == 1 else None)
        if key is None:
            raise UsageError(f"{path}: NPZ needs a 'poses' or 'motion' array (has {', '.join(keys)})")
        data = data[key]
    try:
        motion = as_motion(data).astype(np.float64)
    except ValueError as exc:
        raise UsageError(f"{path}: {exc}") from None
    if len(motion) == 0:
        raise UsageError(f"{path}: no frames")
    return motion


def average_segment_lengths(motions: list[np.ndarray]) -> list[np.ndarray]:
    """Body-size invariance (the paper): rebuild each motion with every bone at the mean length over all
    recordings, keeping each bone's direction per frame (FK along the tree from the root).

    motions: list of (T_i, 22, 3). Returns a list of (T_i, 22, 3) float32, root where it was.
    """
    if not motions:
        return []
    from engine.skeleton import bone_lengths

    mean_len = np.mean(np.concatenate([bone_lengths(m) for m in motions]), axis=0)  # (21,)
    bone_of = {child: k for k, (_, child) in enumerate(BONES)}
    out = []
    for m in motions:
        m = np.asarray(m, dtype=np.float64)
        new = np.empty_like(m)
        for j in FK_ORDER:
            p = PARENTS[j]
            if p < 0:
                new[:, j] = m[:, j]
                continue
            d = m[:, j] - m[:, p]
            norm = np.linalg.norm(d, axis=1, keepdims=True)
            new[:, j] = new[:, p] + d / np.maximum(norm, 1e-12) * mean_len[bone_of[j]]
        out.append(new.astype(np.float32))
    return out
