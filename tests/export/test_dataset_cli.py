"""`dancer dataset add` / `check`: real files in, a contract dataset folder out, bad input refused whole."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
import soundfile as sf

from engine import cli
from engine.skeleton import BONES, INDEX, JOINTS, bone_lengths
from export.data import readers as data
from export.data.dataset import load_dataset
from export.data.cli import auto_splits
from motion_files import BANDAI, bvh_text, malformed, tsv_text, world_motion

SR = 22_050


def _song(path, seconds=4.0, click_at_s=1.0):
    """Quiet noise with one loud click at click_at_s: where the song's t = 0 went is measurable."""
    a = 0.01 * np.random.default_rng(0).standard_normal(int(seconds * SR))
    i = int(click_at_s * SR)
    a[i:i + 200] = 0.9
    sf.write(path, a, SR, subtype="PCM_16")
    return path


def _add(*args) -> int:
    return cli.main(["dataset", "add", *map(str, args)])


def _snapshot(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture()
def files(tmp_path):
    (tmp_path / "take.tsv").write_text(tsv_text(world_motion(720, 240.0), 240))  # 3 s at 240 Hz, mm
    (tmp_path / "body.bvh").write_text(bvh_text(90))
    np.save(tmp_path / "poses.npy", world_motion(180, 60.0).astype(np.float32))  # 3 s at 60 Hz, metres
    return tmp_path, _song(tmp_path / "song.wav")


def test_add_three_formats_gives_a_folder_load_dataset_reads(files, capsys):
    src, song = files
    ds = src / "ds"
    assert _add(ds, src / "take.tsv", "--audio", song) == 0
    assert _add(ds, src / "body.bvh", "--audio", song, "--split", "val") == 0
    assert _add(ds, src / "poses.npy", "--audio", song, "--fps", "60", "--split", "test") == 0
    assert "added poses: 90 frames (3.0 s)" in capsys.readouterr().out
    loaded = load_dataset(ds)
    assert [r.id for r in loaded.recordings] == ["take", "body", "poses"]
    for rec in loaded.recordings:
        assert rec.motion.dtype == np.float32 and rec.motion.shape == (90, 22, 3)
        assert np.abs(rec.motion[:, INDEX["root"]]).max() == 0.0
        assert 1.5 < data.standing_height_m(rec.motion) < 1.7
        info = sf.info(str(rec.audio_path))
        assert info.samplerate == SR and abs(info.frames - 3.0 * SR) <= 1  # exactly the motion's length
    manifest = json.loads((ds / "manifest.json").read_text())
    body = manifest["recordings"][1]["source"]
    assert body["layout"] == "bandai" and body["units"] == "cm" and body["up"] == "y"
    assert body["mapping"]["l_hand"] == {"Hand_L": 1.35, "LowerArm_L": -0.35}  # the extrapolated hand centre
    assert manifest["recordings"][0]["source"]["layout"] == "qualisys"


@pytest.mark.parametrize("offset, click_s", [(0.5, 1.5), (-0.5, 0.5), (0.0, 1.0)])
def test_offset_moves_the_music_against_the_motion(files, offset, click_s):
    src, song = files
    assert _add(src / "ds", src / "take.tsv", "--audio", song, "--offset", str(offset)) == 0
    audio, sr = sf.read(src / "ds/audio/take.wav")
    assert abs(np.argmax(audio) / sr - click_s) < 1e-3  # positive offset: the music starts later


def test_every_malformed_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    song = _song(tmp_path / "song.wav")
    ds = tmp_path / "ds"
    (tmp_path / "ok.tsv").write_text(tsv_text(world_motion(480, 240.0), 240))
    assert _add(ds, tmp_path / "ok.tsv", "--audio", song) == 0
    before = _snapshot(ds)
    capsys.readouterr()
    counts, wrong = Counter(), []
    for kind, path, _ in malformed(tmp_path / "bad"):
        rc = _add(ds, path, "--audio", song)
        err = capsys.readouterr().err.strip().splitlines()
        if rc == 2 and len(err) == 1 and path.name in err[0] and _snapshot(ds) == before:
            counts[kind] += 1
        else:
            wrong.append(f"{kind} {path.name}: rc {rc}, stderr {err}")
    assert not wrong, "\n".join(wrong)
    print(dict(counts))
    assert set(counts) == {"truncated", "ragged", "wrong header", "missing channel", "NaN rows", "empty", "wrong units"}
    # bad audio and bad options are refused the same way
    (tmp_path / "noise.wav").write_text("not audio")
    for args in (["--audio", tmp_path / "noise.wav"], ["--audio", song, "--units", "km"],
                 ["--audio", song, "--layout", "nope"], ["--audio", song, "--offset", "99"]):
        assert _add(ds, tmp_path / "ok.tsv", "--id", "other", *args) == 2
        last = capsys.readouterr().err.strip().splitlines()[-1]  # argparse prints its usage above
        assert last.startswith("dancer dataset") and "error:" in last and _snapshot(ds) == before


def test_a_failed_manifest_write_leaves_the_previous_manifest(files, capsys):
    import os

    src, song = files
    ds = src / "ds"
    assert _add(ds, src / "take.tsv", "--audio", song) == 0
    manifest = (ds / "manifest.json").read_bytes()
    (ds / f".manifest.json.{os.getpid()}.tmp").mkdir()  # the temporary file cannot be written
    assert _add(ds, src / "body.bvh", "--audio", song) == 2
    assert "manifest.json: cannot write" in capsys.readouterr().err
    assert (ds / "manifest.json").read_bytes() == manifest
    assert [r.id for r in load_dataset(ds).recordings] == ["take"]


def test_automatic_splits_are_deterministic_and_keep_two_validation_recordings():
    recs = [{"id": f"take{i:02d}", "split": "train", "split_auto": True} for i in range(12)]
    auto_splits(recs)
    counts = Counter(r["split"] for r in recs)
    assert counts == {"train": 9, "val": 2, "test": 1}
    again = [{"id": r["id"], "split": "train", "split_auto": True} for r in reversed(recs)]
    auto_splits(again)
    assert {r["id"]: r["split"] for r in again} == {r["id"]: r["split"] for r in recs}
    pinned = recs + [{"id": "mine", "split": "val", "split_auto": False}]
    auto_splits(pinned)
    assert pinned[-1]["split"] == "val" and Counter(r["split"] for r in pinned)["val"] == 2  # 1 pinned + 1 automatic
    songs = [{"id": f"take{i:02d}", "stimulus": f"song{i // 2}", "split": "train", "split_auto": True} for i in range(12)]
    auto_splits(songs)
    val = [r["stimulus"] for r in songs if r["split"] == "val"]
    assert len(val) == 2 and len(set(val)) == 2  # two songs: the shuffled-audio check compares different music
    few = [{"id": "a", "split": "train", "split_auto": True}, {"id": "b", "split": "train", "split_auto": True}]
    auto_splits(few)
    assert sorted(r["split"] for r in few) == ["train", "val"]


def test_check_prints_each_recording_and_lists_the_problems(files, capsys):
    src, song = files
    ds = src / "ds"
    for name in ("take.tsv", "body.bvh", "poses.npy"):
        assert _add(ds, src / name, "--audio", song, *(["--fps", "60"] if name.endswith(".npy") else [])) == 0
    capsys.readouterr()
    assert cli.main(["dataset", "check", str(ds)]) == 0
    out = capsys.readouterr().out
    assert "3 recordings, 1 train, 1 val, 1 test" in out and out.rstrip().endswith("ok")
    row = next(line for line in out.splitlines() if line.startswith("take "))
    assert " 90 " in row and " 3.0 " in row and " 1.60 " in row  # frames, seconds, height
    # Break it: a motion in millimetres, a missing audio file, a stretched bone
    m = np.load(ds / "motion/take.npy")
    np.save(ds / "motion/take.npy", m * 1000)
    (ds / "audio/poses.wav").unlink()
    b = np.load(ds / "motion/body.npy")
    b[::2, INDEX["l_hand"]] += 0.3
    np.save(ds / "motion/body.npy", b)
    assert cli.main(["dataset", "check", str(ds)]) == 2
    err = capsys.readouterr().err
    assert "take: standing height" in err and "poses.wav" in err and "bone l_wrist-l_hand varies" in err
    assert err.strip().splitlines()[-1].startswith("dancer dataset: error:") and "3 problem(s)" in err


@pytest.mark.skipif(not BANDAI.is_file(), reason="the Bandai BVH is not beside the repository")
def test_bandai_through_dataset_add(tmp_path):
    song = _song(tmp_path / "song.wav", seconds=70.0)
    assert _add(tmp_path / "ds", BANDAI, "--audio", song, "--layout", "bandai", "--id", "bandai") == 0
    motion = np.load(tmp_path / "ds/motion/bandai.npy")
    lengths = bone_lengths(motion).mean(axis=0)
    names = [(JOINTS[p], JOINTS[j]) for p, j in BONES]
    for bone, cm in {("l_shoulder", "l_elbow"): 24.3286, ("r_elbow", "r_wrist"): 22.2915,
                     ("l_hip", "l_knee"): 39.0811, ("r_knee", "r_ankle"): 40.9854, ("neck", "head"): 6.45672}.items():
        assert abs(lengths[names.index(bone)] / (cm / 100) - 1) < 0.01, bone
    assert 1.3 < data.standing_height_m(motion) < 1.6
    assert abs(data.facing_deg(motion[:30])) < 20
