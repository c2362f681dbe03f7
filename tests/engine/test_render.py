"""engine.render: pictures that are not blank, and the `dancer render` command's errors."""

import os
import subprocess

import numpy as np
import pytest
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


def _rgb(path):
    return np.asarray(Image.open(path).convert("RGB")).astype(int)


def _colour_mask(img, colour, tol=40):
    """Pixels within tol of a matplotlib colour (the lines are drawn in it, anti-aliased at the edges)."""
    from matplotlib.colors import to_rgb
    want = np.array(to_rgb(colour)) * 255
    return (np.abs(img - want) <= tol).all(axis=2)


def _figures(img, gap_px=20):
    """Stick figures side by side: column spans holding the side-coloured (blue / orange) bones,
    spans closer than gap_px merged into one figure. -> [(first column, last column)]."""
    limbs = (_colour_mask(img, render.SIDE_COLOUR["l"]) | _colour_mask(img, render.SIDE_COLOUR["r"])).any(axis=0)
    cols = np.flatnonzero(limbs)
    if not len(cols):
        return []
    breaks = np.flatnonzero(np.diff(cols) > gap_px)
    spans = zip(cols[np.r_[0, breaks + 1]], cols[np.r_[breaks, len(cols) - 1]])
    return [(a, b) for a, b in spans if b - a >= 10]  # a figure is ~50 px wide: no stray line ends


def _figure_difference(img) -> int:
    """The largest difference between two figures' rows of left-side (blue) pixels, in pixels."""
    blue = _colour_mask(img, render.SIDE_COLOUR["l"])
    rows = [blue[:, a:b + 1].sum(axis=1) for a, b in _figures(img)]
    return max(int(np.abs(r - s).sum()) for i, r in enumerate(rows) for s in rows[i + 1:])


def test_keyframes_png_has_figures(tmp_path):
    out = render.render_keyframes(_motion(), tmp_path / "k.png", n=4, title="t")
    assert 0.002 < _ink(out) < 0.3  # drawn, not blank, not a solid block
    img = _rgb(out)
    figs = _figures(img)
    assert len(figs) == 4, figs  # n=4 keyframes, side by side
    centres = np.array([(a + b) / 2 for a, b in figs])
    steps = np.diff(centres)
    assert steps.min() > 0.15 * img.shape[1] and steps.max() - steps.min() < 3, centres  # evenly spaced
    # the keyframes are different moments: the waving left hand (blue) is elsewhere in each. Measured
    # as the difference of the figures' rows of blue pixels, against the same picture of a dancer
    # standing still (whose figures differ only by anti-aliasing at their sub-pixel offsets)
    still = render.render_keyframes(np.repeat(_motion()[:1], 60, axis=0), tmp_path / "still.png", n=4, title="t")
    assert _figure_difference(img) > 2 * _figure_difference(_rgb(still))


def test_trajectories_png_and_gif(tmp_path):
    png = render.plot_trajectories({"a": _motion(), "b": _motion() * 0.9}, tmp_path / "t.png")
    assert 0.002 < _ink(png) < 0.3
    img = _rgb(png)
    h, w = img.shape[:2]
    rows = [img[: h // 2], img[h // 2:]]  # one row per motion: trajectories left, keyframes right
    for row in rows:
        assert len(_figures(row[:, w // 2:])) == 6  # n_keyframes
        for joint in ("l_hand", "r_hand", "r_toe"):  # (l_toe's line lies under r_toe's: side view, both still)
            assert _colour_mask(row[:, : w // 2], render.TRAJ_COLOURS[joint]).sum() > 50, joint
    # the lower row has no legend: the waving left hand's curve spans far more height than the still toe's
    left = rows[1][:, : w // 2]

    def height(joint):
        ys = np.flatnonzero(_colour_mask(left, render.TRAJ_COLOURS[joint]).any(axis=1))
        return ys.max() - ys.min()
    assert height("l_hand") > 5 * max(height("r_toe"), 1), (height("l_hand"), height("r_toe"))
    gif = render.render_animation(_motion(30), tmp_path / "a.gif", max_frames=10)
    with Image.open(gif) as im:
        assert im.n_frames == 10
        frames = []
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")).copy())
    assert all(f.shape == frames[0].shape and 0.002 < (f.min(axis=2) < 128).mean() < 0.3 for f in frames)
    # it moves: the left arm's (blue) pixels change from frame to frame (not only the time in the title);
    # the hand waves at 1 Hz, 0.1 s a frame, so only 0.2 s -> 0.3 s (the same height) may look alike
    arms = [_colour_mask(f, render.SIDE_COLOUR["l"]) for f in frames]
    assert all(a.sum() > 20 for a in arms)
    assert sum(not np.array_equal(arms[k], arms[k - 1]) for k in range(1, 10)) >= 8


@pytest.mark.slow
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
