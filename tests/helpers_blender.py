"""Helpers the bpy tests share: blobs, cameras, lights, materials, stand-in meshes, off-screen
drawing, renders to compare with Cycles and images read through Blender.
Import only after `pytest.importorskip("bpy")`; the `addon` fixture is in conftest.py."""

import math

import bpy
import numpy as np


def new_empty(name, loc, radius, scale=1.0):
    ob = bpy.data.objects.new(name, None)
    bpy.context.scene.collection.objects.link(ob)
    ob.location = loc
    ob.scale = (scale, scale, scale)
    ob.skeleton_blob.enabled = True
    ob.skeleton_blob.radius = radius
    return ob


def new_curve(name, kind, points, radius, cyclic=False):
    cu = bpy.data.curves.new(name, "CURVE")
    cu.dimensions = "3D"
    cu.resolution_u = 4
    sp = cu.splines.new(kind)
    if kind == "BEZIER":
        sp.bezier_points.add(len(points) - 1)
        for bp, p in zip(sp.bezier_points, points):
            bp.co = p
            bp.handle_left_type = bp.handle_right_type = "VECTOR"
    else:
        sp.points.add(len(points) - 1)
        for pt, p in zip(sp.points, points):
            pt.co = (*p, 1.0)
        sp.use_endpoint_u = True
        sp.order_u = 3
    sp.use_cyclic_u = cyclic
    ob = bpy.data.objects.new(name, cu)
    bpy.context.scene.collection.objects.link(ob)
    ob.skeleton_blob.enabled = True
    ob.skeleton_blob.radius = radius
    return ob


def add_camera(loc=(0, -8, 0), rot=(math.pi / 2, 0, 0), ortho=None):
    cam = bpy.data.cameras.new("cam")
    if ortho:
        cam.type, cam.ortho_scale = "ORTHO", ortho
    ob = bpy.data.objects.new("cam", cam)
    bpy.context.scene.collection.objects.link(ob)
    ob.location, ob.rotation_euler = loc, rot
    bpy.context.scene.camera = ob
    return ob


def offscreen(w, h, draw):
    """What draw() draws into a cleared w x h framebuffer in pixel coordinates, read back (rows
    top-down), as a draw handler of a region that size would."""
    import gpu
    from mathutils import Matrix

    buffer = gpu.types.GPUOffScreen(w, h)
    with buffer.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        with gpu.matrix.push_pop():
            gpu.matrix.load_matrix(Matrix.Identity(4))
            gpu.matrix.load_projection_matrix(Matrix.Identity(4))
            gpu.matrix.translate((-1.0, -1.0, 0.0))
            gpu.matrix.scale((2.0 / w, 2.0 / h))
            draw()
        pixels = np.array(fb.read_color(0, 0, w, h, 4, 0, "FLOAT").to_list(), np.float32).reshape(h, w, 4)
    buffer.free()
    return pixels[::-1]


def setup_two_blobs():
    a = new_empty("A", (-0.8, 0, 0), 1.0)
    b = new_empty("B", (0.8, 0, 0.0), 1.0)
    a.pass_index, b.pass_index = 7, 9
    add_camera()
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 64, 40, 100
    scene.skeleton_blobs.device = "CPU"
    scene.skeleton_blobs.samples = 2
    return scene


def load_pixels(path):
    """An image file's RGBA, through Blender (rows bottom to top, as Blender has them)."""
    img = bpy.data.images.load(str(path))
    w, h = img.size
    px = np.zeros(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(h, w, 4)


def load_alpha(path):
    """The alpha of an image file, through Blender (rows bottom to top)."""
    return load_pixels(path)[..., 3]


def stand_in_viewport(scene, w, h, shading="SOLID", pointer=12345):
    """A context as a 3D viewport's draw callback sees it, looking through the scene's camera
    (its matrices), w x h, in `shading` ("SOLID": the overlay draws; "RENDERED": the engine's
    view_draw does)."""
    dg = bpy.context.evaluated_depsgraph_get()

    class Region:
        width, height = w, h

        def as_pointer(self):
            return pointer

    class RegionData:
        view_matrix = scene.camera.matrix_world.inverted()
        window_matrix = scene.camera.calc_matrix_camera(dg, x=w, y=h)
        view_perspective = "PERSP"  # the camera's matrices, not its view (which would add its frame)

    class Shading:
        type = shading

    class Space:
        local_view = None

    Space.shading = Shading()

    class Context:
        engine = "SKELETON_BLOBS"
        region, region_data, space_data = Region(), RegionData(), Space()

        def __init__(self):
            self.scene = scene

        def evaluated_depsgraph_get(self):
            return bpy.context.evaluated_depsgraph_get()

    return Context()


def f12_png(scene, tmp_path):
    """The engine's F12 of `scene` saved by Blender as an 8-bit PNG (undithered), as floats; a
    Workbench render first gives background mode the GPU context that drawing needs."""
    from PIL import Image

    scene.render.dither_intensity = 0.0
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.filepath = str(tmp_path / "wb.png")
    bpy.ops.render.render(write_still=True)
    scene.render.engine = "SKELETON_BLOBS"
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):
        settings.media_type = "IMAGE"
    settings.file_format, settings.color_mode, settings.color_depth = "PNG", "RGBA", "8"
    scene.render.filepath = str(tmp_path / "f12.png")
    bpy.ops.render.render(write_still=True)
    return np.asarray(Image.open(tmp_path / "f12.png"), np.float32) / 255.0


def load_rgba(path):
    """An image file's pixels through Blender, rows from the top."""
    return load_pixels(path)[::-1]


def direct_light_cycles(scene, samples):
    """Cycles set to compare with the engine: the CPU, direct light only (as the engine lights),
    no denoising or adaptive sampling, a one-pixel box filter, a fixed seed."""
    scene.cycles.samples = samples
    scene.cycles.device = "CPU"
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.max_bounces = 0
    scene.cycles.pixel_filter_type = "BOX"
    scene.cycles.filter_width = 1.0
    scene.cycles.seed = 3


def render_still(scene, engine, path, samples, transparent=True, meshes=False):
    """One F12 by `engine` into a float EXR at path, read back (RGBA, rows from the top). Cycles
    as direct_light_cycles sets it; the engine on the CPU, drawing the scene's meshes only with
    `meshes` (else they are Cycles' stand-ins for the blobs)."""
    scene.render.engine = engine
    scene.render.film_transparent = transparent
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = str(path)
    scene.view_settings.view_transform = "Standard"
    if engine == "CYCLES":
        direct_light_cycles(scene, samples)
    else:
        scene.skeleton_blobs.samples = samples
        scene.skeleton_blobs.use_scene_meshes = meshes
    bpy.ops.render.render(write_still=True)
    return load_rgba(path)


def material(name, color=(0.8, 0.8, 0.8), principled=None):
    """A Diffuse BSDF material, or a Principled BSDF one with these inputs."""
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    if principled is None:
        node = tree.nodes.new("ShaderNodeBsdfDiffuse")
        node.inputs["Color"].default_value = (*color, 1.0)
    else:
        node = tree.nodes.new("ShaderNodeBsdfPrincipled")
        node.inputs["Base Color"].default_value = (*color, 1.0)
        for key, value in principled.items():
            node.inputs[key].default_value = value
    tree.links.new(node.outputs[0], out.inputs["Surface"])
    return mat


def lathe(name, profile, poles, segments=96):
    """A closed mesh of revolution about Z from (radius, z, normal radial, normal z) rings and the
    poles' heights, with the exact normals as custom normals, smooth."""
    verts, normals = [], []
    for r, z, nr, nz in profile:
        for k in range(segments):
            a = 2 * math.pi * k / segments
            verts.append((r * math.cos(a), r * math.sin(a), z))
            normals.append((nr * math.cos(a), nr * math.sin(a), nz))
    bottom, top = len(verts), len(verts) + 1
    verts += [(0.0, 0.0, poles[0]), (0.0, 0.0, poles[1])]
    normals += [(0, 0, -1), (0, 0, 1)]
    faces = []
    rings = len(profile)
    for i in range(rings - 1):
        for k in range(segments):
            a, b = i * segments + k, i * segments + (k + 1) % segments
            faces.append((a, b, b + segments, a + segments))
    for k in range(segments):
        faces.append((bottom, (k + 1) % segments, k))
        last = (rings - 1) * segments
        faces.append((top, last + k, last + (k + 1) % segments))
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.shade_smooth()
    me.normals_split_custom_set_from_vertices(normals)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def sphere_mesh(name, centre, radius, rings=64):
    prof = []
    for i in range(1, rings):
        t = -math.pi / 2 + math.pi * i / rings
        prof.append((radius * math.cos(t), radius * math.sin(t), math.cos(t), math.sin(t)))
    ob = lathe(name, prof, (-radius, radius))
    ob.location = centre
    return ob


def capsule_mesh(name, a, b, radius, rings=32):
    """A capsule from a to b: two hemispheres and the cylinder between them."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    prof = []
    for i in range(1, rings + 1):
        t = -math.pi / 2 + (math.pi / 2) * i / rings
        prof.append((radius * math.cos(t), radius * math.sin(t), math.cos(t), math.sin(t)))
    for i in range(0, rings):
        t = (math.pi / 2) * i / rings
        prof.append((radius * math.cos(t), length + radius * math.sin(t), math.cos(t), math.sin(t)))
    ob = lathe(name, prof, (-radius, length + radius))
    from mathutils import Vector

    ob.rotation_mode = "QUATERNION"
    ob.rotation_quaternion = Vector(tuple(b - a)).to_track_quat("Z", "Y")
    ob.location = tuple(a)
    return ob


def aim(ob, target):
    from mathutils import Vector

    ob.rotation_mode = "QUATERNION"
    ob.rotation_quaternion = (Vector(target) - ob.location).to_track_quat("-Z", "Y")


def add_light(kind, loc, target=(0.8, 0.0, 0.0), **settings):
    light = bpy.data.lights.new(kind.lower(), kind)
    for key, value in settings.items():
        setattr(light, key, value)
    ob = bpy.data.objects.new(kind.lower(), light)
    bpy.context.scene.collection.objects.link(ob)
    ob.location = loc
    aim(ob, target)
    return ob


def black_world(scene, color=(0.0, 0.0, 0.0), strength=1.0):
    world = bpy.data.worlds.new("world")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    world.color = color
    bg = next(n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground")
    bg.inputs["Color"].default_value = (*color, 1.0)
    bg.inputs["Strength"].default_value = strength
    scene.world = world
