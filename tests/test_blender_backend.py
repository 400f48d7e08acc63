"""The backend against Blender itself (bpy from PyPI): camera rays and silhouettes."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Vector  # noqa: E402

from skeleton_blobs.backend.camera import camera_matrices, look_at  # noqa: E402
from skeleton_blobs.backend.output import read_exr  # noqa: E402

from conftest import make_scene  # noqa: E402

pytestmark = pytest.mark.blender


def fresh_scene(width, height):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    return scene


def blender_camera(scene, eye, target, kind="PERSP", lens=50.0, fit="AUTO", shift=(0.0, 0.0), ortho=6.0):
    data = bpy.data.cameras.new("cam")
    data.type = kind
    data.lens, data.sensor_fit, data.ortho_scale = lens, fit, ortho
    data.shift_x, data.shift_y = shift
    data.clip_start, data.clip_end = 0.1, 100.0
    ob = bpy.data.objects.new("cam", data)
    scene.collection.objects.link(ob)
    ob.matrix_world = [list(r) for r in look_at(eye, target)]  # Blender accepts rows
    scene.camera = ob
    bpy.context.view_layer.update()
    return ob


def backend_camera(ob):
    from skeleton_blobs.addon.gather import camera_from_object

    return camera_from_object(ob)


@pytest.mark.parametrize("kind,fit,w,h,shift", [
    ("PERSP", "AUTO", 96, 64, (0.0, 0.0)), ("PERSP", "AUTO", 64, 96, (0.1, -0.2)),
    ("PERSP", "HORIZONTAL", 64, 96, (0.05, 0.1)), ("PERSP", "VERTICAL", 96, 64, (-0.1, 0.05)),
    ("ORTHO", "AUTO", 96, 64, (0.1, 0.0)), ("ORTHO", "VERTICAL", 80, 60, (0.0, 0.2)),
])
def test_camera_rays_agree_with_blender(kind, fit, w, h, shift):
    scene = fresh_scene(w, h)
    ob = blender_camera(scene, (3, -7, 2.5), (0, 0, 0.3), kind=kind, lens=35, fit=fit, shift=shift)
    cam = backend_camera(ob)
    cam.validate()
    m = camera_matrices(cam, w, h)
    o, d, t0, t1 = m.pixel_rays(w, h)
    pts = (o + d * (0.5 * (t0 + t1))[..., None] * 0.2).reshape(-1, 3)
    got = np.array([tuple(world_to_camera_view(scene, ob, Vector(p)))[:2] for p in pts])
    gx, gy = np.meshgrid((np.arange(w) + 0.5) / w, 1.0 - (np.arange(h) + 0.5) / h)
    assert np.allclose(got, np.c_[gx.ravel(), gy.ravel()], atol=1e-5)
    # and points project the same way
    rnd = np.random.default_rng(0).uniform(-2, 2, (200, 3))
    ours = (m.world_to_ndc(rnd)[:, :2] + 1) / 2
    theirs = np.array([tuple(world_to_camera_view(scene, ob, Vector(p)))[:2] for p in rnd])
    assert np.allclose(ours, theirs, atol=1e-5)


def add_mesh_sphere(scene, centre, radius):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=128, ring_count=64, radius=radius, location=centre)


def add_mesh_capsule(scene, a, b, radius):
    a, b = np.asarray(a, float), np.asarray(b, float)
    add_mesh_sphere(scene, a, radius)
    add_mesh_sphere(scene, b, radius)
    d = b - a
    length = float(np.linalg.norm(d))
    bpy.ops.mesh.primitive_cylinder_add(vertices=128, radius=radius, depth=length, location=(a + b) / 2)
    cyl = bpy.context.object
    z = Vector((0, 0, 1))
    cyl.rotation_mode = "QUATERNION"
    cyl.rotation_quaternion = z.rotation_difference(Vector(d / length))


def workbench_coverage(scene, tmp_path, name):
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.render_aa = "OFF"
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.filepath = str(tmp_path / f"{name}.exr")
    bpy.ops.render.render(write_still=True)
    return read_exr(scene.render.filepath)["A"] > 0.5


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
@pytest.mark.parametrize("shape", ["point", "line"])
def test_silhouette_matches_workbench_mesh(renderer, tmp_path, kind, shape):
    w, h = 128, 96
    scene = fresh_scene(w, h)
    ob = blender_camera(scene, (2.5, -8, 1.5), (0, 0, 0), kind=kind, lens=40, ortho=5.0)
    rho = 0.9
    if shape == "point":
        add_mesh_sphere(scene, (0.2, 0, 0.1), rho)
        blobs = [([0.2, 0, 0.1], rho)]
    else:
        a, b = (-1.2, 0.3, -0.4), (1.1, -0.2, 0.5)
        add_mesh_capsule(scene, a, b, rho * 0.6)
        blobs = [([a, b], rho * 0.6)]
    mesh_cov = workbench_coverage(scene, tmp_path, f"{shape}_{kind}")
    for model in ("single_layer_scaled", "dual_layer"):
        snap = make_scene(model, blobs, camera=backend_camera(ob), width=w, height=h)
        blob_cov = renderer.render(snap).object_id > 0
        iou = (mesh_cov & blob_cov).sum() / (mesh_cov | blob_cov).sum()
        assert mesh_cov.sum() > 500
        assert iou >= 0.97, (model, iou)
