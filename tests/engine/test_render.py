"""engine.render: pictures that are not blank, and the `dancer render` command's errors."""

import os
import subprocess

import numpy as np
from PIL import Image

from engine import render
from engine.skeleton import REST_POSE_M
from project_files import ROOT

DANCER = ROOT / ".venv" / "bin" / "dancer"
ENV = {**os.environ, "NUMBA_CACHE_DIR": str(ROOT / ".numba_cache")}


def _motion(n=60):
    t = np.arange(n) / 30
    m = np.repeat(REST_POSE_M[None], n, axis=0).copy()
    m[:, 5, 2] += 0.3 * np.sin(2 * np.pi * t)  # the left hand waves
    return m


def _ink(path):
    img = np.asarray(Image.open(path).convert("L"), dtype=float)
    return (img < 128).mean()


def test_keyframes_png_has_figures(tmp_path):
    out = render.render_keyframes(_motion(), tmp_path / "k.png", n=4, title="t")
    assert 0.002 < _ink(out) < 0.3  # drawn, not blank, not a solid block


def test_trajectories_png_and_gif(tmp_path):
    png = render.plot_trajectories({"a": _motion(), "b": _motion() * 0.9}, tmp_path / "t.png")
    assert 0.002 < _ink(png) < 0.3
    gif = render.render_animation(_motion(30), tmp_path / "a.gif", max_frames=10)
    with Image.open(gif) as im:
        assert im.n_frames == 10


def test_cli_renders_npy_and_record_npz(tmp_path):
    np.save(tmp_path / "m.npy", _motion().reshape(-1, 66).astype(np.float32))
    np.savez(tmp_path / "rec.npz", poses=_motion())
    for src, dst in (("m.npy", "m.png"), ("rec.npz", "r.gif")):
        res = subprocess.run([str(DANCER), "render", str(tmp_path / src), "--out", str(tmp_path / dst)],
                             capture_output=True, text=True, env=ENV, timeout=120)
        assert res.returncode == 0, res.stderr
        assert (tmp_path / dst).stat().st_size > 1000


def test_cli_bad_inputs_exit_2_with_one_line(tmp_path):
    (tmp_path / "bad.txt").write_text("hello")
    np.save(tmp_path / "wrong.npy", np.zeros((5, 21, 3)))
    np.savez(tmp_path / "nokey.npz", other=np.zeros((5, 66)))
    for src, out in (("bad.txt", "x.png"), ("wrong.npy", "x.png"), ("nokey.npz", "x.png"), ("missing.npy", "x.png")):
        res = subprocess.run([str(DANCER), "render", str(tmp_path / src), "--out", str(tmp_path / out)],
                             capture_output=True, text=True, env=ENV, timeout=120)
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, (src, res.stderr)
