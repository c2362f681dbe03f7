"""`dancer evaluate`'s unseen song: real music from the dataset when it has some, and the report
says where it came from; the listening verdict needs > 2 standard errors over >= 2 units."""

from __future__ import annotations

import numpy as np
import soundfile as sf

from engine import cli
from export.evaluate.conditions import unseen_songs
from export.evaluate.report import listening_shown
from export.evaluate.scores import NLL_BLOCK_S
from export.data.dataset import load_dataset
from motion_files import tsv_text, world_motion

SR = 22_050


def _song(path, hz):
    t = np.arange(int(4.0 * SR)) / SR
    sf.write(path, 0.3 * np.sin(2 * np.pi * hz * t) * (np.sin(2 * np.pi * 2 * t) > 0), SR, subtype="PCM_16")
    return str(path)


def _folder(tmp_path, stimuli):
    (tmp_path / "take.tsv").write_text(tsv_text(world_motion(720, 240.0), 240))
    ds = tmp_path / "ds"
    for i, (stim, split) in enumerate(stimuli):
        song = _song(tmp_path / f"{stim}.wav", 200 + 300 * i)
        assert cli.main(["dataset", "add", str(ds), str(tmp_path / "take.tsv"), "--audio", song, "--id", f"rec{i}",
                         "--stimulus", stim, "--split", split]) == 0
    return ds


def test_unseen_is_another_recordings_song_not_danced_by_the_test_recording(tmp_path):
    ds = load_dataset(_folder(tmp_path, [("waltz", "test"), ("waltz", "train"), ("tango", "val")]))
    test = ds.split("test")
    feats, info = unseen_songs(ds, test, 90)
    assert info[0]["kind"] == "recording" and info[0]["stimulus"] == "tango" and "rec2" in info[0]["source"]
    np.testing.assert_array_equal(feats[0], ds.recordings[2].features)  # tango's features, not the waltz's


def test_declared_song_wins_and_a_single_song_dataset_says_synthesised(tmp_path):
    root = _folder(tmp_path, [("waltz", "test"), ("waltz", "train"), ("waltz", "val")])
    _, info = unseen_songs(load_dataset(root), load_dataset(root).split("test"), 90)
    assert info[0]["kind"] == "synthesised" and "not real music" in info[0]["source"]
    assert cli.main(["dataset", "unseen", str(root), _song(tmp_path / "held.wav", 1234)]) == 0
    assert cli.main(["dataset", "unseen", str(root), str(tmp_path / "waltz.wav")]) == 2  # danced to: not unseen
    ds = load_dataset(root)
    feats, info = unseen_songs(ds, ds.split("test"), 90)
    assert info[0]["kind"] == "declared" and "audio/unseen.wav" in info[0]["source"]
    assert not np.allclose(feats[0], ds.split("test")[0].features)


def test_listening_needs_two_standard_errors_over_two_units():
    assert listening_shown({"mean": 1.0, "sem": 0.3, "n": 4})
    assert not listening_shown({"mean": 1.1, "sem": 0.6, "n": 4})  # +1.1 +- 0.6: within 2 s.e.
    assert not listening_shown({"mean": 5.0, "sem": 0.0, "n": 1})  # one block: no standard error
    assert not listening_shown({"mean": -3.0, "sem": 0.1, "n": 9})
    assert NLL_BLOCK_S >= 20
