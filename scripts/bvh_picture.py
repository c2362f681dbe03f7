"""Render one frame of a BVH as Blender imports it (the picture in README.md, docs/img/blender-bvh.png).

    blender -b --factory-startup --python scripts/bvh_picture.py -- IN.bvh OUT.png [FRAME]

Imports IN.bvh with Blender's own importer (its defaults: Y up, -Z forward; scale 0.01, so a
centimetre file is metres in the scene), goes to FRAME (default: the middle of the action), draws
each posed bone of the imported armature as a rod and each joint as a ball (a final render does
not draw armatures) and renders with Workbench, which needs no GPU.
"""

import math
import sys

import bpy
import io_anim_bvh.import_bvh as blender_bvh_importer
from mathutils import Vector

RESOLUTION_PX = (720, 540)
ROD_RADIUS_M = 0.018
BALL_RADIUS_M = 0.03

args = sys.argv[sys.argv.index("--") + 1:]
bvh_path, png_path = args[:2]
if sys.version_info >= (3, 11):
    # Blender 3.4's importer (Debian bookworm's blender) opens with mode 'rU', removed in Python 3.11
    def _open_without_u(file, mode="r", *a, **k):
        return open(file, mode.replace("U", ""), *a, **k)

    blender_bvh_importer.open = _open_without_u

bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=bvh_path, global_scale=0.01, update_scene_fps=True, update_scene_duration=True)
scene = bpy.context.scene
arm = next(o for o in scene.objects if o.type == "ARMATURE")
first, last = (int(round(f)) for f in arm.animation_data.action.frame_range)
scene.frame_set(int(args[2]) if len(args) > 2 else (first + last) // 2)


def rod(a: Vector, b: Vector) -> None:
    d = b - a
    if d.length < 1e-6:
        return
    bpy.ops.mesh.primitive_cylinder_add(radius=ROD_RADIUS_M, depth=d.length, location=(a + b) / 2)
    bpy.context.object.rotation_euler = d.to_track_quat("Z", "Y").to_euler()


heads = {}
for pb in arm.pose.bones:
    head, tail = arm.matrix_world @ pb.head, arm.matrix_world @ pb.tail
    heads[pb.name] = head
    if pb.parent is not None and (pb.parent.tail - pb.head).length > 1e-6:
        continue  # the rod from the parent's head reaches this head already
    bpy.ops.mesh.primitive_uv_sphere_add(radius=BALL_RADIUS_M, location=head)
for pb in arm.pose.bones:
    if pb.parent is not None:
        rod(heads[pb.parent.name], heads[pb.name])
    if not pb.children:
        rod(arm.matrix_world @ pb.head, arm.matrix_world @ pb.tail)  # the End Site
    bpy.ops.mesh.primitive_uv_sphere_add(radius=BALL_RADIUS_M, location=heads[pb.name])

centre = sum(heads.values(), Vector()) / len(heads)
bpy.ops.mesh.primitive_plane_add(size=4.0, location=(centre.x, centre.y, min(h.z for h in heads.values()) - 0.02))
bpy.ops.object.camera_add(location=centre + Vector((2.2, -3.6, 0.6)))
cam = bpy.context.object
cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
cam.data.lens = 40
scene.camera = cam
scene.render.engine = "BLENDER_WORKBENCH"
scene.display.shading.light = "STUDIO"
scene.display.shading.show_shadows = True
scene.display.shading.color_type = "SINGLE"
scene.display.shading.single_color = (0.85, 0.55, 0.25)
scene.world = bpy.data.worlds.new("backdrop")
scene.world.color = (0.75, 0.78, 0.82)
scene.render.resolution_x, scene.render.resolution_y = RESOLUTION_PX
scene.render.image_settings.color_mode = "RGB"
scene.render.image_settings.compression = 100  # smallest PNG: the picture is kept in the repository
scene.render.filepath = png_path
bpy.ops.render.render(write_still=True)
print(f"rendered frame {scene.frame_current} of {first}..{last} at {scene.render.fps / scene.render.fps_base:.3f} fps"
      f" to {png_path}; camera {tuple(round(c, 2) for c in cam.location)}, yaw {math.degrees(cam.rotation_euler.z):.0f}")
