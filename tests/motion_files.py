"""Motion files in real formats, written by the tests: a Qualisys TSV, a full-body BVH, and the
malformed variants of each (MALFORMED: kind, file, what the one-line error must say)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.skeleton import INDEX, QUALISYS_NAMES, REST_POSE_WORLD_M

BANDAI = Path(__file__).resolve().parents[2] / "shared/data/bandai-dance/dance-short_normal_001.bvh"


def world_motion(n: int, rate: float) -> np.ndarray:
    """Rest pose swaying 5 cm sideways at 0.5 Hz, the left arm swinging +-0.4 rad forward about the
    shoulder at 1 Hz (a rigid skeleton): (n, 22, 3) metres, feet on the floor."""
    t = np.arange(n) / rate
    m = np.repeat(REST_POSE_WORLD_M[None], n, axis=0).copy()
    angle = 0.4 * np.sin(2 * np.pi * 1.0 * t)
    c, s = np.cos(angle), np.sin(angle)
    shoulder = REST_POSE_WORLD_M[INDEX["l_shoulder"]]
    for j in ("l_elbow", "l_wrist", "l_hand"):
        d = REST_POSE_WORLD_M[INDEX[j]] - shoulder  # rotate (y, z) about the shoulder's x axis
        m[:, INDEX[j], 1] = shoulder[1] + c * d[1] - s * d[2]
        m[:, INDEX[j], 2] = shoulder[2] + s * d[1] + c * d[2]
    m[:, :, 0] += 0.05 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    return m


def tsv_text(m: np.ndarray, rate: float, scale: float = 1000.0, units: str | None = None,
             header_extra: tuple[str, ...] = ()) -> str:
    """A Qualisys 3D TSV of motion m (T, 22, 3) metres written as m * scale, UNITS line if `units`."""
    names = list(QUALISYS_NAMES)
    lines = [f"NO_OF_FRAMES\t{len(m)}", "NO_OF_CAMERAS\t12", f"NO_OF_MARKERS\t{len(names)}", f"FREQUENCY\t{rate}",
             "DATA_INCLUDED\t3D", *header_extra] + ([f"UNITS\t{units}"] if units else []) + [
             "MARKER_NAMES\t" + "\t".join(names),
             "Frame\tTime\t" + "\t".join(f"{n} {c}" for n in names for c in "XYZ")]
    for i, row in enumerate((m * scale).reshape(len(m), -1)):
        lines.append(f"{i + 1}\t{i / rate:.5f}\t" + "\t".join("" if np.isnan(v) else f"{v:.3f}" for v in row))
    return "\n".join(lines) + "\n"


# name, parent, the contract joint whose rest position it sits at
_BVH_TREE = [("Hips", None, "root"), ("Chest", "Hips", "t10"), ("Neck", "Chest", "neck"), ("Head", "Neck", "head")]
for _s, _side in (("L", "l_"), ("R", "r_")):
    _BVH_TREE += [(f"UpperArm_{_s}", "Chest", _side + "shoulder"), (f"LowerArm_{_s}", f"UpperArm_{_s}", _side + "elbow"),
                  (f"Hand_{_s}", f"LowerArm_{_s}", _side + "wrist"), (f"UpperLeg_{_s}", "Hips", _side + "hip"),
                  (f"LowerLeg_{_s}", f"UpperLeg_{_s}", _side + "knee"), (f"Foot_{_s}", f"LowerLeg_{_s}", _side + "ankle"),
                  (f"Toes_{_s}", f"Foot_{_s}", _side + "foot")]


def _to_bvh_axes(v: np.ndarray) -> np.ndarray:
    """Contract (x, y, z) -> a Y-up BVH facing +Z, left side +X: (-x, z, y)."""
    return np.array([-v[0], v[2], v[1]])


def bvh_text(frames: int = 60, rate: float = 30.0) -> str:
    """A Y-up centimetre BVH with Bandai joint names, the rest pose of engine.skeleton, the hips
    swaying and the elbows bending (Zrotation Xrotation Yrotation, root with positions)."""
    rest = {j: REST_POSE_WORLD_M[INDEX[c]] for j, _, c in _BVH_TREE}
    children = {}
    for j, p, _ in _BVH_TREE:
        children.setdefault(p, []).append(j)
    lines = ["HIERARCHY"]
    order = []

    def write(j, depth):
        pad = "  " * depth
        parent = next(p for n, p, _ in _BVH_TREE if n == j)
        off = _to_bvh_axes(rest[j] - rest[parent]) * 100 if parent else np.zeros(3)
        lines.append(f"{pad}{'ROOT' if parent is None else 'JOINT'} {j}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[0]:.4f} {off[1]:.4f} {off[2]:.4f}")
        chs = ("Xposition Yposition Zposition " if parent is None else "") + "Zrotation Xrotation Yrotation"
        lines.append(f"{pad}  CHANNELS {len(chs.split())} {chs}")
        order.append((j, parent is None))
        for c in children.get(j, []):
            write(c, depth + 1)
        if j not in children:
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET 0 0 0", pad + "  }"])
        lines.append(pad + "}")

    write("Hips", 0)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / rate:.7f}"]
    root = _to_bvh_axes(rest["Hips"]) * 100
    for f in range(frames):
        t = f / rate
        row = []
        for j, is_root in order:
            if is_root:
                row += [root[0] + 5 * np.sin(np.pi * t), root[1], root[2], 0.0, 0.0, 0.0]
            elif j.startswith("LowerArm"):
                row += [0.0, 30 * np.sin(2 * np.pi * t), 0.0]
            else:
                row += [0.0, 0.0, 0.0]
        lines.append(" ".join(f"{v:.5f}" for v in row))
    return "\n".join(lines) + "\n"


def _cut_inside_hierarchy(text: str) -> str:
    lines = text.splitlines()
    return "\n".join(lines[: len(lines) // 4]) + "\n"


def _replace_line(text: str, index: int, fn) -> str:
    lines = text.splitlines()
    lines[index] = fn(lines[index])
    return "\n".join(lines) + "\n"


def _tsv_data_line(text: str, k: int) -> int:
    """Index of the k-th data row (0-based; negative from the end)."""
    rows = [i for i, line in enumerate(text.splitlines()) if line[:1].isdigit()]
    return rows[k]


def malformed(dir_: Path) -> list[tuple[str, Path, str]]:
    """Write every malformed input into dir_: [(kind, file, regex the one-line error must match)]."""
    dir_ = Path(dir_)
    dir_.mkdir(parents=True, exist_ok=True)
    m = world_motion(48, 240.0)
    tsv = tsv_text(m, 240)
    bvh = bvh_text(30)
    cases = []

    def add(kind, name, text, problem):
        path = dir_ / name
        path.write_bytes(text) if isinstance(text, bytes) else path.write_text(text)
        cases.append((kind, path, problem))

    # truncated
    add("truncated", "rows_missing.tsv", "\n".join(tsv.splitlines()[:-10]) + "\n", r"38 data rows but NO_OF_FRAMES says 48")
    cut = tsv.rstrip("\n")
    add("truncated", "cut_mid_row.tsv", cut[: cut.rindex("\t", 0, len(cut) - 200)] + "\n", r"line 55: \d+ columns, expected 68")
    add("truncated", "cut_in_hierarchy.bvh", _cut_inside_hierarchy(bvh), r"ends inside HIERARCHY at line \d+ \(joint")
    add("truncated", "frames_missing.bvh", "\n".join(bvh.splitlines()[:-5]) + "\n", r"Frames: 30 but 25 frame lines")
    # ragged
    i = _tsv_data_line(tsv, 10)
    add("ragged", "extra_value.tsv", _replace_line(tsv, i, lambda s: s + "\t1.0\t2.0"), rf"line {i + 1}: 70 columns, expected 68")
    lines = bvh.splitlines()
    add("ragged", "short_frame.bvh", _replace_line(bvh, len(lines) - 3, lambda s: s.rsplit(" ", 1)[0]),
        rf"line {len(lines) - 2}: \d+ values, expected \d+")
    # wrong header
    add("wrong header", "no_marker_names.tsv", tsv.replace("MARKER_NAMES", "MARKERS"), "no MARKER_NAMES")
    add("wrong header", "bad_frequency.tsv", tsv.replace("FREQUENCY\t240", "FREQUENCY\tfast"), "unreadable frame rate")
    add("wrong header", "marker_count.tsv", tsv.replace("NO_OF_MARKERS\t22", "NO_OF_MARKERS\t23"), "NO_OF_MARKERS 23")
    add("wrong header", "no_hierarchy.bvh", bvh.replace("HIERARCHY", "HIERARCH", 1), "line 1: not a BVH file")
    add("wrong header", "no_frame_time.bvh", bvh.replace("Frame Time:", "FrameTime:"), r"line \d+: unreadable frame rate")
    # missing channel
    dropped = "\n".join(s.rsplit("\t", 1)[0] if s.startswith("Frame\t") or s[:1].isdigit() else s
                        for s in tsv.splitlines()) + "\n"  # no "rtoe Z" column
    add("missing channel", "no_rtoe_z.tsv", dropped, r"line 8: 67 columns, expected 68 .*missing channel")
    add("missing channel", "channels_count.bvh", bvh.replace("CHANNELS 3 Zrotation Xrotation Yrotation",
                                                             "CHANNELS 3 Zrotation Xrotation", 1), r"line \d+: CHANNELS 3 lists 2")
    add("missing channel", "unknown_channel.bvh", bvh.replace("Zrotation Xrotation Yrotation", "Zrotation Xrotation Wrotation", 1),
        r"unknown BVH channel 'Wrotation'")
    # NaN rows
    long_nan = world_motion(480, 240.0)
    long_nan[100:300] = np.nan
    add("NaN rows", "nan_rows.tsv", tsv_text(long_nan, 240), r"has a 0\.83 s gap from frame 100")
    all_nan = m.copy()
    all_nan[:] = np.nan
    add("NaN rows", "all_nan.tsv", tsv_text(all_nan, 240), "no frame with every joint seen")
    np.save(dir_ / "nan.npy", np.full((40, 22, 3), np.nan, np.float32))
    cases.append(("NaN rows", dir_ / "nan.npy", "no frame with every joint seen"))
    # empty
    for name in ("empty.tsv", "empty.bvh", "empty.npy", "empty.c3d"):
        add("empty", name, b"", "empty file")
    # wrong units
    add("wrong units", "metres_as_mm.tsv", tsv_text(m, 240, scale=1.0), r"looks like metres: pass --units m\b")
    add("wrong units", "mm_labelled_m.tsv", tsv_text(m, 240, scale=1000.0, units="m"), "looks like millimetres: pass --units mm")
    add("wrong units", "furlongs.tsv", tsv_text(m, 240, units="furlong"), "unknown UNITS 'furlong'")
    add("wrong units", "mm.bvh", "\n".join(_bvh_scaled(bvh, 10.0)) + "\n", "looks like millimetres: pass --units mm")
    return cases


def _bvh_scaled(text: str, factor: float) -> list[str]:
    """BVH lines with every OFFSET and root position multiplied by factor (cm -> mm with 10)."""
    out, in_motion, n_frames_seen = [], False, 0
    for line in text.splitlines():
        tokens = line.split()
        if tokens[:1] == ["OFFSET"]:
            out.append(line.split("OFFSET")[0] + "OFFSET " + " ".join(f"{float(v) * factor:.4f}" for v in tokens[1:]))
        elif in_motion and tokens and tokens[0][0] in "-0123456789" and not line.startswith("Frame"):
            vals = [float(v) for v in tokens]
            vals[:3] = [v * factor for v in vals[:3]]
            out.append(" ".join(f"{v:.5f}" for v in vals))
            n_frames_seen += 1
        else:
            in_motion = in_motion or tokens[:1] == ["MOTION"]
            out.append(line)
    return out
