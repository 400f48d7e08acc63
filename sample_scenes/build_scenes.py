"""Builds the sample scenes (.blend) with bpy from PyPI:

    python sample_scenes/build_scenes.py [NAME ...]      (needs skeleton_blobs importable)

two_points    two point blobs colliding, animated (scaled single layer)
point_line    a point blob pressing into a Bezier line blob, animated
paper_mixed   the paper's mixed scene: 5 point blobs and 2 line blobs, animated
dual_layer    Gascuel's dual layer: a stiff blob pushing into a soft one, animated
lit_shot      blobs in Principled materials under an area key light, a sun and the world,
              casting shadows on each other and on a line blob floor, animated
"""

import math
import os
import sys

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))


def new_scene(model="SINGLE_LAYER_SCALED", frames=48, size=(640, 360)):
    import skeleton_blobs

    bpy.ops.wm.read_factory_settings(use_empty=True)
    if not hasattr(bpy.types.Scene, "skeleton_blobs"):
        skeleton_blobs.register()
    scene = bpy.context.scene
    scene.render.engine = "SKELETON_BLOBS"
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.frame_start, scene.frame_end = 1, frames
    scene.skeleton_blobs.model = model
    scene.skeleton_blobs.samples = 8
    vl = scene.view_layers[0]
    vl.use_pass_z = vl.use_pass_normal = vl.use_pass_object_index = True
    return scene


def camera(scene, location, target=(0, 0, 0), lens=50):
    cam = bpy.data.cameras.new("Camera")
    cam.lens = lens
    cam.clip_start, cam.clip_end = 0.1, 100
    ob = bpy.data.objects.new("Camera", cam)
    scene.collection.objects.link(ob)
    ob.location = location
    track = ob.constraints.new("TRACK_TO")
    aim = bpy.data.objects.new("Camera Target", None)
    aim.location = target
    scene.collection.objects.link(aim)
    track.target = aim
    track.track_axis, track.up_axis = "TRACK_NEGATIVE_Z", "UP_Y"
    scene.camera = ob
    return ob


def point_blob(scene, name, location, radius, color, pass_index=0):
    ob = bpy.data.objects.new(name, None)
    ob.empty_display_type = "SPHERE"
    ob.empty_display_size = radius
    ob.location = location
    s = ob.skeleton_blob
    s.enabled, s.radius, s.color = True, radius, color
    ob.pass_index = pass_index
    scene.collection.objects.link(ob)
    return ob


def line_blob(scene, name, points, radius, color, kind="BEZIER", cyclic=False, pass_index=0):
    curve = bpy.data.curves.new(name, "CURVE")
    curve.dimensions = "3D"
    curve.resolution_u = 12
    sp = curve.splines.new(kind)
    if kind == "BEZIER":
        sp.bezier_points.add(len(points) - 1)
        for bp, p in zip(sp.bezier_points, points):
            bp.co = p
            bp.handle_left_type = bp.handle_right_type = "AUTO"
    else:
        sp.points.add(len(points) - 1)
        for pt, p in zip(sp.points, points):
            pt.co = (*p, 1.0)
        if kind == "NURBS":
            sp.use_endpoint_u = True
            sp.order_u = min(4, len(points))
    sp.use_cyclic_u = cyclic
    ob = bpy.data.objects.new(name, curve)
    s = ob.skeleton_blob
    s.enabled, s.radius, s.color = True, radius, color
    ob.pass_index = pass_index
    scene.collection.objects.link(ob)
    return ob


def keys(ob, path, frames_values):
    for frame, value in frames_values:
        setattr(ob, path, value)
        ob.keyframe_insert(path, frame=frame)


def two_points():
    scene = new_scene()
    a = point_blob(scene, "Red Blob", (-1.4, 0, 0), 1.0, (0.8, 0.18, 0.12), 1)
    b = point_blob(scene, "Blue Blob", (1.4, 0, 0), 1.0, (0.15, 0.35, 0.85), 2)
    keys(a, "location", [(1, (-1.6, 0, 0)), (24, (-0.55, 0, 0)), (48, (-1.6, 0, 0))])
    keys(b, "location", [(1, (1.6, 0, 0)), (24, (0.55, 0, 0)), (48, (1.6, 0, 0))])
    camera(scene, (2.5, -7.5, 2.2))
    return scene


def point_line():
    scene = new_scene()
    line_blob(scene, "Line Blob", [(-3, 0, 0), (0, 0, 0.3), (3, 0, 0)], 0.6, (0.85, 0.85, 0.8), pass_index=1)
    p = point_blob(scene, "Pressing Blob", (0, 0, 2.0), 0.9, (0.8, 0.25, 0.2), 2)
    keys(p, "location", [(1, (-1.0, 0, 2.2)), (24, (0.0, 0, 1.05)), (48, (1.0, 0, 2.2))])
    keys(p.skeleton_blob, "radius", [(1, 0.8), (24, 1.0), (48, 0.8)])
    camera(scene, (3.0, -8.0, 3.5), target=(0, 0, 0.6))
    return scene


def paper_mixed():
    scene = new_scene()
    pts = [((-1.7, 0, 0.1), 1.0, (0.8, 0.18, 0.12)), ((0.1, 0.2, 0.0), 0.9, (0.15, 0.35, 0.85)),
           ((1.8, -0.3, 0.2), 0.8, (0.2, 0.7, 0.25)), ((-0.6, 1.3, 1.4), 0.7, (0.9, 0.75, 0.15)),
           ((0.9, 1.1, 1.3), 0.75, (0.55, 0.25, 0.75))]
    for i, (loc, r, col) in enumerate(pts):
        ob = point_blob(scene, f"Point {i + 1}", loc, r, col, i + 1)
        x, y, z = loc
        keys(ob, "location", [(1, (x * 1.15, y, z)), (24, (x * 0.85, y * 0.9, z * 0.9)), (48, (x * 1.15, y, z))])
    line_blob(scene, "Arch", [(-2.8, 0.6, -1.1), (-1.0, 0.8, -0.5), (1.0, 0.6, -0.6), (2.9, 0.4, -1.2)], 0.55,
              (0.85, 0.85, 0.8), pass_index=6)
    ring = line_blob(scene, "Ring", [(0, -1.6, 1.5), (1.0, -1.6, 2.2), (0, -1.6, 2.9), (-1.0, -1.6, 2.2)], 0.3,
                     (0.9, 0.45, 0.1), kind="NURBS", cyclic=True, pass_index=7)
    keys(ring, "rotation_euler", [(1, (0, 0, 0)), (48, (0, math.radians(90), 0))])
    camera(scene, (8.0, -11.5, 6.8), target=(0, 0.1, 0.2), lens=72)
    return scene


def dual_layer():
    scene = new_scene(model="DUAL_LAYER")
    soft = point_blob(scene, "Soft Blob", (0.9, 0, 0), 1.1, (0.3, 0.65, 0.9), 1)
    soft.skeleton_blob.stiffness = 1.2
    stiff = point_blob(scene, "Stiff Blob", (-1.2, 0, 0), 0.9, (0.9, 0.5, 0.15), 2)
    stiff.skeleton_blob.stiffness = 2.9
    keys(stiff, "location", [(1, (-2.3, 0, 0)), (24, (-0.75, 0, 0.1)), (48, (-2.3, 0, 0))])
    line_blob(scene, "Floor Line", [(-3, 0.3, -1.6), (3, 0.3, -1.6)], 0.5, (0.8, 0.8, 0.75), kind="POLY",
              pass_index=3)
    camera(scene, (2.0, -8.0, 2.5), target=(0, 0, -0.2))
    return scene


def principled(name, color, roughness, metallic=0.0):
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    node = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    node.inputs["Base Color"].default_value = (*color, 1.0)
    node.inputs["Roughness"].default_value = roughness
    node.inputs["Metallic"].default_value = metallic
    mat.diffuse_color = (*color, 1.0)  # the viewport's Solid shading
    return mat


def light(scene, kind, name, location, target, **settings):
    data = bpy.data.lights.new(name, kind)
    for key, value in settings.items():
        setattr(data, key, value)
    ob = bpy.data.objects.new(name, data)
    ob.location = location
    scene.collection.objects.link(ob)
    track = ob.constraints.new("TRACK_TO")
    aim = bpy.data.objects.new(f"{name} Target", None)
    aim.location = target
    scene.collection.objects.link(aim)
    track.target = aim
    track.track_axis, track.up_axis = "TRACK_NEGATIVE_Z", "UP_Y"
    return ob


def lit_shot():
    scene = new_scene()
    scene.skeleton_blobs.samples = 24  # soft shadows and the world's occlusion converge with the samples
    scene.render.film_transparent = False
    world = bpy.data.worlds.new("World")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    bg = next(n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground")
    bg.inputs["Color"].default_value = (0.42, 0.5, 0.62, 1.0)
    bg.inputs["Strength"].default_value = 0.25
    world.color = (0.42, 0.5, 0.62)
    scene.world = world
    floor = line_blob(scene, "Floor", [(-6, 0.5, -1.6), (6, 0.5, -1.6)], 1.0, (0.8, 0.8, 0.8), kind="POLY",
                      pass_index=1)
    floor.data.materials.append(principled("Clay", (0.75, 0.72, 0.68), 0.8))
    blobs = [("Copper", (-1.5, 0, 0.05), 1.0, principled("Copper", (0.95, 0.55, 0.35), 0.3, 1.0)),
             ("Glossy Red", (0.4, 0.2, 0.0), 0.9, principled("Glossy Red", (0.8, 0.12, 0.08), 0.15)),
             ("Matte Blue", (2.0, -0.2, 0.15), 0.8, principled("Matte Blue", (0.15, 0.3, 0.8), 0.9))]
    for i, (name, loc, r, mat) in enumerate(blobs):
        ob = point_blob(scene, name, loc, r, mat.diffuse_color[:3], i + 2)
        ob.skeleton_blob.material = mat
        x, y, z = loc
        keys(ob, "location", [(1, (x * 1.2, y, z + 0.4)), (24, (x * 0.85, y, z)), (48, (x * 1.2, y, z + 0.4))])
    light(scene, "AREA", "Key", (-4.0, -5.0, 5.0), (0, 0, 0), energy=1000.0, shape="DISK", size=2.5)
    light(scene, "SUN", "Rim", (4.0, 6.0, 4.0), (0, 0, 0), energy=2.0, angle=math.radians(3))
    camera(scene, (3.5, -9.5, 3.2), target=(0.2, 0, -0.3), lens=45)
    return scene


SCENES = {"two_points": two_points, "point_line": point_line, "paper_mixed": paper_mixed, "dual_layer": dual_layer,
          "lit_shot": lit_shot}


def main(names):
    for name in names or SCENES:
        SCENES[name]()  # factory settings, preferences included, then the scene
        path = os.path.join(HERE, f"{name}.blend")
        bpy.context.preferences.filepaths.save_version = 0  # no .blend1 backup: git keeps the old scene
        bpy.ops.wm.save_as_mainfile(filepath=path, compress=True)
        print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1:])
