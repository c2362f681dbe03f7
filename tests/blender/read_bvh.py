"""Run inside Blender: import a BVH with Blender's own importer and write what Blender made of it.

    blender -b --factory-startup --python tests/blender/read_bvh.py -- IN.bvh OUT.json

OUT.json: {"names": [bone names], "heads": [frame][bone][x, y, z] world positions of the pose bones'
heads at every frame of the action (its frame range, first to last), "rest_heads": {name: [x, y, z]} the armature's rest pose,
"fps": scene fps / fps_base, "frame_start", "frame_end", "action_range": the action's frame range}.
Imported with the importer's defaults (Y up, -Z forward, scale 1) and update_scene_fps /
update_scene_duration on, as a user who wants the file's timing does.
"""

import json
import sys

import bpy

import io_anim_bvh.import_bvh as blender_bvh_importer

bvh_path, out_path = sys.argv[sys.argv.index("--") + 1:][:2]
if sys.version_info >= (3, 11):
    # Blender 3.4's importer (Debian bookworm's blender) opens the file with mode 'rU', which
    # Python 3.11 removed ("invalid mode: 'rU'"); 'r' is what 'rU' meant. Nothing else changes.
    def _open_without_u(file, mode="r", *args, **kwargs):
        return open(file, mode.replace("U", ""), *args, **kwargs)

    blender_bvh_importer.open = _open_without_u
bpy.ops.import_anim.bvh(filepath=bvh_path, update_scene_fps=True, update_scene_duration=True)
scene = bpy.context.scene
arm = next(o for o in scene.objects if o.type == "ARMATURE")
names = [pb.name for pb in arm.pose.bones]
action = arm.animation_data.action
first, last = (int(round(f)) for f in action.frame_range)
heads = []
for f in range(first, last + 1):
    scene.frame_set(f)
    heads.append([list(arm.matrix_world @ pb.head) for pb in arm.pose.bones])
with open(out_path, "w") as fh:
    json.dump({"names": names, "heads": heads,
               "rest_heads": {b.name: list(arm.matrix_world @ b.head_local) for b in arm.data.bones},
               "fps": scene.render.fps / scene.render.fps_base, "frame_start": scene.frame_start,
               "frame_end": scene.frame_end, "action_range": list(action.frame_range)}, fh)
