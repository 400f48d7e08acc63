"""Run in a separate Python with another bpy (4.2, 5.0): install the extension zip, enable it, render F12.

    python blender_version_check.py EXTENSION.zip OUT_DIR [WIDTHxHEIGHT]   (BLENDER_USER_RESOURCES set by the caller)
Prints one JSON line with what it saw: the first F12's seconds (the kernel cache starts empty) and
how many kernel modules it compiled (none when the zip's shipped kernels fit).
"""

import json
import math
import os
import sys
import time

import bpy

zip_path, out = sys.argv[1], sys.argv[2]
width, height = (int(v) for v in (sys.argv[3] if len(sys.argv) > 3 else "48x32").split("x"))
bpy.ops.wm.read_factory_settings(use_empty=True)
res = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
module = "bl_ext.user_default.skeleton_blobs"
info = {"blender": bpy.app.version_string, "install": sorted(res), "enabled": module in bpy.context.preferences.addons}
scene = bpy.context.scene
for x in (-0.8, 0.8):
    ob = bpy.data.objects.new("blob", None)
    scene.collection.objects.link(ob)
    ob.location = (x, 0, 0)
    ob.skeleton_blob.enabled = True
    ob.skeleton_blob.radius = 1.0
cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
scene.collection.objects.link(cam)
cam.location, cam.rotation_euler = (0, -8, 0), (math.pi / 2, 0, 0)
scene.camera = cam
scene.render.engine = "SKELETON_BLOBS"
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = width, height, 100
scene.skeleton_blobs.device = "CPU"
if hasattr(scene.render.image_settings, "media_type"):  # Blender 5.0+
    scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
scene.render.image_settings.file_format = "OPEN_EXR_MULTILAYER"
for vl in scene.view_layers:
    vl.use_pass_z = vl.use_pass_normal = vl.use_pass_object_index = True
scene.render.filepath = os.path.join(out, "f12.exr")
t0 = time.perf_counter()
bpy.ops.render.render(write_still=True)
info["f12_seconds"] = time.perf_counter() - t0
info["written"] = os.path.exists(scene.render.filepath)
cache = bpy.utils.extension_path_user(module, path="warp_cache")
info["compiled"] = sum(1 for _, _, names in os.walk(cache) for n in names if n.endswith((".cpp", ".cu")))
info["seeded"] = sum(1 for _, _, names in os.walk(cache) for n in names if n.endswith(".o"))
# the scene's meshes: a smooth sphere with a custom-normal-free flat cube, and a text, behind the blobs
bpy.ops.mesh.primitive_uv_sphere_add(radius=1.5, location=(0, 3, 0))
sphere = bpy.context.object
sphere.data.shade_smooth()
sphere.pass_index = 5
bpy.ops.mesh.primitive_cube_add(size=1.0, location=(2.5, 2, 0))
bpy.context.object.pass_index = 6
text = bpy.data.objects.new("Title", bpy.data.curves.new("Title", "FONT"))
text.data.body = "Blobs"
text.location = (-3, 2, -1)
text.pass_index = 7
scene.collection.objects.link(text)
# a textured material on the sphere: this Blender's node API compiled into a program
mat = bpy.data.materials.new("tex")
if bpy.app.version < (5, 0, 0):
    mat.use_nodes = True
tree = mat.node_tree
bsdf = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
noise = tree.nodes.new("ShaderNodeTexNoise")
ramp = tree.nodes.new("ShaderNodeValToRGB")
mix = tree.nodes.new("ShaderNodeMix")
mix.data_type = "RGBA"
tree.links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
tree.links.new(ramp.outputs["Color"], mix.inputs[6])
tree.links.new(tree.nodes.new("ShaderNodeTexChecker").outputs["Color"], mix.inputs[7])
tree.links.new(mix.outputs[2], bsdf.inputs["Base Color"])
sphere.data.materials.append(mat)
gather = sys.modules["bl_ext.user_default.skeleton_blobs.addon.gather"]
programs = gather.nodes.Programs()
info["program"] = programs.index(mat)
info["unread"] = programs.unread
scene.render.filepath = os.path.join(out, "f12_meshes.exr")
bpy.ops.render.render(write_still=True)
info["written_meshes"] = os.path.exists(scene.render.filepath)
print("RESULT " + json.dumps(info))
