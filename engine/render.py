"""Pictures of motion: stick-figure keyframes, the paper's Figure 3 trajectories, GIF animations.

Also the `dancer render MOTION --out FILE.png|FILE.gif` command. MOTION is a .npy (T, 22, 3) or
(T, 66) metres, such as the OUT.npy that `dancer run --record OUT.npy` and `dancer generate` write,
or a .npz with the motion under key "poses".

Views are side-on (the x-z plane, Z up); keyframes are spread left to right as in the paper's
Figure 3, each one shifted by a fixed step so the figures do not overlap.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from engine.contract import FPS  # frames per second of a motion file
from engine.errors import UsageError
from engine.skeleton import BONES, INDEX, as_motion

FIGURE_STEP_M = 0.9  # metres: horizontal spacing between keyframes
TRAJ_JOINTS = ("l_hand", "r_hand", "l_toe", "r_toe")
TRAJ_COLOURS = {"l_hand": "tab:blue", "r_hand": "tab:orange", "l_toe": "tab:green", "r_toe": "tab:red"}
SIDE_COLOUR = {"l": "tab:blue", "r": "tab:orange"}
GIF_MAX_FRAMES = 300


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _bone_colour(child: int) -> str:
    from engine.skeleton import JOINTS

    name = JOINTS[child]
    return SIDE_COLOUR.get(name[0], "0.2") if name[1] == "_" else "0.2"


def _draw_figure(ax, pose: np.ndarray, dx: float = 0.0, alpha: float = 1.0) -> None:
    """One stick figure, (22, 3) metres, drawn in the x-z plane shifted by dx."""
    x, z = pose[:, 0] + dx, pose[:, 2]
    for p, c in BONES:
        ax.plot([x[p], x[c]], [z[p], z[c]], color=_bone_colour(c), lw=2, alpha=alpha, solid_capstyle="round")
    ax.scatter(x, z, s=6, color="k", alpha=alpha, zorder=3)
    from matplotlib.patches import Circle

    ax.add_patch(Circle((x[INDEX["head"]], z[INDEX["head"]] + 0.06), 0.08, fill=False, lw=1.5, color="0.2", alpha=alpha))


def _check_motion(motion) -> np.ndarray:
    try:
        m = as_motion(np.asarray(motion, dtype=np.float64))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if len(m) == 0 or not np.isfinite(m).all():
        raise UsageError("motion is empty or has non-finite values")
    return m


def _keyframe_indices(n_frames: int, n: int) -> np.ndarray:
    return np.unique(np.linspace(0, n_frames - 1, max(1, n)).round().astype(int))


def _draw_keyframes(ax, m: np.ndarray, n: int, fps: float) -> None:
    idx = _keyframe_indices(len(m), n)
    for k, i in enumerate(idx):
        _draw_figure(ax, m[i], dx=k * FIGURE_STEP_M)
        ax.text(k * FIGURE_STEP_M, m[:, :, 2].min() - 0.12, f"{i / fps:.1f} s", ha="center", fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlim(-0.6, (len(idx) - 1) * FIGURE_STEP_M + 0.6)
    ax.set_ylim(m[:, :, 2].min() - 0.2, m[:, :, 2].max() + 0.25)
    ax.set_yticks([])
    ax.set_xticks([])
    for s in ax.spines.values():
        s.set_visible(False)


def render_keyframes(motion, path_png, n: int = 8, title: str | None = None, fps: float = FPS) -> Path:
    """Draw n keyframes of a (T, 22, 3) motion side by side (side view, Z up) into a PNG."""
    m = _check_motion(motion)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * n), 3.2), dpi=100)
    _draw_keyframes(ax, m, n, fps)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path_png)
    plt.close(fig)
    return Path(path_png)


def plot_trajectories(motions: dict, path_png, fps: float = FPS, n_keyframes: int = 6) -> Path:
    """The paper's Figure 3: per label, hand and toe trajectories over time (left to right: the
    joint's x plus a drift with time, z up) above its keyframes. motions: label -> (T, 22, 3)."""
    if not motions:
        raise UsageError("plot_trajectories needs at least one motion")
    ms = {label: _check_motion(m) for label, m in motions.items()}
    plt = _plt()
    rows = len(ms)
    fig, axes = plt.subplots(rows, 2, figsize=(14, 3.0 * rows), dpi=100, squeeze=False,
                             gridspec_kw={"width_ratios": [1.0, 1.0]})
    for r, (label, m) in enumerate(ms.items()):
        ax = axes[r, 0]
        span = (len(m) - 1) * FIGURE_STEP_M / max(1, n_keyframes - 1)  # same drift as the keyframes row
        drift = np.linspace(0.0, span, len(m))
        for name in TRAJ_JOINTS:
            j = INDEX[name]
            ax.plot(m[:, j, 0] + drift, m[:, j, 2], lw=0.8, color=TRAJ_COLOURS[name], label=name)
        ax.set_title(f"{label}: hand and toe trajectories ({len(m) / fps:.1f} s, left to right)", fontsize=9)
        ax.set_ylabel("z (m)")
        ax.set_xticks([])
        if r == 0:
            ax.legend(fontsize=7, ncol=4, loc="upper right")
        _draw_keyframes(axes[r, 1], m, n_keyframes, fps)
        axes[r, 1].set_title(f"{label}: keyframes", fontsize=9)
    fig.tight_layout()
    fig.savefig(path_png)
    plt.close(fig)
    return Path(path_png)


def render_animation(motion, path_gif, fps: float = FPS, max_frames: int = GIF_MAX_FRAMES) -> Path:
    """Animated stick figure (side view) as a GIF, at most max_frames frames (subsampled in time)."""
    m = _check_motion(motion)
    stride = max(1, int(np.ceil(len(m) / max_frames)))
    frames = m[::stride]
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, ax = plt.subplots(figsize=(3, 3.5), dpi=72)
    lo, hi = m.reshape(-1, 3).min(axis=0), m.reshape(-1, 3).max(axis=0)

    def draw(k):
        ax.clear()
        _draw_figure(ax, frames[k])
        ax.set_xlim(lo[0] - 0.3, hi[0] + 0.3)
        ax.set_ylim(lo[2] - 0.1, hi[2] + 0.25)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{k * stride / fps:.1f} s", fontsize=8)
        return []

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    anim.save(str(path_gif), writer=PillowWriter(fps=max(1, round(fps / stride))))
    plt.close(fig)
    return Path(path_gif)


def load_for_render(path) -> np.ndarray:
    """A .npy (T, 22, 3)/(T, 66) or a .npz with key "poses" -> (T, 22, 3); UsageError otherwise."""
    path = Path(path)
    if path.suffix.lower() not in (".npy", ".npz"):
        raise UsageError(f"{path}: expected a .npy motion or a .npz recording, got {path.suffix or 'no extension'}")
    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    try:
        data = np.load(path, allow_pickle=False)
        if isinstance(data, np.lib.npyio.NpzFile):
            if "poses" not in data.files:
                raise UsageError(f"{path}: recording has no 'poses' array (has {', '.join(data.files)})")
            data = data["poses"]
        return as_motion(np.asarray(data, dtype=np.float64))
    except UsageError:
        raise
    except ValueError as exc:
        raise UsageError(f"{path}: {exc}") from None
    except Exception as exc:
        raise UsageError(f"{path}: unreadable ({type(exc).__name__})") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("motion", help="MOTION.npy (T, 22, 3) or (T, 66) metres (e.g. a `dancer run --record` file), "
                                       "or a .npz with key 'poses'")
    parser.add_argument("--out", required=True, help="FILE.png (keyframes) or FILE.gif (animation)")
    parser.add_argument("--keyframes", type=int, default=8, help="keyframes in a PNG")
    parser.add_argument("--fps", type=float, default=FPS)
    parser.add_argument("--title", default=None)


def main(args: argparse.Namespace) -> int:
    motion = load_for_render(args.motion)
    out = Path(args.out)
    suffix = out.suffix.lower()
    if suffix not in (".png", ".gif"):
        raise UsageError(f"--out must end in .png or .gif, got {out.name}")
    if not out.parent.exists():
        raise UsageError(f"--out folder {out.parent} does not exist")
    if suffix == ".png":
        render_keyframes(motion, out, n=args.keyframes, title=args.title or Path(args.motion).stem, fps=args.fps)
    else:
        render_animation(motion, out, fps=args.fps)
    print(f"wrote {out}")
    return 0
