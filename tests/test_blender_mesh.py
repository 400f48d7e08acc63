"""The blobs as Blender meshes (addon/mesh.py): Convert, the live mesh over frames, Cycles and
Workbench rendering it, baking a frame range and exporting it with Blender's Alembic exporter."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
import bmesh  # noqa: E402

from conftest import REPO  # noqa: E402
from helpers_blender import add_camera, load_alpha, new_curve, new_empty  # noqa: E402

pytestmark = pytest.mark.blender


def two_blobs():
    a = new_empty("A", (-0.8, 0, 0), 1.0)
    b = new_empty("B", (0.8, 0, 0), 1.0)
    a.skeleton_blob.color, b.skeleton_blob.color = (0.9, 0.2, 0.1), (0.1, 0.3, 0.9)
    scene = bpy.context.scene
    scene.skeleton_blobs.device = "CPU"
    return scene, a, b


def assert_closed(me):
    bm = bmesh.new()
    bm.from_mesh(me)
    try:
        assert len(bm.faces) > 1000
        assert not [e for e in bm.edges if e.is_boundary or not e.is_manifold]
        assert not [v for v in bm.verts if not v.is_manifold]
    finally:
        bm.free()


def positions(me):
    co = np.zeros(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def attribute(me, name, field, width=1):
    attr = me.attributes[name]
    out = np.zeros(len(attr.data) * width, np.float32 if field != "value" else np.int32)
    attr.data.foreach_get(field, out)
    return out.reshape(-1, width) if width > 1 else out


def test_convert_one_object_or_one_per_blob(addon):
    scene, a, b = two_blobs()
    assert "UNDO" in bpy.types.SKELETON_BLOBS_OT_convert_to_mesh.bl_options
    assert bpy.ops.skeleton_blobs.convert_to_mesh() == {"FINISHED"}
    ob = bpy.context.active_object
    assert ob.type == "MESH" and [m.name for m in ob.data.materials] == ["A (blob)", "B (blob)"]
    assert_closed(ob.data)
    blob = attribute(ob.data, "blob", "value")
    assert set(blob) == {0, 1}
    colors = attribute(ob.data, "Blob Color", "color", 4)
    assert np.allclose(colors[blob == 1][:, :3], (0.1, 0.3, 0.9))
    mat = np.zeros(len(ob.data.polygons), np.int32)
    ob.data.polygons.foreach_get("material_index", mat)
    assert set(mat) == {0, 1}
    # the blobs are still blobs, and a second conversion does not take the mesh for one
    assert a.skeleton_blob.enabled and b.skeleton_blob.enabled
    assert bpy.ops.skeleton_blobs.convert_to_mesh(separate=True) == {"FINISHED"}
    made = sorted(o.name for o in bpy.context.selected_objects)
    assert made == ["A (mesh)", "B (mesh)"]
    for name in made:
        assert_closed(bpy.data.objects[name].data)
    assert bpy.types.VIEW3D_MT_object_convert.is_extended()


def test_convert_without_blobs_reports(addon):
    with pytest.raises(RuntimeError, match="no enabled blobs"):
        bpy.ops.skeleton_blobs.convert_to_mesh()


def test_live_mesh_follows_the_keyframes_with_velocity(addon):
    scene, a, b = two_blobs()
    a.keyframe_insert("location", frame=1)
    a.location = (-2.0, 0, 0)
    a.keyframe_insert("location", frame=11)
    scene.frame_set(1)
    assert bpy.ops.skeleton_blobs.add_live_mesh() == {"FINISHED"}
    live = bpy.context.active_object
    assert live.skeleton_blobs_mesh.live
    first = positions(live.data)
    scene.frame_set(2)
    second = positions(live.data)
    scene.frame_set(11)
    last = positions(live.data)
    assert_closed(live.data)
    assert first.shape != last.shape or not np.allclose(first, last)
    assert positions(live.data)[:, 0].min() < first[:, 0].min() - 1.0  # A moved 1.2 to the left
    scene.frame_set(6)  # a jump from 11: the motion into frame 6 is evaluated, as after playback
    jumped = attribute(live.data, "velocity", "vector", 3)
    jumped_blob = attribute(live.data, "blob", "value")
    scene.frame_set(5)
    scene.frame_set(6)
    played = attribute(live.data, "velocity", "vector", 3)
    assert jumped[jumped_blob == 0, 0].min() < 0 and np.allclose(jumped, played)
    assert scene.frame_current == 6
    scene.frame_set(10)
    scene.frame_set(11)
    vel = attribute(live.data, "velocity", "vector", 3)
    blob = attribute(live.data, "blob", "value")
    fps = scene.render.fps / scene.render.fps_base
    assert vel[blob == 0, 0].min() < -0.01 * fps and np.abs(vel[blob == 1]).max() == 0  # only A moves
    del second
    # a blob edit reaches it too (throttled in the UI; in the background every change counts)
    right = positions(live.data)[:, 0].max()
    b.location.x = 1.5
    bpy.context.view_layer.update()
    from skeleton_blobs.addon.live import mesh as live_mesh

    live_mesh.update_all(scene, bpy.context.evaluated_depsgraph_get(), force=True)
    assert positions(live.data)[:, 0].max() > right + 0.5


def render_silhouette(scene, engine, path):
    scene.render.engine = engine
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return load_alpha(path) > 0.5


@pytest.mark.slow
def test_the_mesh_renders_like_the_engine_in_workbench_and_with_cycles(addon, tmp_path):
    scene, a, b = two_blobs()
    add_camera()
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 160, 100, 100
    scene.skeleton_blobs.samples = 1
    engine = render_silhouette(scene, "SKELETON_BLOBS", tmp_path / "engine.png")
    assert bpy.ops.skeleton_blobs.add_live_mesh() == {"FINISHED"}
    live = bpy.context.active_object
    scene.display.render_aa = "OFF"
    workbench = render_silhouette(scene, "BLENDER_WORKBENCH", tmp_path / "workbench.png")
    iou = (engine & workbench).sum() / (engine | workbench).sum()
    assert engine.sum() > 2000 and iou >= 0.98, iou
    # Cycles, with the blob's material
    mat = live.data.materials[0]
    assert mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value[0] == pytest.approx(0.9)
    scene.cycles.samples = 1
    scene.cycles.device = "CPU"
    cycles = render_silhouette(scene, "CYCLES", tmp_path / "cycles.png")
    assert (cycles & engine).sum() / (cycles | engine).sum() >= 0.95


@pytest.mark.slow
def test_bake_a_frame_range_and_export_it_with_alembic(addon, tmp_path):
    from skeleton_blobs.backend.meshio import read_ply

    scene, a, b = two_blobs()
    a.keyframe_insert("location", frame=1)
    a.location = (-1.6, 0, 0)
    a.keyframe_insert("location", frame=3)
    assert bpy.ops.skeleton_blobs.bake_mesh(directory=str(tmp_path / "bake"), frame_start=1, frame_end=3,
                                            voxel=0.1) == {"FINISHED"}
    files = sorted(os.listdir(tmp_path / "bake"))
    assert files == ["blobs_0001.ply", "blobs_0002.ply", "blobs_0003.ply"]
    v1, *_ = read_ply(str(tmp_path / "bake" / files[0]))
    v3, *_ = read_ply(str(tmp_path / "bake" / files[2]))
    assert v3[:, 0].min() < v1[:, 0].min() - 0.5
    # the live mesh through Blender's own Alembic and USD exporters: mesh sequences
    scene.frame_set(1)
    scene.frame_start, scene.frame_end = 1, 3
    assert bpy.ops.skeleton_blobs.add_live_mesh(voxel=0.1) == {"FINISHED"}
    abc, usd = tmp_path / "blobs.abc", tmp_path / "blobs.usdc"
    bpy.ops.wm.alembic_export(filepath=str(abc), start=1, end=3, selected=True)
    bpy.ops.wm.usd_export(filepath=str(usd), selected_objects_only=True, export_animation=True)
    for path, load in ((abc, bpy.ops.wm.alembic_import), (usd, bpy.ops.wm.usd_import)):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        load(filepath=str(path))
        imported = next(o for o in bpy.data.objects if o.type == "MESH")
        seen = []
        for frame in (1, 3):
            bpy.context.scene.frame_set(frame)
            ev = imported.evaluated_get(bpy.context.evaluated_depsgraph_get())
            seen.append(positions(ev.data)[:, 0].min())
        assert seen[1] < seen[0] - 0.5, (path.name, seen)


@pytest.mark.slow
def test_mesh_command_on_a_blend(tmp_path):
    out = tmp_path / "two.glb"
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "mesh",
                        str(REPO / "sample_scenes" / "two_points.blend"),
                        "--out", str(out), "--frame", "12", "--device", "cpu", "--separate"],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert out.read_bytes()[:4] == b"glTF" and "2 blobs (separate)" in p.stdout


def test_mesh_settings_are_keyframable(addon):
    ob = bpy.data.objects.new("m", bpy.data.meshes.new("m"))
    bpy.context.scene.collection.objects.link(ob)
    ob.skeleton_blobs_mesh.voxel = 0.05
    assert ob.keyframe_insert("skeleton_blobs_mesh.voxel", frame=1)
    assert math.isclose(ob.skeleton_blobs_mesh.voxel, 0.05, rel_tol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("model", ["SINGLE_LAYER_SCALED", "SINGLE_LAYER", "DUAL_LAYER"])
def test_random_blobs_convert_to_closed_manifold_meshes(addon, model):
    """Point and line blobs in contact, every model: bmesh finds no boundary or non-manifold edge,
    in the union and in every per-blob shell."""

    rng = np.random.default_rng(7)
    scene = bpy.context.scene
    scene.skeleton_blobs.device = "CPU"
    scene.skeleton_blobs.model = model
    for i in range(6):
        new_empty(f"p{i}", tuple(rng.uniform(-1.2, 1.2, 3)), float(rng.uniform(0.5, 0.8)))
    for i in range(2):
        c = rng.uniform(-1.0, 1.0, 3)
        new_curve(f"l{i}", "POLY", [tuple(c), tuple(c + rng.normal(size=3)), tuple(c + rng.normal(size=3))], 0.35)
    assert bpy.ops.skeleton_blobs.convert_to_mesh(voxel=0.06) == {"FINISHED"}
    assert_closed(bpy.context.active_object.data)
    assert bpy.ops.skeleton_blobs.convert_to_mesh(voxel=0.06, separate=True) == {"FINISHED"}
    shells = list(bpy.context.selected_objects)
    assert len(shells) == 8
    for ob in shells:
        bm = bmesh.new()
        bm.from_mesh(ob.data)
        try:
            assert not [e for e in bm.edges if e.is_boundary or not e.is_manifold], ob.name
        finally:
            bm.free()


BAKE_PROBE = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (6 << 30, 6 << 30))  # 6 GB: a frame list of 2**31 would not fit
import bpy, skeleton_blobs
skeleton_blobs.register()
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
for start, end in ((1, 2**31 - 1), (2**31 - 1, -1), (5, 3)):
    try:
        print("RESULT", bpy.ops.skeleton_blobs.bake_mesh(directory=sys.argv[2], frame_start=start, frame_end=end))
    except RuntimeError as exc:
        print("REFUSED", str(exc).strip().splitlines()[-1])
"""


@pytest.mark.slow
def test_bake_mesh_refuses_a_range_beyond_blenders_frames(tmp_path):
    """The operator's End at its RNA extreme: refused in one report, nothing built or written
    (before, the frame list alone took more than 24 GB and Blender was killed)."""
    p = subprocess.run([sys.executable, "-c", BAKE_PROBE, str(REPO / "sample_scenes" / "two_points.blend"),
                        str(tmp_path / "bake")], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    said = [line for line in p.stdout.splitlines() if line.startswith(("RESULT", "REFUSED"))]
    assert said == ["REFUSED Error: Skeleton Blobs: End must be -1 (the scene's) or a frame from 0 to 1048574, "
                    "not 2147483647",
                    "REFUSED Error: Skeleton Blobs: Start must be -1 (the scene's) or a frame from 0 to 1048574, "
                    "not 2147483647",
                    "REFUSED Error: Skeleton Blobs: the frame range is empty"], p.stdout[-3000:]
    assert not (tmp_path / "bake").exists()
