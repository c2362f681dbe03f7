"""export.data: each reader on files written here, gap filling, resampling, segment-length averaging."""

import json

import numpy as np
import pytest

from engine.errors import UsageError
from engine.skeleton import INDEX, JOINTS, QUALISYS_NAMES, REST_POSE_WORLD_M, bone_lengths
from export import data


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
    with pytest.warns(UserWarning):
        got = data.load_motion(tmp_path / "gap.tsv", long_gaps="linear")
    assert np.isfinite(got).all()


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


def test_bvh_forward_kinematics_y_up_cm_to_z_up_m(tmp_path):
    (tmp_path / "s.bvh").write_text(BVH)
    markers, rate = data._read_bvh(tmp_path / "s.bvh")
    assert abs(rate - 30.0) < 1e-3
    # frame 0: Hips at (0, 90, 0) cm Y-up -> (0, 0, 0.9) m Z-up; the spine end 70 cm above
    assert np.allclose(markers["Hips"][0], [0, 0, 0.9])
    assert np.allclose(markers["Spine_end"][0], [0, 0, 1.6])
    # frame 1: hips moved +10 cm in x, spine rotated 90 deg about Z (Y-up): the 20 cm end site
    # points along -x from the spine joint at (0.1, 0, 1.4)
    assert np.allclose(markers["Spine"][1], [0.1, 0, 1.4])
    assert np.allclose(markers["Spine_end"][1], [-0.1, 0, 1.4], atol=1e-9)


def test_bvh_with_a_mapping_gives_22_joints(tmp_path):
    (tmp_path / "s.bvh").write_text(BVH)
    mapping = {j: "Hips" for j in JOINTS}
    mapping.update({"head": "Spine_end", "neck": {"Spine": 1.0, "Spine_end": 1.0}})
    del mapping["t10"]  # midpoint of neck and root
    (tmp_path / "map.json").write_text(json.dumps(mapping))
    got = data.load_motion(tmp_path / "s.bvh", mapping=tmp_path / "map.json")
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


@pytest.mark.parametrize("name, text, problem", [
    ("x.mov", "", "unknown motion file type"),
    ("x.tsv", "hello\n1\t2\n", "no MARKER_NAMES"),
    ("x.tsv", "MARKER_NAMES\tHead\nFREQUENCY\tfast\n1\t2\t3\n", "unreadable frame rate"),
    ("x.bvh", "HIERARCHY\nROOT a\n{\nOFFSET 0 0\n", "malformed BVH"),
    ("x.c3d", "not a c3d", "not a readable C3D"),
])
def test_bad_input_is_a_one_line_usage_error_naming_the_file(tmp_path, name, text, problem):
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
