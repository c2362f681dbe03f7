"""Layout presets: how common marker sets and BVH joint-name families map to the contract's 22 joints.

A layout is joint -> marker | {marker: weight} (export/data/readers.py's mapping format: a weighted mean,
negative weights extrapolate). Names match case-insensitively and without a "namespace:" prefix, so
"mixamo" also reads files whose joints are plain "Hips", "LeftArm" ... End Sites are named
"PARENT_end" by the BVH reader.

    qualisys   the seed lab's Qualisys export: the 22 MoCap Toolbox markers (Head, neck, lsho ...)
    bandai     Bandai Namco Research motion dataset BVH (Hips, Spine, Chest, UpperArm_L ...; the End
               Sites have zero offsets, so the hand centre and the toe tip are extrapolated)
    cmu        CMU mocap BVH conversions (Hips, LowerBack, Spine, Spine1, LeftArm, LeftForeArm ...)
    mixamo     Mixamo BVH/FBX exports (mixamorig:Hips, mixamorig:LeftArm ...)

Extrapolation: a joint the file has no marker for is placed along the bone before it, e.g. the hand
centre {"Hand_L": 1.35, "LowerArm_L": -0.35} = wrist + 0.35 x (wrist - elbow), ~8 cm past a 22 cm
forearm (the MoCap Toolbox's hand point is the middle of the hand).
"""

from __future__ import annotations

from engine.errors import UsageError
from engine.contract import JOINTS
from engine.skeleton import QUALISYS_NAMES

HAND_EXTRAPOLATION = 0.35  # hand centre beyond the wrist, as a fraction of the forearm
TOE_EXTRAPOLATION = 0.7  # toe tip beyond the ball of the foot, as a fraction of ankle -> ball


def _past(joint: str, before: str, fraction: float) -> dict[str, float]:
    """A point `fraction` of the bone before -> joint beyond `joint` (a weighted mean with a negative weight)."""
    return {joint: 1.0 + fraction, before: -fraction}


def _sided(template: dict[str, object], left: str, right: str) -> dict[str, object]:
    """Expand {"l_x": spec with "{s}"} to both sides: {s} becomes `left` / `right`."""
    out: dict[str, object] = {}
    for joint, spec in template.items():
        if not joint.startswith("l_"):
            out[joint] = spec
            continue
        for prefix, side in (("l_", left), ("r_", right)):
            if isinstance(spec, dict):
                out[prefix + joint[2:]] = {m.format(s=side): w for m, w in spec.items()}
            else:
                out[prefix + joint[2:]] = str(spec).format(s=side)
    return out


LAYOUTS: dict[str, dict[str, object]] = {
    "qualisys": dict(zip(JOINTS, QUALISYS_NAMES)),
    "contract": {j: j for j in JOINTS},
    "bandai": _sided({
        "head": "Head", "neck": "Neck", "t10": "Chest", "root": "Hips",
        "l_shoulder": "UpperArm_{s}", "l_elbow": "LowerArm_{s}", "l_wrist": "Hand_{s}",
        "l_hand": _past("Hand_{s}", "LowerArm_{s}", HAND_EXTRAPOLATION),
        "l_hip": "UpperLeg_{s}", "l_knee": "LowerLeg_{s}", "l_ankle": "Foot_{s}", "l_foot": "Toes_{s}",
        "l_toe": _past("Toes_{s}", "Foot_{s}", TOE_EXTRAPOLATION),
    }, "L", "R"),
    "cmu": _sided({
        "head": "Head", "neck": "Neck", "t10": "Spine", "root": "Hips",
        "l_shoulder": "{s}Arm", "l_elbow": "{s}ForeArm", "l_wrist": "{s}Hand", "l_hand": "{s}FingerBase",
        "l_hip": "{s}UpLeg", "l_knee": "{s}Leg", "l_ankle": "{s}Foot", "l_foot": "{s}ToeBase",
        "l_toe": "{s}ToeBase_end",
    }, "Left", "Right"),
    "mixamo": _sided({
        "head": "mixamorig:Head", "neck": "mixamorig:Neck", "t10": "mixamorig:Spine1", "root": "mixamorig:Hips",
        "l_shoulder": "mixamorig:{s}Arm", "l_elbow": "mixamorig:{s}ForeArm", "l_wrist": "mixamorig:{s}Hand",
        "l_hand": "mixamorig:{s}HandMiddle1",
        "l_hip": "mixamorig:{s}UpLeg", "l_knee": "mixamorig:{s}Leg", "l_ankle": "mixamorig:{s}Foot",
        "l_foot": "mixamorig:{s}ToeBase", "l_toe": "mixamorig:{s}Toe_End",
    }, "Left", "Right"),
}


def mapping_of(name: str) -> dict[str, object]:
    """The preset's mapping (a copy). UsageError for an unknown name."""
    if name not in LAYOUTS:
        raise UsageError(f"unknown layout {name!r}; choose from {', '.join(LAYOUTS)}")
    return {j: (dict(s) if isinstance(s, dict) else s) for j, s in LAYOUTS[name].items()}


def _names_needed(name: str) -> set[str]:
    needed = set()
    for spec in LAYOUTS[name].values():
        needed |= set(spec) if isinstance(spec, dict) else {spec}
    return needed


def _key(marker: str) -> str:
    return marker.split(":")[-1].lower()


def detect(marker_names) -> str | None:
    """The first layout whose every marker the file has (names compared as export.data.readers does), else None."""
    have = {_key(m) for m in marker_names}
    for name in LAYOUTS:
        if all(_key(m) in have for m in _names_needed(name)):
            return name
    return None
