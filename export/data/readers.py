"""Motion-capture readers: Qualisys TSV, C3D, BVH, NPY/NPZ -> (T, 22, 3) float32 metres, Z up, root-centred.

`load_motion(path, fps=30, mapping=None, layout=None, units=None, up=None, rate_hz=None, ...)`, and
`load_motion_info(...)`, which also returns what was decided (units, up axis, rate, mapping, height):

1. Read markers (name -> (T, 3) positions in the file's units and axes) and the capture rate.
   - TSV: Qualisys export. Header lines `KEY<TAB>value` (NO_OF_FRAMES, NO_OF_MARKERS, FREQUENCY,
     UNITS (absent: millimetres, Qualisys' default), MARKER_NAMES ...), then data rows: optional
     Frame/Time columns (detected by a column-name line or by the column count), then x y z per
     marker. A row is data when every field is a number or empty (so a first row that starts with
     NaN is data, not a header); fewer rows than NO_OF_FRAMES is a truncated file.
   - C3D: ezc3d; labels from POINT:LABELS, rate POINT:RATE, units POINT:UNITS.
   - BVH: own parser and forward kinematics. A joint's local translation is its OFFSET, except that
     each position channel it has (Xposition ...) *replaces* that component (the BVH convention:
     the OFFSET is the rest pose, the channels hold the animated translation; bvhio reads it so).
     Rotation order = the joint's channel order (`Zrotation Xrotation Yrotation` -> Rz @ Rx @ Ry).
     Units: `units=`, else a figure taller than BVH_CM_HEURISTIC_HEIGHT file units is centimetres.
   - NPY/NPZ: (T, 22, 3) or (T, 66), metres unless `units` says otherwise (NPZ: key "poses" or
     "motion" or the only array).
2. Units: `units` ("m", "cm", "mm", "in") overrides what the file says, for every reader.
3. Axes: `up="z"` (the default for TSV, C3D, NPY) keeps (x, y, z); `up="y"` (the BVH default) turns
   a Y-up file that faces +Z, left side +X (the usual BVH frame) into the contract's frame (Z up,
   facing +Y, right side +X): (x, y, z) -> (-x, z, y), a proper rotation (det +1).
4. Map markers to the 22 joints: `mapping` (a dict or a JSON file path) or `layout` (a preset name
   of export/data/layouts.py) joint -> marker | [markers] | {marker: weight}. Weights form a weighted mean
   sum(w_i * p_i) / sum(w_i); a negative weight extrapolates: {"Hand_L": 1.35, "LowerArm_L": -0.35}
   is the wrist plus 0.35 of the forearm, a hand centre the file does not have. The weights must sum
   to more than zero. Names match case-insensitively and without a namespace ("mixamorig:Hips" ==
   "Hips"). With neither, joints are found by their contract names or Qualisys short names, else by
   the first layout preset whose names the file has. `t10` missing = midpoint of neck and root.
5. Body size: the standing height (`standing_height_m`) must be within STANDING_HEIGHT_RANGE_M,
   else a UsageError naming the unit the numbers look like ("looks like millimetres: pass --units mm").
6. Gaps (NaN, or a marker at exactly (0, 0, 0), Qualisys' "not seen") up to `fill_gap_s` are
   filled by a cubic spline through the good samples. Longer gaps raise UsageError naming the
   file, joint, frame and gap length, unless `long_gaps="linear"` (then a warning and a linear fill).
7. Optional zero-phase 2nd-order Butterworth low-pass at `smooth_hz`.
8. Resampling to `fps` with an anti-alias filter (scipy.signal.resample_poly), then root-centred.

Every problem with the input is a one-line UsageError naming the file (and the line, in text formats).
"""

from __future__ import annotations

import json
import re
import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np
from scipy import interpolate, signal

from engine.contract import FPS, JOINT_SHAPE, JOINTS
from engine.errors import UsageError
from engine.skeleton import BONES, FK_ORDER, INDEX, PARENTS, QUALISYS_NAMES, as_motion, root_centre

UNIT_TO_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
UNIT_WORDS = {"m": "metres", "cm": "centimetres", "mm": "millimetres", "in": "inches"}
UP_AXES = ("y", "z")
BVH_CM_HEURISTIC_HEIGHT = 10.0  # a BVH figure taller than this many units is taken to be in cm
STANDING_HEIGHT_RANGE_M = (1.0, 2.3)  # head joint to lowest joint: a child to a very tall adult
HEIGHT_PERCENTILE = 95  # of the per-frame height: the standing frames, not crouches or jumps
RATE_SAME_REL = 1e-4  # rates closer than this (relative) are the same rate: no resampling
SUFFIXES = (".tsv", ".c3d", ".bvh", ".npy", ".npz")
DEFAULT_UP = {".tsv": "z", ".c3d": "z", ".bvh": "y", ".npy": "z", ".npz": "z"}
DEFAULT_UNITS = {".tsv": "mm", ".c3d": "mm", ".npy": "m", ".npz": "m"}  # BVH: the height heuristic
# (x, y, z) of a Y-up file facing +Z (left side +X) -> the contract's Z up, facing +Y, right side +X
_Y_UP_TO_Z_UP = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


# ---------------------------------------------------------------- readers -> (markers, rate, unit)


def _read_lines(path: Path) -> list[str]:
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise UsageError(f"{path}: cannot read ({exc.strerror})") from None
    if not text.strip():
        raise UsageError(f"{path}: empty file")
    return text.splitlines()


def _numbers(parts: list[str]) -> list[float] | None:
    """Fields -> floats (empty = NaN), or None when any field is not a number."""
    try:
        return [float(v) if v.strip() else np.nan for v in parts]
    except ValueError:
        return None


def _read_tsv(path: Path) -> tuple[dict[str, np.ndarray], float, str | None]:
    header: dict[str, list[str]] = {}
    rows: list[list[float]] = []
    row_lines: list[int] = []
    column_names = None
    for number, line in enumerate(_read_lines(path), start=1):
        if not line.strip():
            continue
        parts = line.rstrip("\r\n").split("\t")
        values = _numbers(parts)
        if values is not None:
            rows.append(values)
            row_lines.append(number)
        elif rows:
            bad = next(p for p in parts if _numbers([p]) is None)
            raise UsageError(f"{path}: line {number}: non-numeric value {bad.strip()[:20]!r} in a data row")
        elif re.fullmatch(r"[A-Z][A-Z0-9_]*", parts[0].strip()):
            header[parts[0].strip()] = [p.strip() for p in parts[1:]]
        else:
            column_names = [p.strip() for p in parts]
    names = [n for n in header.get("MARKER_NAMES", []) if n]
    if not names:
        raise UsageError(f"{path}: not a Qualisys TSV (no MARKER_NAMES header line)")
    if "NO_OF_MARKERS" in header and header["NO_OF_MARKERS"][:1] != [str(len(names))]:
        raise UsageError(f"{path}: header NO_OF_MARKERS {' '.join(header['NO_OF_MARKERS'][:1])} "
                         f"but MARKER_NAMES lists {len(names)}")
    try:
        rate = float(header["FREQUENCY"][0])
    except (KeyError, IndexError, ValueError):
        raise UsageError(f"{path}: unreadable frame rate (FREQUENCY header)") from None
    if not (rate > 0 and np.isfinite(rate)):
        raise UsageError(f"{path}: unreadable frame rate (FREQUENCY {rate})")
    unit = (header.get("UNITS") or [""])[0].lower() or None
    if unit is not None and unit not in UNIT_TO_M:
        raise UsageError(f"{path}: unknown UNITS {unit!r}; choose from {', '.join(UNIT_TO_M)}")
    if not rows:
        raise UsageError(f"{path}: no data rows")
    if column_names is not None:
        extra = sum(1 for c in column_names if c.lower() in ("frame", "time"))
    else:
        extra = len(rows[0]) - 3 * len(names)
    width = extra + 3 * len(names)
    if not 0 <= extra <= 2:
        raise UsageError(f"{path}: line {row_lines[0]}: {len(rows[0])} columns for {len(names)} markers "
                         f"(expected 3 per marker; a missing channel?)")
    for k, (values, number) in enumerate(zip(rows, row_lines)):
        if len(values) > width and np.all(np.isnan(values[width:])):
            del values[width:]  # trailing tabs
        if len(values) != width:
            why = "a missing channel?" if k == 0 else "a cut-off or ragged row?"
            raise UsageError(f"{path}: line {number}: {len(values)} columns, expected {width} "
                             f"({extra} frame/time + 3 x {len(names)} markers; {why})")
    try:
        expected_frames = int(header["NO_OF_FRAMES"][0]) if "NO_OF_FRAMES" in header else None
    except (IndexError, ValueError):
        raise UsageError(f"{path}: unreadable NO_OF_FRAMES header") from None
    if expected_frames is not None and len(rows) < expected_frames:
        raise UsageError(f"{path}: {len(rows)} data rows but NO_OF_FRAMES says {expected_frames} "
                         f"(truncated after line {row_lines[-1]}?)")
    data = np.array(rows, dtype=np.float64)
    xyz = data[:, extra:].reshape(len(data), len(names), 3)
    return {n: xyz[:, i] for i, n in enumerate(names)}, rate, unit


def _read_c3d(path: Path) -> tuple[dict[str, np.ndarray], float, str | None]:
    if path.stat().st_size == 0:
        raise UsageError(f"{path}: empty file")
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
    unit = str(np.ravel(point["UNITS"]["value"])[0]).strip().lower() if "UNITS" in point else ""
    if unit and unit not in UNIT_TO_M:
        raise UsageError(f"{path}: unknown POINT:UNITS {unit!r}; choose from {', '.join(UNIT_TO_M)}")
    pts = np.asarray(c3d["data"]["points"], dtype=np.float64)[:3]  # (3, markers, T)
    if pts.shape[-1] == 0 or not labels:
        raise UsageError(f"{path}: no frames or no point labels")
    return {n: pts[:, i].T.copy() for i, n in enumerate(labels)}, rate, unit or None


_BVH_AXES = {"Xrotation": 0, "Yrotation": 1, "Zrotation": 2}
_BVH_POSITIONS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


def _axis_rot(axis: int, rad: np.ndarray) -> np.ndarray:
    c, s = np.cos(rad), np.sin(rad)
    r = np.zeros(rad.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[:, axis, axis] = 1.0
    r[:, i, i], r[:, i, j], r[:, j, i], r[:, j, j] = c, -s, s, c
    return r


def _bvh_hierarchy(path: Path, lines: list[str]):
    """HIERARCHY -> (names, parents, offsets (J, 3), channels [[names]], index of the MOTION line)."""
    if lines[0].split()[:1] != ["HIERARCHY"]:
        raise UsageError(f"{path}: line 1: not a BVH file (expected HIERARCHY)")
    names, parents, offsets, channels, stack = [], [], [], [], []
    where = "HIERARCHY"
    for i in range(1, len(lines)):
        tokens, number = lines[i].split(), i + 1
        if not tokens:
            continue
        key = tokens[0]
        if key == "MOTION":
            if stack or not names:
                raise UsageError(f"{path}: line {number}: MOTION inside an open joint block ({where})")
            missing = [n for n, o in zip(names, offsets) if o is None]
            if missing:
                raise UsageError(f"{path}: joint {missing[0]} has no OFFSET")
            return names, parents, np.array(offsets), channels, i
        if key in ("ROOT", "JOINT", "End"):
            if len(tokens) < 2 or (key == "ROOT" and stack):
                raise UsageError(f"{path}: line {number}: malformed BVH ({lines[i].strip()!r})")
            if key != "ROOT" and not stack:
                raise UsageError(f"{path}: line {number}: {key} outside any joint")
            names.append(f"{names[stack[-1]]}_end" if key == "End" else tokens[1])
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append([])
            where = f"joint {names[-1]}"
        elif key == "{":
            if len(stack) >= len(names):
                raise UsageError(f"{path}: line {number}: '{{' without a joint")
            stack.append(len(names) - 1)
        elif key == "}":
            if not stack:
                raise UsageError(f"{path}: line {number}: unbalanced '}}'")
            stack.pop()
        elif key == "OFFSET":
            vals = _numbers(tokens[1:4]) if len(tokens) == 4 else None
            if not stack or vals is None or not np.all(np.isfinite(vals)):
                raise UsageError(f"{path}: line {number}: OFFSET needs 3 numbers ({where})")
            offsets[stack[-1]] = vals
        elif key == "CHANNELS":
            try:
                k = int(tokens[1])
            except (IndexError, ValueError):
                k = -1
            chs = tokens[2:]
            if not stack or k != len(chs):
                raise UsageError(f"{path}: line {number}: CHANNELS {tokens[1] if len(tokens) > 1 else ''} "
                                 f"lists {len(chs)} channel names ({where}; a missing channel?)")
            unknown = [c for c in chs if c not in _BVH_AXES and c not in _BVH_POSITIONS]
            if unknown:
                raise UsageError(f"{path}: line {number}: unknown BVH channel {unknown[0]!r} ({where})")
            channels[stack[-1]] = chs
        else:
            raise UsageError(f"{path}: line {number}: unexpected {key!r} in HIERARCHY ({where})")
    raise UsageError(f"{path}: file ends inside HIERARCHY at line {len(lines)} ({where}; no MOTION section: truncated?)")


def _bvh_motion(path: Path, lines: list[str], start: int, n_ch: int) -> tuple[np.ndarray, float]:
    """MOTION section from line index `start` -> (values (T, n_ch), frame time s)."""
    body = [(i + 1, line) for i, line in enumerate(lines[start + 1:], start=start + 1) if line.strip()]
    if len(body) < 2:
        raise UsageError(f"{path}: line {start + 1}: MOTION needs 'Frames:' and 'Frame Time:' lines (truncated?)")
    (n1, frames_line), (n2, time_line) = body[0], body[1]
    m1 = re.fullmatch(r"\s*Frames:\s*(\d+)\s*", frames_line)
    m2 = re.fullmatch(r"\s*Frame Time:\s*(\S+)\s*", time_line)
    if m1 is None:
        raise UsageError(f"{path}: line {n1}: expected 'Frames: N'")
    frame_time = _numbers([m2.group(1)])[0] if m2 and _numbers([m2.group(1)]) else None
    if frame_time is None or not (frame_time > 0 and np.isfinite(frame_time)):
        raise UsageError(f"{path}: line {n2}: unreadable frame rate (expected 'Frame Time: seconds')")
    n_frames = int(m1.group(1))
    rows = body[2:]
    if n_frames < 1:
        raise UsageError(f"{path}: line {n1}: no frames")
    if len(rows) < n_frames:
        raise UsageError(f"{path}: Frames: {n_frames} but {len(rows)} frame lines (truncated after line "
                         f"{rows[-1][0] if rows else n2}?)")
    values = np.empty((n_frames, n_ch))
    for f, (number, line) in enumerate(rows[:n_frames]):
        tokens = line.split()
        if len(tokens) != n_ch:
            raise UsageError(f"{path}: line {number}: {len(tokens)} values, expected {n_ch} "
                             f"(one per channel; a cut-off line or a missing channel?)")
        vals = _numbers(tokens)
        if vals is None:
            raise UsageError(f"{path}: line {number}: non-numeric value in a frame line")
        values[f] = vals
    return values, frame_time


def bvh_forward_kinematics(offsets: np.ndarray, parents: list[int], channels: list[list[str]],
                           values: np.ndarray) -> np.ndarray:
    """World positions (T, J, 3) in file units and axes. offsets (J, 3), values (T, channels)."""
    n_frames = len(values)
    glob_r: list = [None] * len(offsets)
    glob_p: list = [None] * len(offsets)
    col = 0
    for j, (chs, parent) in enumerate(zip(channels, parents)):  # BVH lists parents before children
        trans = np.tile(offsets[j], (n_frames, 1))
        rot = np.tile(np.eye(3), (n_frames, 1, 1))
        for ch in chs:
            v = values[:, col]
            col += 1
            if ch in _BVH_AXES:
                rot = rot @ _axis_rot(_BVH_AXES[ch], np.radians(v))  # channel order = multiplication order
            else:
                trans[:, _BVH_POSITIONS[ch]] = v  # the channel is the translation (the OFFSET is the rest pose)
        if parent < 0:
            glob_p[j], glob_r[j] = trans, rot
        else:
            glob_p[j] = glob_p[parent] + np.einsum("tij,tj->ti", glob_r[parent], trans)
            glob_r[j] = glob_r[parent] @ rot
    return np.stack(glob_p, axis=1)


def _read_bvh(path: Path, units: str | None = None, up: str = "y") -> tuple[dict[str, np.ndarray], float, str]:
    """-> (markers name -> (T, 3) in file units and axes, rate Hz, the unit: `units` or the heuristic's)."""
    lines = _read_lines(path)
    names, parents, offsets, channels, motion_at = _bvh_hierarchy(path, lines)
    values, frame_time = _bvh_motion(path, lines, motion_at, sum(len(c) for c in channels))
    pos_all = bvh_forward_kinematics(offsets, parents, channels, values)
    if units is None:
        finite = pos_all[np.isfinite(pos_all).all(axis=(1, 2))]
        rest_height = np.ptp(finite[0, :, 1 if up == "y" else 2]) if len(finite) else 0.0
        units = "cm" if rest_height > BVH_CM_HEURISTIC_HEIGHT else "m"
    return {n: pos_all[:, i] for i, n in enumerate(names)}, 1.0 / frame_time, units


# ---------------------------------------------------------------- mapping, body size


def _load_mapping(mapping, path: Path) -> dict | None:
    if mapping is None or isinstance(mapping, dict):
        return mapping
    try:
        loaded = json.loads(Path(mapping).read_text())
    except (OSError, ValueError) as exc:
        raise UsageError(f"{mapping}: unreadable mapping JSON ({str(exc).splitlines()[0]})") from None
    if not isinstance(loaded, dict):
        raise UsageError(f"{mapping}: a mapping JSON must be an object joint -> marker(s)")
    unknown = [k for k in loaded if k not in INDEX]
    if unknown:
        raise UsageError(f"{mapping}: unknown joint {unknown[0]!r}; the joints are {', '.join(JOINTS)}")
    return loaded


def _name_index(names) -> dict[str, str]:
    """lower-case name (and lower-case name without a 'namespace:' prefix) -> the file's name."""
    index: dict[str, str] = {}
    for name in names:
        index.setdefault(name.lower(), name)
    for name in names:
        index.setdefault(name.split(":")[-1].lower(), name)
    return index


def _lookup(marker, markers: dict, index: dict[str, str]) -> str | None:
    marker = str(marker)
    if marker in markers:
        return marker
    return index.get(marker.lower()) or index.get(marker.split(":")[-1].lower())


def weights_of(spec) -> dict[str, float]:
    """A mapping entry (marker | [markers] | {marker: weight}) -> {marker: weight}."""
    if isinstance(spec, str):
        return {spec: 1.0}
    if isinstance(spec, list):
        return {str(m): 1.0 for m in spec}
    if isinstance(spec, dict):
        return {str(m): float(w) for m, w in spec.items()}
    raise ValueError(f"unreadable mapping entry {spec!r}")


def resolve_mapping(marker_names, mapping: dict | None, path: Path) -> dict[str, dict[str, float]]:
    """The mapping actually used: joint -> {file marker name: weight} (t10 may be absent: the midpoint)."""
    markers = {n: None for n in marker_names}
    index = _name_index(marker_names)
    used, missing = {}, []
    for name, short in zip(JOINTS, QUALISYS_NAMES):
        spec = (mapping or {}).get(name)
        if spec is None:
            spec = _lookup(name, markers, index) or _lookup(short, markers, index)
        if spec is None:
            missing.append(name)
            continue
        try:
            weights = weights_of(spec)
        except (TypeError, ValueError):
            raise UsageError(f"{path}: joint {name}: unreadable mapping entry {spec!r}") from None
        resolved = {}
        for marker, w in weights.items():
            key = _lookup(marker, markers, index)
            if key is None:
                raise UsageError(f"{path}: joint {name} needs marker {marker!r}, which the file does not have")
            resolved[key] = resolved.get(key, 0.0) + w
        if not sum(resolved.values()) > 0:
            raise UsageError(f"{path}: joint {name}: the marker weights must sum to more than 0")
        used[name] = resolved
    if missing == ["t10"]:
        return used
    if missing:
        raise UsageError(f"{path}: missing joints {', '.join(missing)} (give a mapping JSON or --layout)")
    return used


def _map_joints(markers: dict[str, np.ndarray], used: dict[str, dict[str, float]], zero_is_gap: bool = True) -> np.ndarray:
    """markers name -> (T, 3) -> (T, 22, 3) by the resolved mapping (weighted means). zero_is_gap:
    a marker at exactly (0, 0, 0) is unseen (optical capture); a BVH joint may sit there."""
    n = len(next(iter(markers.values())))
    out = np.full((n, *JOINT_SHAPE), np.nan)
    for name, weights in used.items():
        acc = np.zeros((n, 3))
        for marker, w in weights.items():
            acc = acc + w * (_gaps_to_nan(markers[marker]) if zero_is_gap else markers[marker])
        out[:, INDEX[name]] = acc / sum(weights.values())
    if "t10" not in used:
        out[:, INDEX["t10"]] = 0.5 * (out[:, INDEX["neck"]] + out[:, INDEX["root"]])
    return out


def _gaps_to_nan(xyz: np.ndarray) -> np.ndarray:
    """Qualisys writes an unseen marker as (0, 0, 0): treat it as a gap."""
    xyz = np.array(xyz, dtype=np.float64)
    xyz[np.all(xyz == 0.0, axis=1)] = np.nan
    return xyz


def standing_height_m(motion: np.ndarray) -> float:
    """Head joint above the lowest joint, the HEIGHT_PERCENTILE-th percentile over frames (standing,
    not crouching or jumping). motion (T, 22, 3) metres, Z up (root-centred or not); NaN frames skipped."""
    motion = np.asarray(motion, dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN frames: skipped below
        per_frame = motion[:, INDEX["head"], 2] - np.nanmin(motion[..., 2], axis=1)
    per_frame = per_frame[np.isfinite(per_frame)]
    return float(np.percentile(per_frame, HEIGHT_PERCENTILE)) if per_frame.size else float("nan")


def facing_deg(motion: np.ndarray) -> float:
    """Heading of the body, degrees from +Y towards -X (0 = facing +Y as the contract has it).

    The body's right is the mean of hip and shoulder left-to-right vectors; forward = up x right.
    motion (T, 22, 3) metres, Z up; the circular mean over frames."""
    m = np.asarray(motion, dtype=np.float64)
    right = (m[:, INDEX["r_hip"]] - m[:, INDEX["l_hip"]]) + (m[:, INDEX["r_shoulder"]] - m[:, INDEX["l_shoulder"]])
    fwd = np.stack([-right[:, 1], right[:, 0]], axis=1)  # (0, 0, 1) x right, horizontal
    fwd = fwd[np.isfinite(fwd).all(axis=1)]
    unit = fwd / np.maximum(np.linalg.norm(fwd, axis=1, keepdims=True), 1e-12)
    angle = np.arctan2(-unit[:, 0].sum(), unit[:, 1].sum())
    return float(np.degrees(angle))


def check_body_size(motion_m: np.ndarray, scale: float, unit: str, path: Path) -> float:
    """UsageError unless the standing height is plausible; -> the height in metres.

    motion_m (T, 22, 3) read with `scale` metres per file unit (`unit`). The message names the unit
    the numbers look like: the one that would bring the height into STANDING_HEIGHT_RANGE_M."""
    lo, hi = STANDING_HEIGHT_RANGE_M
    height = standing_height_m(motion_m)
    if lo <= height <= hi:
        return height
    if not np.isfinite(height):
        raise UsageError(f"{path}: no frame with every joint seen; cannot measure the body")
    raw = height / scale
    likely = [u for u in UNIT_TO_M if lo <= raw * UNIT_TO_M[u] <= hi and u != unit]
    hint = (f"looks like {UNIT_WORDS[likely[0]]}: pass --units {likely[0]}" if likely else
            "check the units, the up axis (--up) and the joint mapping")
    raise UsageError(f"{path}: the dancer is {height:.3g} m tall read as {UNIT_WORDS.get(unit, unit)} "
                     f"(plausible: {lo:g}-{hi:g} m); {hint}")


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
        at = int(starts[np.argmax(ends - starts)])
        if longest / rate_hz > fill_gap_s + 1e-9:
            if long_gaps != "linear":
                raise UsageError(f"{source}: joint {JOINTS[j]} has a {longest / rate_hz:.2f} s gap from frame {at} "
                                 f"({at / rate_hz:.2f} s; longer than {fill_gap_s} s: NaN rows or an unseen marker; "
                                 f"--long-gaps linear / long_gaps='linear' fills it anyway)")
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
    if abs(rate_hz - fps) < RATE_SAME_REL * fps:  # BVH "Frame Time: 0.0333333" is 30.00003 Hz
        return np.asarray(motion, dtype=np.float64)
    ratio = Fraction(fps / rate_hz).limit_denominator(1000)
    # padtype="line" keeps the ends in place instead of pulling them towards zero
    return signal.resample_poly(motion, ratio.numerator, ratio.denominator, axis=0, padtype="line")


# ---------------------------------------------------------------- public


def _read_markers(path: Path, suffix: str, units: str | None, up: str):
    """-> (markers in file units and axes, rate Hz, the file's unit or None)."""
    if suffix == ".tsv":
        return _read_tsv(path)
    if suffix == ".c3d":
        return _read_c3d(path)
    return _read_bvh(path, units=units, up=up)


def load_motion_info(path, fps: float = FPS, mapping=None, layout: str | None = None, smooth_hz: float | None = None,
                     fill_gap_s: float = 0.5, long_gaps: str = "error", units: str | None = None,
                     up: str | None = None, rate_hz: float | None = None,
                     check_height: bool = True) -> tuple[np.ndarray, dict]:
    """Read a motion file (see the module docstring).

    Returns (motion (T, 22, 3) float32 metres, Z up, root-centred, at `fps`, info) with info
    {"format", "rate_hz" (of the file), "units", "up", "layout" (name or None), "mapping"
    (joint -> {marker: weight}, None for NPY/NPZ), "height_m" (standing height), "frames_in"}.
    `rate_hz` overrides the file's frame rate (NPY/NPZ have none: default `fps`).
    """
    from export.data import layouts

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise UsageError(f"{path}: unknown motion file type {suffix or '(none)'!r}; use one of {', '.join(SUFFIXES)}")
    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    if units is not None and units not in UNIT_TO_M:
        raise UsageError(f"{path}: unknown units {units!r}; choose from {', '.join(UNIT_TO_M)}")
    up = up or DEFAULT_UP[suffix]
    if up not in UP_AXES:
        raise UsageError(f"{path}: unknown up axis {up!r}; choose y or z")
    if rate_hz is not None and not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise UsageError(f"{path}: the frame rate must be a positive number, got {rate_hz}")
    if mapping is not None and layout is not None:
        raise UsageError(f"{path}: give a mapping or a layout, not both")
    used = None
    if suffix in (".npy", ".npz"):
        motion, rate, file_unit = _read_array(path), float(fps), None
    else:
        markers, rate, file_unit = _read_markers(path, suffix, units, up)
        mapping = layouts.mapping_of(layout) if layout is not None else _load_mapping(mapping, path)
        if mapping is None:
            layout = layouts.detect(markers)
            mapping = layouts.mapping_of(layout) if layout else None
        used = resolve_mapping(list(markers), mapping, path)
        motion = _map_joints(markers, used, zero_is_gap=suffix != ".bvh")
    rate = float(rate_hz) if rate_hz is not None else rate
    unit = units or file_unit or DEFAULT_UNITS[suffix]
    scale = UNIT_TO_M[unit]
    motion = motion * scale
    if up == "y":
        motion = motion @ _Y_UP_TO_Z_UP.T
    height = check_body_size(motion, scale, unit, path) if check_height else standing_height_m(motion)
    frames_in = len(motion)
    motion = fill_gaps(motion, rate, fill_gap_s, long_gaps, source=str(path))
    if smooth_hz:
        motion = smooth(motion, rate, smooth_hz)
    motion = resample(motion, rate, fps)
    if len(motion) < 2:
        raise UsageError(f"{path}: {len(motion)} frame(s) at {fps:g} Hz; a recording needs at least 2")
    info = {"format": suffix[1:], "rate_hz": rate, "units": unit, "up": up, "layout": layout,
            "mapping": used, "height_m": height, "frames_in": frames_in}
    return root_centre(motion).astype(np.float32), info


def load_motion(path, fps: float = FPS, mapping=None, smooth_hz: float | None = None, fill_gap_s: float = 0.5,
                long_gaps: str = "error", units: str | None = None, up: str | None = None,
                layout: str | None = None, rate_hz: float | None = None, check_height: bool = True) -> np.ndarray:
    """Read a motion file. Returns (T, 22, 3) float32 metres, Z up, root-centred, at `fps`."""
    return load_motion_info(path, fps, mapping, layout, smooth_hz, fill_gap_s, long_gaps, units, up, rate_hz,
                            check_height)[0]


def read_stored_array(path) -> np.ndarray:
    """The array a .npy holds, or a .npz's 'poses' or 'motion' array (or its only one), as stored;
    UsageError naming the file otherwise."""
    path = Path(path)
    if path.stat().st_size == 0:
        raise UsageError(f"{path}: empty file")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # numpy raises several types for a file that is not an array
        raise UsageError(f"{path}: not a readable .npy/.npz array ({type(exc).__name__})") from None
    if isinstance(data, np.lib.npyio.NpzFile):
        keys = list(data.files)
        key = next((k for k in ("poses", "motion") if k in keys), keys[0] if len(keys) == 1 else None)
        if key is None:
            raise UsageError(f"{path}: NPZ needs a 'poses' or 'motion' array (has {', '.join(keys) or 'none'})")
        data = data[key]
    return data


def _read_array(path: Path) -> np.ndarray:
    data = read_stored_array(path)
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
