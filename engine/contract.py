"""The contract in one place: every fact other tools and files rely on (docs/contract.md).

Frame rate, audio rate, skeleton, pose size, feature names, the model file's metadata and graph
names, the OSC addresses and default ports, the dataset folder's names. Every module imports these;
nothing else in engine/ or export/ writes 30, 66, 22 or 44 100 for these meanings
(tests/repository/test_repository.py checks it). This module imports nothing, so anything may import it.

Where a pose changes units: engine/normalise.py (metres <-> the model's 0..1 units); where the OSC
frame changes axes and units: engine/osc_out.py. Both read the sizes from here.
"""

from __future__ import annotations

# --- time -----------------------------------------------------------------------------------------
FPS = 30  # motion frames, feature rows and engine steps per second
FRAME_PERIOD_S = 1.0 / FPS  # seconds between frames
SAMPLE_RATE = 44_100  # Hz, the feature core's audio rate (other rates are resampled to it first)
HOP_SAMPLES = SAMPLE_RATE // FPS  # 1470 audio samples between feature rows

# --- skeleton (MoCap Toolbox 22-point layout; metres, right-handed, Z up, facing +Y) ---------------
JOINTS: tuple[str, ...] = (
    "head", "neck", "l_shoulder", "l_elbow", "l_wrist", "l_hand",
    "r_shoulder", "r_elbow", "r_wrist", "r_hand", "t10", "root",
    "l_hip", "l_knee", "l_ankle", "l_foot", "l_toe",
    "r_hip", "r_knee", "r_ankle", "r_foot", "r_toe",
)
PARENT_NAMES: dict[str, str | None] = {  # child -> parent; one bone per non-root joint (21)
    "head": "neck", "neck": "t10", "t10": "root", "root": None,
    "l_shoulder": "neck", "l_elbow": "l_shoulder", "l_wrist": "l_elbow", "l_hand": "l_wrist",
    "r_shoulder": "neck", "r_elbow": "r_shoulder", "r_wrist": "r_elbow", "r_hand": "r_wrist",
    "l_hip": "root", "l_knee": "l_hip", "l_ankle": "l_knee", "l_foot": "l_ankle", "l_toe": "l_foot",
    "r_hip": "root", "r_knee": "r_hip", "r_ankle": "r_knee", "r_foot": "r_ankle", "r_toe": "r_foot",
}
N_JOINTS = len(JOINTS)  # 22
N_COORDS = 3  # x, y, z per joint
POSE_DIM = N_JOINTS * N_COORDS  # 66 floats per pose, joint-major: x0 y0 z0 x1 ...
JOINT_SHAPE = (N_JOINTS, N_COORDS)  # a pose as (22, 3)

# --- audio features (docs/features.md) ------------------------------------------------------------
FEATURE_NAMES: tuple[str, ...] = ("pulse_clarity", "flux_low", "flux_high")  # the paper's three
BEAT_FEATURE_NAMES: tuple[str, ...] = ("beat_sin", "beat_cos")  # the online beat tracker's phase
QUICK_FEATURE_NAMES: tuple[str, ...] = ("onset", "loudness")  # short windows (0.25 s, 0.4 s): a drop, now
ALL_FEATURE_NAMES = FEATURE_NAMES + BEAT_FEATURE_NAMES + QUICK_FEATURE_NAMES  # every feature the engine computes, in order

# --- the exported model (ONNX) --------------------------------------------------------------------
METADATA_KEY = "dancer"  # metadata_props key holding the JSON below
FORMAT_VERSION = 1
REQUIRED_META = ("format_version", "fps", "joints", "features", "feature_norm", "pose_min", "pose_max",
                 "hidden", "mixtures", "sample_rate", "dataset")
INPUT_FRAME = "frame"  # [batch, POSE_DIM + F]
OUTPUTS_HEAD = ("pi_logits", "mu", "sigma")  # [batch, K], [batch, K, POSE_DIM] twice
BATCH_AXIS = "batch"


def state_names(n_layers: int) -> list[str]:
    """['h0', 'c0', 'h1', 'c1', ...]: the state inputs in the graph's order; outputs add '_out'."""
    return [f"{kind}{layer}" for layer in range(n_layers) for kind in ("h", "c")]


def graph_names(n_layers: int) -> tuple[list[str], list[str]]:
    """(input names, output names) of the single-step graph with n_layers LSTM layers."""
    states = state_names(n_layers)
    return [INPUT_FRAME, *states], [*OUTPUTS_HEAD, *[f"{s}_out" for s in states]]


# --- OSC ------------------------------------------------------------------------------------------
OSC_PREFIX = "/dancer"  # one dancer; several get OSC_PREFIX/<i>
ADDR_FRAME, ADDR_POSE, ADDR_JOINT, ADDR_FEATURES = "/frame", "/pose", "/joint/", "/features"  # after the prefix
ADDR_ERROR, ADDR_STATUS = "/error", "/status"  # control replies, after the prefix (the control messages: engine/control.py)
DEFAULT_OSC_OUT = "127.0.0.1:9000"  # where frames go
DEFAULT_OSC_IN = "127.0.0.1:9001"  # where control messages are read (loopback: docs/security.md)
DEFAULT_VIEW = "127.0.0.1:8030"  # the browser view (`dancer run --view`)
MODES = ("follow", "generate")

# --- the dataset folder ---------------------------------------------------------------------------
MANIFEST_NAME = "manifest.json"
MOTION_DIR, AUDIO_DIR = "motion", "audio"
SPLITS = ("train", "val", "test")
