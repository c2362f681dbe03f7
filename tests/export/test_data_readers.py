"""export.data.readers: each reader on files written here, gap filling, resampling, segment-length averaging."""

import json
import re

import numpy as np
import pytest

from engine.errors import UsageError
from engine.skeleton import INDEX, JOINTS, QUALISYS_NAMES, REST_POSE_WORLD_M, bone_lengths
from export.data import readers as data


def _world_motion(n, rate):
    """Rest pose swaying 5 cm sideways at 0.5 Hz, (n, 22, 3) metres, plus the root path."""
    t = np.arange(n) / rate
    m = np.repeat(REST_POSE_WORLD_M[None], n, axis=0).copy()
    m[:, :, 0] += 0.05 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    m[:, INDEX["l_hand"], 2] += 0.2 * np.sin(2 * np.pi * 1.0 * t)  # the hand waves at 1 Hz
    return m


def _write_tsv(path, m, rate, gaps=()):
    mm = m * 1000.0
    for j, a, b in gaps:
        mm[a:b, j] = np.nan if j % 2 else 0.0  # NaN gaps and Qualisys' zero "not seen"
    names = list(QUALISYS_NAMES)
    lines = [f"NO_OF_FRAMES\t{len(m)}", "NO_OF_CAMERAS\t12", f"NO_OF_MARKERS\t{len(names)}", f"FREQUENCY\t{rate}",
             "DATA_INCLUDED\t3D", "MARKER_NAMES\t" + "\t".join(names),
             "Frame\tTime\t" + "\t".join(f"{n} {c}" for n in names for c in "XYZ")]
    for i, row in enumerate(mm.reshape(len(m), -1)):
        lines.append(f"{i + 1}\t{i / rate:.5f}\t" + "\t".join("" if np.isnan(v) else f"{v:.3f}" for v in row))
    path.write_text("\n".join(lines) + "\n")


def test_tsv_240hz_mm_with_gaps_resampled_to_30(tmp_path):
    m = _world_motion(480, 240.0)  # 2 s
    _write_tsv(tmp_path / "take.tsv", m, 240, gaps=[(INDEX["l_hand"], 100, 130), (INDEX["head"], 200, 210)])
    got = data.load_motion(tmp_path / "take.tsv", fps=30)
    assert got.shape == (60, 22, 3) and got.dtype == np.float32
    want = (m - m[:, INDEX["root"]][:, None])[::8]
    # interior frames: resampling + spline fill within 3 mm of the truth
    assert np.abs(got[3:-3] - want[3:-3]).max() < 3e-3
    assert np.abs(got[:, INDEX["root"]]).max() == 0.0


def test_tsv_long_gap_is_reported_or_filled_linearly(tmp_path):
    m = _world_motion(480, 240.0)
    _write_tsv(tmp_path / "gap.tsv", m, 240, gaps=[(INDEX["r_knee"], 100, 300)])  # 0.83 s
    with pytest.raises(UsageError, match=r"gap.tsv.*r_knee.*0\.83 s gap"):
        data.load_motion(tmp_path / "gap.tsv")
    with pytest.warns(UserWarning, match=r"r_knee.*0\.83 s gap filled linearly"):
        got = data.load_motion(tmp_path / "gap.tsv", fps=240, long_gaps="linear")  # 240 Hz: no resampling
    # the knee across the gap: the straight line (in world space) between the frames either side
    k = INDEX["r_knee"]
    world = m.copy()
    w = (np.arange(100, 300) - 99) / (300 - 99)
    world[100:300, k] = (1 - w)[:, None] * m[99, k] + w[:, None] * m[300, k]
    want = world - world[:, INDEX["root"]][:, None]
    assert got.shape == (480, 22, 3)
    np.testing.assert_allclose(got[90:310, k], want[90:310, k], atol=2e-6)  # the file's 0.001 mm
    np.testing.assert_allclose(got, want, atol=2e-6)  # and every other joint untouched


def test_spline_fill_recovers_a_smooth_signal():
    t = np.arange(200) / 100
    x = np.zeros((200, 22, 3))
    x[:, :, 0] = 0.1 * np.sin(2 * np.pi * t)[:, None]  # a joint swinging 10 cm at 1 Hz
    holed = x.copy()
    holed[50:70, 3] = np.nan  # 0.2 s
    filled = data.fill_gaps(holed, 100.0, fill_gap_s=0.5)
    assert np.abs(filled - x).max() < 1e-3  # cubic error bound ~ (0.2 s * 2 pi)^4 / 384 * 0.1 m = 0.65 mm


def test_resampling_removes_what_30_hz_cannot_hold():
    t = np.arange(2400) / 240
    x = np.zeros((2400, 1))
    x[:, 0] = np.sin(2 * np.pi * 1.0 * t) + np.sin(2 * np.pi * 50.0 * t)  # 50 Hz would alias to 10 Hz
    y = data.resample(x, 240.0, 30.0)
    assert y.shape == (300, 1)
    err = y[20:-20, 0] - np.sin(2 * np.pi * 1.0 * t[::8])[20:-20]
    assert np.abs(err).max() < 0.02


def test_butterworth_smoothing_is_zero_phase():
    t = np.arange(600) / 120
    x = np.sin(2 * np.pi * 1.0 * t)[:, None] + 0.1 * np.random.default_rng(0).normal(size=(600, 1))
    y = data.smooth(x, 120.0, 6.0)
    clean = np.sin(2 * np.pi * 1.0 * t)
    assert np.abs(y[50:-50, 0] - clean[50:-50]).max() < 0.1  # no lag: compared sample by sample


BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 50 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 20 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0
10 90 0 0 0 0 90 0 0
"""


def test_bvh_forward_kinematics_in_file_units_and_axes(tmp_path):
    (tmp_path / "s.bvh").write_text(BVH)
    markers, rate, unit = data._read_bvh(tmp_path / "s.bvh")
    assert abs(rate - 30.0) < 1e-3 and unit == "cm"  # a figure 70 units tall: centimetres
    # frame 0: Hips at (0, 90, 0) cm Y-up; the spine end 70 cm above
    assert np.allclose(markers["Hips"][0], [0, 90, 0])
    assert np.allclose(markers["Spine_end"][0], [0, 160, 0])
    # frame 1: hips moved +10 cm in x, spine rotated 90 deg about Z: the 20 cm end site points along -x
    assert np.allclose(markers["Spine"][1], [10, 140, 0])
    assert np.allclose(markers["Spine_end"][1], [-10, 140, 0], atol=1e-9)


def test_bvh_y_up_becomes_z_up_facing_plus_y(tmp_path):
    (tmp_path / "s.bvh").write_text(BVH)
    mapping = {j: "Hips" for j in JOINTS}
    mapping.update({"head": "Spine_end", "neck": "Spine"})
    got = data.load_motion(tmp_path / "s.bvh", mapping=mapping, check_height=False)
    # BVH's +Z (the figure's front) is the contract's +Y, BVH's +X (its left) the contract's -X:
    # frame 1's end site at (-10, 140, 0) cm Y-up is 0.2 m to the +X side of the spine joint.
    assert np.allclose(got[1, INDEX["head"]] - got[1, INDEX["neck"]], [0.2, 0, 0], atol=1e-6)
    assert np.allclose(got[0, INDEX["head"]], [0, 0, 0.7], atol=1e-6)


def test_bvh_with_a_mapping_gives_22_joints(tmp_path):
    (tmp_path / "s.bvh").write_text(BVH)
    mapping = {j: "Hips" for j in JOINTS}
    mapping.update({"head": "Spine_end", "neck": {"Spine": 1.0, "Spine_end": 1.0}})
    del mapping["t10"]  # midpoint of neck and root
    (tmp_path / "map.json").write_text(json.dumps(mapping))
    got = data.load_motion(tmp_path / "s.bvh", mapping=tmp_path / "map.json", check_height=False)
    assert got.shape == (2, 22, 3)
    assert np.allclose(got[0, INDEX["neck"]], [0, 0, 0.6], atol=1e-6)  # weighted mean of 0.5 and 0.7
    assert np.allclose(got[0, INDEX["t10"]], [0, 0, 0.3], atol=1e-6)


def test_c3d_written_with_ezc3d(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    m = _world_motion(240, 120.0)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [120.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(JOINTS)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, 22, len(m)))
    pts[:3] = np.transpose(m * 1000.0, (2, 1, 0))
    c["data"]["points"] = pts
    c.write(str(tmp_path / "t.c3d"))
    got = data.load_motion(tmp_path / "t.c3d", fps=30)
    want = (m - m[:, INDEX["root"]][:, None])[::4]
    assert got.shape == (60, 22, 3)
    assert np.abs(got[3:-3] - want[3:-3]).max() < 3e-3


def test_npy_and_npz_pass_through(tmp_path):
    m = (_world_motion(30, 30.0) - REST_POSE_WORLD_M[INDEX["root"]]).astype(np.float32)
    np.save(tmp_path / "a.npy", m.reshape(30, 66))
    np.savez(tmp_path / "b.npz", poses=m)
    for f in ("a.npy", "b.npz"):
        got = data.load_motion(tmp_path / f)
        assert np.allclose(got, m - m[:, INDEX["root"]][:, None], atol=1e-6)


def test_average_segment_lengths_makes_bodies_equal():
    small = _world_motion(10, 30.0)
    big = small * 1.2
    a, b = data.average_segment_lengths([small, big])
    mean = 0.5 * (bone_lengths(small).mean(axis=0) + bone_lengths(big).mean(axis=0))  # over all frames
    assert np.allclose(bone_lengths(a), mean, atol=1e-5) and np.allclose(bone_lengths(b), mean, atol=1e-5)
    assert np.allclose(a[:, INDEX["root"]], small[:, INDEX["root"]], atol=1e-6)


def test_bad_input_is_a_one_line_usage_error_naming_the_file(tmp_path):
    """The short forms; the full table of malformed files (each kind, with line numbers) is MALFORMED."""
    for name, text, problem in [
        ("x.mov", "", "unknown motion file type"),
        ("x.tsv", "hello\n1\t2\n", "no MARKER_NAMES"),
        ("x.tsv", "MARKER_NAMES\tHead\nFREQUENCY\tfast\n1\t2\t3\n", "unreadable frame rate"),
        ("x.bvh", "HIERARCHY\nROOT a\n{\nOFFSET 0 0\n", "line 4: OFFSET needs 3 numbers"),
        ("x.c3d", "not a c3d", "not a readable C3D"),
    ]:
        (tmp_path / name).write_text(text)
        with pytest.raises(UsageError, match=problem) as info:
            data.load_motion(tmp_path / name)
        assert name in str(info.value) and "\n" not in str(info.value)


def test_missing_joints_are_named(tmp_path):
    m = _world_motion(24, 240.0)
    _write_tsv(tmp_path / "few.tsv", m, 240)
    text = (tmp_path / "few.tsv").read_text().replace("\tlknee\t", "\tknee_l\t")
    (tmp_path / "few.tsv").write_text(text)
    with pytest.raises(UsageError, match="missing joints l_knee"):
        data.load_motion(tmp_path / "few.tsv")


# ---------------------------------------------------------------- malformed files, units, real BVH

from motion_files import BANDAI, bvh_text, malformed, tsv_text, world_motion  # noqa: E402

@pytest.fixture(scope="module")
def malformed_cases(tmp_path_factory):
    return malformed(tmp_path_factory.mktemp("malformed"))


def test_every_malformed_file_is_one_line_naming_file_and_problem(malformed_cases):
    wrong = []
    for kind, path, problem in malformed_cases:
        try:
            data.load_motion(path)
            wrong.append(f"{kind} {path.name}: read without an error")
        except UsageError as exc:
            message = str(exc)
            if "\n" in message or not message.startswith(str(path)) or not re.search(problem, message):
                wrong.append(f"{kind} {path.name}: {message!r} (wanted {problem!r})")
    assert not wrong, "\n".join(wrong)
    kinds = {k for k, _, _ in malformed_cases}
    assert kinds == {"truncated", "ragged", "wrong header", "missing channel", "NaN rows", "empty", "wrong units"}


def test_tsv_first_data_row_starting_with_nan_is_data(tmp_path):
    m = world_motion(48, 240.0)
    m[0, 0] = np.nan  # the Head marker unseen in frame 1: the row starts ... after Frame/Time
    text = tsv_text(m, 240).splitlines()
    # no Frame/Time columns: the first data row begins with NaN itself
    lines = [s for s in text if not s.startswith("Frame\t")]
    lines = [s if not s[:1].isdigit() else s.split("\t", 2)[2] for s in lines]
    lines = [s.replace("\t", "NaN\t", 1) if s.startswith("\t") else s for s in lines]
    (tmp_path / "nan_first.tsv").write_text("\n".join(lines) + "\n")
    got = data.load_motion(tmp_path / "nan_first.tsv", fps=240)
    assert got.shape == (48, 22, 3)  # no row dropped as a header
    want = m - m[:, INDEX["root"]][:, None]
    assert np.abs(got[1:] - want[1:]).max() < 1e-5 and np.isfinite(got[0]).all()


@pytest.mark.parametrize("units, scale", [("m", 1.0), ("cm", 100.0), ("mm", 1000.0)])
def test_units_are_honoured_by_every_reader(tmp_path, units, scale):
    m = world_motion(24, 30.0)
    want = m - m[:, INDEX["root"]][:, None]
    (tmp_path / "a.tsv").write_text(tsv_text(m, 30, scale=scale))  # no UNITS line
    np.save(tmp_path / "a.npy", (m * scale).astype(np.float32))
    for name in ("a.tsv", "a.npy"):
        got, info = data.load_motion_info(tmp_path / name, units=units)
        assert info["units"] == units and np.abs(got - want).max() < 1e-4 + 1e-3 / scale  # 3 decimals written
        assert abs(info["height_m"] - 1.60) < 0.01  # the head joint at 1.62 m, the toes at 0.02 m
    # the UNITS line is read when no units are given
    (tmp_path / "b.tsv").write_text(tsv_text(m, 30, scale=scale, units=units))
    assert np.abs(data.load_motion(tmp_path / "b.tsv") - want).max() < 1e-4 + 1e-3 / scale


def test_full_body_bvh_with_the_bandai_layout_stands_faces_plus_y(tmp_path):
    (tmp_path / "body.bvh").write_text(bvh_text(60))
    got, info = data.load_motion_info(tmp_path / "body.bvh")
    assert info["layout"] == "bandai" and info["units"] == "cm" and info["up"] == "y"
    rest = REST_POSE_WORLD_M - REST_POSE_WORLD_M[INDEX["root"]]
    for j in ("head", "l_shoulder", "r_hip", "l_knee", "r_ankle"):  # where the skeleton put them, frame 0
        assert np.allclose(got[0, INDEX[j]], rest[INDEX[j]], atol=1e-4), j
    assert abs(data.facing_deg(got)) < 1.0
    assert got[:, INDEX["l_shoulder"], 0].mean() < 0 < got[:, INDEX["r_shoulder"], 0].mean()


def test_z_up_bvh(tmp_path):
    text = bvh_text(30)
    (tmp_path / "y.bvh").write_text(text)
    # the same figure written Z up: every offset and root position (x, y, z) -> (-x, z, y), rotations
    # about Y become rotations about Z (the elbows bend about Xrotation in both)
    lines = []
    for line in text.splitlines():
        t = line.split()
        if t[:1] == ["OFFSET"]:
            x, y, z = (float(v) for v in t[1:])
            line = line.split("OFFSET")[0] + f"OFFSET {-x} {z} {y}"
        elif line[:1] in "-0123456789" and len(t) > 3:
            vals = [float(v) for v in t]
            vals[:3] = [-vals[0], vals[2], vals[1]]
            line = " ".join(str(v) for v in vals)
        lines.append(line)
    (tmp_path / "z.bvh").write_text("\n".join(lines) + "\n")
    y = data.load_motion(tmp_path / "y.bvh")
    z, info = data.load_motion_info(tmp_path / "z.bvh", up="z")
    assert info["up"] == "z"
    assert np.abs(z[0] - y[0]).max() < 1e-5  # the rest frame (elbow rotations are 0 at t = 0)
    assert abs(data.facing_deg(z)) < 1.0 and 1.5 < data.standing_height_m(z) < 1.7


def test_bvh_position_channels_replace_the_offset_and_match_bvhio(tmp_path):
    import bvhio  # an independent reader (the dev extra): the cross-check must run in CI, not skip
    text = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 50 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 20 5
      CHANNELS 3 Yrotation Xrotation Zrotation
      End Site
      {
        OFFSET 0 10 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 0 30 0 0 0 0 0 0 0
10 91 -3 20 -35 12 2 31 1 5 10 -15 40 -25 60
-4 92 6 -170 80 33 -1 29 -2 -90 45 135 -120 10 -5
"""
    (tmp_path / "p.bvh").write_text(text)
    markers, _, _ = data._read_bvh(tmp_path / "p.bvh")
    assert np.allclose(markers["Spine"][0] - markers["Hips"][0], [0, 30, 0])  # the channel, not 50 + 30
    root = bvhio.readAsHierarchy(str(tmp_path / "p.bvh"))
    for f in range(3):
        root.loadPose(f)
        for joint, _, _ in root.layout():
            assert np.abs(markers[joint.Name][f] - np.array(joint.PositionWorld)).max() < 1e-4, (f, joint.Name)


bandai = pytest.mark.skipif(not BANDAI.is_file(), reason="the Bandai BVH is not beside the repository")


@bandai
def test_bandai_bones_equal_their_offsets_the_dancer_stands_and_faces_plus_y():
    from engine.skeleton import BONES, JOINTS
    got, info = data.load_motion_info(BANDAI)
    assert info["layout"] == "bandai" and info["units"] == "cm" and got.shape == (1901, 22, 3)
    # bones that are one BVH OFFSET each (file centimetres), every frame within 1 %
    offsets_cm = {("l_shoulder", "l_elbow"): 24.3286, ("l_elbow", "l_wrist"): 22.2916, ("l_hip", "l_knee"): 39.0811,
                  ("l_knee", "l_ankle"): 40.9854, ("l_ankle", "l_foot"): 11.7543, ("neck", "head"): 6.45672,
                  ("t10", "neck"): 16.3773, ("root", "l_hip"): np.hypot(2.19248, 6.46944),
                  ("r_shoulder", "r_elbow"): 24.3289, ("r_knee", "r_ankle"): 40.9854}
    lengths = bone_lengths(got)
    names = [(JOINTS[p], JOINTS[j]) for p, j in BONES]
    for bone, cm in offsets_cm.items():
        err = np.abs(lengths[:, names.index(bone)] / (cm / 100) - 1).max()
        assert err < 0.01, (bone, err)
    assert 1.3 < info["height_m"] < 1.6
    assert abs(data.facing_deg(got[:30])) < 20  # the first second: facing +Y, the audience
    assert got[:, INDEX["l_shoulder"], 0].mean() < got[:, INDEX["r_shoulder"], 0].mean()
    assert (got[:, INDEX["head"], 2] > got[:, INDEX["root"], 2]).mean() > 0.95  # upright, Z up


@bandai
def test_bandai_world_positions_match_bvhio():
    import bvhio
    markers, _, _ = data._read_bvh(BANDAI)
    root = bvhio.readAsHierarchy(str(BANDAI))
    worst = 0.0
    for f in (0, 100, 950, 1900):
        root.loadPose(f)
        for joint, _, _ in root.layout():
            worst = max(worst, np.abs(markers[joint.Name][f] - np.array(joint.PositionWorld)).max() * 0.01)  # cm -> m
    assert worst < 1e-4
