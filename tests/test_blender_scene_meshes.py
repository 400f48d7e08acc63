"""The scene's meshes in the engine's pictures, against Cycles (bpy, CPU, small sizes): a wall
and blobs hiding each other, shadows both ways, the passes of meshes, Blender's object rules, and
an armature-deformed mesh refitted between frames. Cycles sees each blob as a UV sphere mesh of
its radius, hidden from the engine's render."""

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


from skeleton_blobs.backend.output import read_exr  # noqa: E402

from helpers_blender import (  # noqa: E402
    add_camera,
    add_light,
    black_world,
    direct_light_cycles,
    material,
    new_empty,
    sphere_mesh,
)

pytestmark = pytest.mark.blender


def plane(name, corners, pass_index=0, mat=None):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(c) for c in corners], [], [(0, 1, 2, 3)])
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    ob.pass_index = pass_index
    if mat is not None:
        me.materials.append(mat)
    return ob


def blob(name, centre, radius, pass_index, mat=None):
    """A point blob, and its UV sphere for Cycles (the engine's renders hide it)."""
    ob = new_empty(name, centre, radius)
    ob.pass_index = pass_index
    stand_in = sphere_mesh(f"{name}Mesh", centre, radius)
    stand_in.pass_index = pass_index
    if mat is not None:
        ob.skeleton_blob.material = mat
        stand_in.data.materials.append(mat)
    return ob, stand_in


def render_exr(scene, engine, path, samples, stand_ins=()):
    """One F12 into a multilayer EXR with the Depth, Normal and object index passes: {pass: array},
    rows from the top. The stand-ins render in Cycles only."""
    from skeleton_blobs.addon.engine import object_index_pass
    from skeleton_blobs.addon.headless import configure_output

    scene.render.engine = engine
    configure_output(scene, str(path.parent))
    scene.render.filepath = str(path)
    scene.render.film_transparent = True
    scene.view_settings.view_transform = "Standard"
    for ob in stand_ins:
        ob.hide_render = engine != "CYCLES"
    if engine == "CYCLES":
        direct_light_cycles(scene, samples)
    else:
        scene.skeleton_blobs.samples = samples
        scene.skeleton_blobs.device = "CPU"
    bpy.ops.render.render(write_still=True)
    ch = read_exr(str(path))
    layer = scene.view_layers[0].name
    return {name: ch[f"{layer}.{name}"] for name in ("Combined.R", "Combined.A", "Depth.Z", "Normal.X", "Normal.Y",
                                                     "Normal.Z", f"{object_index_pass()}.X")} | {
        "index": ch[f"{layer}.{object_index_pass()}.X"]}


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def wall_scene():
    """Seen from -y: a wall at y = 0 (index 3), blob F in front of it (index 1), blob B behind it,
    poking out past its right edge (index 2)."""
    scene = bpy.context.scene
    wall = plane("Wall", [(-2.0, 0, -1.2), (2.0, 0, -1.2), (2.0, 0, 1.2), (-2.0, 0, 1.2)], pass_index=3)
    _, f = blob("F", (-0.9, -1.5, 0.0), 0.7, 1)
    _, b = blob("B", (2.3, 1.5, 0.2), 0.8, 2)
    add_camera(loc=(0, -8, 0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 160, 100, 100
    return scene, wall, (f, b)


def test_a_wall_and_blobs_hide_each_other_as_in_cycles(addon, tmp_path):
    scene, _, stand_ins = wall_scene()
    ours = render_exr(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 4, stand_ins)
    cycles = render_exr(scene, "CYCLES", tmp_path / "cycles.exr", 4, stand_ins)
    for index in (1, 2, 3):  # each object where it is seen, hidden where the other is in front
        a, b = ours["index"] == index, cycles["index"] == index
        assert b.sum() > (60 if index == 2 else 400), (index, b.sum())
        print(f"index {index}: IoU {iou(a, b):.3f} over {b.sum()} pixels")
        assert iou(a, b) >= 0.95, (index, iou(a, b))
    assert iou(ours["Combined.A"] > 0.5, cycles["Combined.A"] > 0.5) >= 0.95
    same = (ours["index"] == cycles["index"]) & (ours["index"] > 0)
    rel = np.abs(ours["Depth.Z"] - cycles["Depth.Z"])[same] / cycles["Depth.Z"][same]
    assert np.quantile(rel, 0.95) < 2e-3, np.quantile(rel, 0.95)  # (a sphere's facets against the blob)


def test_the_meshes_passes_are_cycles(addon, tmp_path):
    """Meshes alone, smooth and flat, one with custom normals: Depth, Normal and object index as
    Cycles writes them, pixel for pixel but at the edges (Cycles' first sample is jittered)."""
    scene = bpy.context.scene
    plane("Floor", [(-3, -3, -1), (3, -3, -1), (3, 3, -1), (-3, 3, -1)], pass_index=4)
    smooth = sphere_mesh("Smooth", (-1.1, 0.0, 0.0), 0.8)  # smooth, with custom normals (the exact ones)
    smooth.pass_index = 5
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=0.8, location=(1.1, 0.3, 0.1))
    flat = bpy.context.object
    flat.pass_index = 6
    add_camera(loc=(0, -7, 3), rot=(math.radians(66), 0, 0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 128, 80, 100
    ours = render_exr(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 1)
    cycles = render_exr(scene, "CYCLES", tmp_path / "cycles.exr", 1)
    agree = ours["index"] == cycles["index"]
    assert agree.mean() >= 0.98, agree.mean()
    for index in (4, 5, 6):
        both = agree & (ours["index"] == index)
        assert both.sum() > 300, (index, both.sum())
        rel = np.abs(ours["Depth.Z"] - cycles["Depth.Z"])[both] / cycles["Depth.Z"][both]
        n_ours = np.stack([ours[f"Normal.{c}"] for c in "XYZ"], -1)[both]
        n_cyc = np.stack([cycles[f"Normal.{c}"] for c in "XYZ"], -1)[both]
        cos = np.einsum("ij,ij->i", n_ours, n_cyc)
        print(f"index {index}: depth rel {np.median(rel):.2e} / {np.quantile(rel, 0.95):.2e}, "
              f"normal cos {np.median(cos):.6f} / {np.quantile(cos, 0.05):.6f}")
        assert np.median(rel) < 1e-4 and np.quantile(rel, 0.95) < 2e-3, index
        assert np.median(cos) > 0.9999 and np.quantile(cos, 0.05) > 0.99, index


def test_a_blob_shadows_a_floor_and_a_mesh_shadows_a_blob(addon, tmp_path):
    """Lit by a sun from above: the floor is darker under the blob than without its shadow, and
    the blob is darker under a plate than without the plate; the floor's shadow is Cycles'."""
    scene = bpy.context.scene
    grey = material("grey")
    plane("Floor", [(-4, -4, -0.8), (4, -4, -0.8), (4, 4, -0.8), (-4, 4, -0.8)], pass_index=3, mat=grey)
    ball, stand_in = blob("Ball", (0.0, 0.0, 0.0), 0.6, 1, mat=grey)
    add_light("SUN", (0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), energy=3.0, angle=math.radians(2))
    black_world(scene)
    scene.skeleton_blobs.lighting = "SCENE"
    add_camera(loc=(0, -7, 2.5), rot=(math.radians(72), 0, 0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 128, 80, 100

    def shadow(engine, samples):
        ball.visible_shadow = stand_in.visible_shadow = True
        lit = render_exr(scene, engine, tmp_path / f"{engine}-lit.exr", samples, [stand_in])
        ball.visible_shadow = stand_in.visible_shadow = False
        free = render_exr(scene, engine, tmp_path / f"{engine}-free.exr", samples, [stand_in])
        ball.visible_shadow = stand_in.visible_shadow = True
        on_floor = (lit["index"] == 3) & (free["index"] == 3)
        return on_floor & (lit["Combined.R"] < 0.5 * free["Combined.R"]), lit

    ours, lit = shadow("SKELETON_BLOBS", 8)
    cycles, _ = shadow("CYCLES", 32)
    assert ours.sum() > 100 and cycles.sum() > 100
    print(f"the floor's shadow: IoU {iou(ours, cycles):.3f}, {ours.sum()} and {cycles.sum()} pixels")
    assert iou(ours, cycles) >= 0.85, iou(ours, cycles)
    plate = plane("Plate", [(-1, -1, 2.0), (1, -1, 2.0), (1, 1, 2.0), (-1, 1, 2.0)], pass_index=7, mat=grey)
    under = render_exr(scene, "SKELETON_BLOBS", tmp_path / "under.exr", 8, [stand_in])
    plate.hide_render = True
    open_sky = render_exr(scene, "SKELETON_BLOBS", tmp_path / "open.exr", 8, [stand_in])
    on_blob = (under["index"] == 1) & (open_sky["index"] == 1) & (open_sky["Combined.R"] > 0.1)
    assert on_blob.sum() > 100
    assert under["Combined.R"][on_blob].mean() < 0.2 * open_sky["Combined.R"][on_blob].mean()



def test_blenders_object_rules_and_the_scene_option(addon, tmp_path):
    scene, wall, stand_ins = wall_scene()
    base = render_exr(scene, "SKELETON_BLOBS", tmp_path / "base.exr", 2, stand_ins)
    walled = base["index"] == 3
    assert walled.sum() > 3000
    wall.visible_camera = False  # unseen: blob B shows whole behind it
    unseen = render_exr(scene, "SKELETON_BLOBS", tmp_path / "unseen.exr", 2, stand_ins)
    assert not (unseen["index"] == 3).any() and (unseen["index"] == 2).sum() > 2 * (base["index"] == 2).sum()
    wall.visible_camera = True
    wall.is_holdout = True  # a hole in the alpha that still hides B
    held = render_exr(scene, "SKELETON_BLOBS", tmp_path / "held.exr", 2, stand_ins)
    cut = held["Combined.A"][walled] == 0.0  # (but where a pixel's other sample meets blob F)
    assert cut.mean() > 0.97 and (held["index"] == 2).sum() == (base["index"] == 2).sum()
    wall.is_holdout = False
    wall.hide_render = True
    hidden = render_exr(scene, "SKELETON_BLOBS", tmp_path / "hidden.exr", 2, stand_ins)
    assert not (hidden["index"] == 3).any()
    wall.hide_render = False
    scene.skeleton_blobs.use_scene_meshes = False  # blobs alone, for compositing over another engine
    alone = render_exr(scene, "SKELETON_BLOBS", tmp_path / "alone.exr", 2, stand_ins)
    assert np.array_equal(alone["index"], hidden["index"])
    scene.skeleton_blobs.use_scene_meshes = True
    layer_collection = bpy.context.view_layer.layer_collection
    sub = bpy.data.collections.new("Set")
    scene.collection.children.link(sub)
    scene.collection.objects.unlink(wall)
    sub.objects.link(wall)
    layer_collection.children["Set"].exclude = True  # an excluded collection renders nothing
    excluded = render_exr(scene, "SKELETON_BLOBS", tmp_path / "excluded.exr", 2, stand_ins)
    assert np.array_equal(excluded["index"], hidden["index"])


def test_an_armature_deformed_mesh_refits_its_bvh_between_frames(addon, tmp_path):
    """A bar bent by a bone keyed between frames 1 and 2: the second frame's F12 refits the bar's
    BVH (its triangles are the same) and draws it where the bone put it."""
    from skeleton_blobs.addon.runtime import get_renderer

    scene = bpy.context.scene
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, 0, 1.0))
    bar = bpy.context.object
    bar.scale = (0.3, 0.3, 2.0)
    bpy.ops.object.transform_apply(scale=True)
    bar.pass_index = 8
    arm_data = bpy.data.armatures.new("Rig")
    rig = bpy.data.objects.new("Rig", arm_data)
    scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    bone = arm_data.edit_bones.new("Bone")
    bone.head, bone.tail = (0, 0, 0), (0, 0, 2.0)
    bpy.ops.object.mode_set(mode="OBJECT")
    group = bar.vertex_groups.new(name="Bone")
    group.add(list(range(len(bar.data.vertices))), 1.0, "REPLACE")
    bar.modifiers.new("Armature", "ARMATURE").object = rig
    pose = rig.pose.bones["Bone"]
    pose.rotation_mode = "XYZ"
    for frame, angle in ((1, 0.0), (2, math.radians(40))):
        pose.rotation_euler = (0.0, 0.0, angle)  # (the bone points up: its Z is across the view)
        pose.keyframe_insert("rotation_euler", frame=frame)
    new_empty("Ball", (-2.0, 0.0, 0.5), 0.5)
    add_camera(loc=(0, -8, 1.0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 96, 64, 100
    renderer = get_renderer("CPU")
    seen = []
    for frame in (1, 2):
        scene.frame_set(frame)
        builds, refits = renderer.scene_meshes.builds, renderer.scene_meshes.refits
        seen.append(render_exr(scene, "SKELETON_BLOBS", tmp_path / f"frame{frame}.exr", 1)["index"] == 8)
        if frame == 2:
            assert renderer.scene_meshes.builds == builds and renderer.scene_meshes.refits == refits + 1
    assert seen[0].sum() > 150 and seen[1].sum() > 150
    assert iou(seen[0], seen[1]) < 0.6  # the bar bent over


def test_what_is_gathered_as_scene_meshes(addon):
    """Collection instances share their object's mesh; text is drawn through its mesh; a blob
    curve, a Live Mesh and an empty are not scene meshes; the overlay (blobs over Blender's own
    drawing) gathers none."""
    from skeleton_blobs.addon import gather
    from skeleton_blobs.backend.camera import Camera

    scene = bpy.context.scene
    rocks = bpy.data.collections.new("Rocks")
    scene.collection.children.link(rocks)
    rock = plane("Rock", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)])
    scene.collection.objects.unlink(rock)
    rocks.objects.link(rock)
    for k in range(2):
        inst = bpy.data.objects.new(f"Rocks.{k}", None)
        inst.instance_type, inst.instance_collection = "COLLECTION", rocks
        inst.location = (3.0 * (k + 1), 0, 0)
        scene.collection.objects.link(inst)
    text = bpy.data.objects.new("Title", bpy.data.curves.new("Title", "FONT"))
    text.data.body = "Blobs"
    scene.collection.objects.link(text)
    live = plane("Live", [(-1, -1, 5), (1, -1, 5), (1, 1, 5), (-1, 1, 5)])
    live.skeleton_blobs_mesh.live = True
    from helpers_blender import new_curve

    new_curve("Line", "POLY", [(0, 0, 0), (1, 1, 1)], 0.3).data.bevel_depth = 0.1  # (its bevel: a mesh instance)
    new_empty("Ball", (0, 0, 2), 0.5)
    dg = bpy.context.evaluated_depsgraph_get()
    snap = gather.build_scene(dg, Camera(), 8, 8, 1, with_meshes=True)
    names = sorted(i.name for i in snap.mesh_instances)
    assert names == ["Rock", "Rock (Rocks.0)", "Rock (Rocks.1)", "Title"], names
    assert len(snap.meshes) == 2  # the rock's mesh once, for its three instances; the text's
    assert len(snap.objects) == 2  # the blobs are blobs
    assert gather.build_scene(dg, Camera(), 8, 8, 1).mesh_instances == []


def test_the_viewport_reads_a_mesh_again_only_when_its_geometry_changes(addon):
    """Rendered shading keeps each mesh as read (gather.VIEWPORT_MESHES) while only transforms
    change, so the renderer keeps its BVH untouched; an edit of the mesh reads it again."""
    from skeleton_blobs.addon import gather
    from skeleton_blobs.backend.camera import Camera

    bpy.ops.mesh.primitive_grid_add(x_subdivisions=40, y_subdivisions=40, size=4)
    ob = bpy.context.object

    def gathered():
        dg = bpy.context.evaluated_depsgraph_get()
        return gather.build_scene(dg, Camera(), 8, 8, 1, with_meshes=True, mesh_cache=gather.VIEWPORT_MESHES)

    first = gathered()
    ob.location.x += 1.0
    bpy.context.view_layer.update()
    moved = gathered()
    assert moved.meshes[0] is first.meshes[0]
    assert moved.mesh_instances[0].matrix_world[0, 3] == pytest.approx(1.0)
    ob.data.vertices[0].co.z += 0.5
    ob.data.update()
    bpy.context.view_layer.update()
    edited = gathered()
    assert edited.meshes[0] is not first.meshes[0] and edited.meshes[0].vertices[:, 2].max() == pytest.approx(0.5)
    bpy.context.scene.frame_set(2)  # a frame change reads every mesh again (an animated one moves)
    assert gathered().meshes[0] is not edited.meshes[0]
