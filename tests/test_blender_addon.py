"""The add-on in bpy from PyPI: install, registration, gathering, passes, turntable, overlay, undo."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import skeleton_blobs  # noqa: E402
from skeleton_blobs.backend.output import read_exr  # noqa: E402

from helpers_blender import add_camera, new_curve, new_empty, offscreen, setup_two_blobs  # noqa: E402

pytestmark = pytest.mark.blender
REPO = Path(__file__).resolve().parents[1]


def our_handlers():
    found = []
    for name in dir(bpy.app.handlers):
        lst = getattr(bpy.app.handlers, name)
        if isinstance(lst, list):
            found += [f"{name}:{f.__module__}" for f in lst if "skeleton_blobs" in getattr(f, "__module__", "")]
    return found


def our_classes():
    return [n for n in dir(bpy.types) if n.startswith("SKELETON_BLOBS")]


def gathered(radius_of=None):
    from skeleton_blobs.addon import gather

    dg = bpy.context.evaluated_depsgraph_get()
    model, dfm = gather.scene_settings_snapshot(bpy.context.scene)
    return {o.name: o for o in gather.gather_objects(dg, model, dfm)}


# --- gathering --------------------------------------------------------------------------------

def test_gathers_empties_and_curves_in_world_space(addon):
    e = new_empty("E", (1, 2, 3), 0.5, scale=2.0)
    e.scale = (1.0, 3.0, 2.0)
    hidden = new_empty("Hidden", (0, 0, 0), 0.5)
    hidden.hide_render = hidden.hide_viewport = True
    off = new_empty("Off", (0, 0, 0), 0.5)
    off.skeleton_blob.enabled = False
    poly = new_curve("Poly", "POLY", [(0, 0, 0), (1, 0, 0), (1, 1, 0)], 0.2, cyclic=True)
    poly.location = (10, 0, 0)
    bez = new_curve("Bez", "BEZIER", [(0, 0, 0), (2, 0, 0)], 0.3)
    bez.rotation_euler = (0, 0, math.pi / 2)
    nurbs = new_curve("Nurbs", "NURBS", [(0, 0, 0), (1, 1, 0), (2, 0, 0), (3, 1, 0)], 0.25)
    nurbs.location = (0, 0, 5)
    g = gathered()
    assert set(g) == {"E", "Poly", "Bez", "Nurbs"}
    assert np.allclose(g["E"].points, [[1, 2, 3]])
    assert g["E"].params["width"] == pytest.approx(0.5 * 3.0 * 3.3)  # radius x largest axis scale
    assert np.allclose(g["Poly"].points, [[10, 0, 0], [11, 0, 0], [11, 1, 0]]) and g["Poly"].cyclic
    bp = g["Bez"].points
    assert np.allclose(bp[0], [0, 0, 0], atol=1e-6) and np.allclose(bp[-1], [0, 2, 0], atol=1e-6)
    assert np.allclose(bp[:, 0], 0, atol=1e-6)  # rotated onto the y axis
    npts = g["Nurbs"].points
    assert np.allclose(npts[0], [0, 0, 5], atol=1e-6) and np.allclose(npts[-1], [3, 1, 5], atol=1e-6)  # endpoint
    assert len(npts) > 6 and np.all(npts[:, 1] >= -1e-6) and np.all(npts[:, 1] <= 1 + 1e-6)


def test_gathers_instances(addon):
    coll = bpy.data.collections.new("Blobs")
    src = bpy.data.objects.new("Src", None)
    coll.objects.link(src)
    src.location = (1, 0, 0)
    src.skeleton_blob.enabled = True
    src.skeleton_blob.radius = 0.4
    for i, x in enumerate((0.0, 5.0)):
        inst = bpy.data.objects.new(f"Inst{i}", None)
        inst.instance_type = "COLLECTION"
        inst.instance_collection = coll
        inst.location = (x, 0, 2)
        bpy.context.scene.collection.objects.link(inst)
    g = gathered()
    pts = sorted(tuple(np.round(o.points[0], 6)) for o in g.values())
    assert pts == [(1.0, 0.0, 2.0), (6.0, 0.0, 2.0)]


def test_gathers_particle_instances(addon):
    import bmesh

    blob = new_empty("Grain", (0, 0, 50), 0.2)
    me = bpy.data.meshes.new("Emitter")
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=1.0)
    bm.to_mesh(me)
    bm.free()
    emitter = bpy.data.objects.new("Emitter", me)
    bpy.context.scene.collection.objects.link(emitter)
    psys = emitter.modifiers.new("Particles", "PARTICLE_SYSTEM").particle_system
    ps = psys.settings
    ps.count, ps.frame_start, ps.frame_end, ps.lifetime = 7, 1, 1, 100
    ps.physics_type = "NO"
    ps.render_type = "OBJECT"
    ps.instance_object = blob
    ps.particle_size = 1.0
    bpy.context.scene.frame_set(2)
    from skeleton_blobs.addon import gather

    model, dfm = gather.scene_settings_snapshot(bpy.context.scene)
    objs = gather.gather_objects(bpy.context.evaluated_depsgraph_get(), model, dfm)
    pts = np.array([o.points[0] for o in objs])
    on_plane = np.abs(pts[:, 2]) < 1e-4
    assert on_plane.sum() == 7  # seven particles, in world space on the emitter plane
    assert np.all(np.abs(pts[on_plane, :2]) <= 1.0 + 1e-4)


def test_keyframes_are_used_at_the_right_frames(addon):
    ob = new_empty("K", (0, 0, 0), 0.5)
    ob.location = (0, 0, 0)
    ob.keyframe_insert("location", frame=1)
    ob.skeleton_blob.radius = 0.5
    ob.skeleton_blob.keyframe_insert("radius", frame=1)
    ob.location = (4, 0, 0)
    ob.keyframe_insert("location", frame=11)
    ob.skeleton_blob.radius = 1.5
    ob.skeleton_blob.keyframe_insert("radius", frame=11)
    scene = bpy.context.scene
    scene.skeleton_blobs.h = 0.5
    scene.skeleton_blobs.keyframe_insert("h", frame=1)
    scene.skeleton_blobs.h = 1.0
    scene.skeleton_blobs.keyframe_insert("h", frame=11)
    for frame, x, r, h in ((1, 0.0, 0.5, 0.5), (11, 4.0, 1.5, 1.0)):
        scene.frame_set(frame)
        o = gathered()["K"]
        assert o.points[0][0] == pytest.approx(x)
        assert o.params["width"] == pytest.approx(r * 3.3)
        assert scene.skeleton_blobs.h == pytest.approx(h)
    scene.frame_set(6)
    o = gathered()["K"]
    assert 0.0 < o.points[0][0] < 4.0 and 0.5 < o.params["width"] / 3.3 < 1.5


def test_too_stiff_dual_layer_blob_is_clamped_with_a_warning(addon):
    from skeleton_blobs.addon import gather

    scene = bpy.context.scene
    scene.skeleton_blobs.model = "DUAL_LAYER"
    ob = new_empty("Stiff", (0, 0, 0), 1.0)
    ob.skeleton_blob.stiffness, ob.skeleton_blob.influence = 3.0, 2.5  # k (R - r0) = 4.5 > 3
    msgs = []
    model, dfm = gather.scene_settings_snapshot(scene)
    objs = gather.gather_objects(bpy.context.evaluated_depsgraph_get(), model, dfm, report=lambda t, m: msgs.append(m))
    p = objs[0].params
    assert p["stiffness"] * (p["influence_radius"] - p["rigid_radius"]) == pytest.approx(3.0)
    assert "Stiff" in msgs[0] and "stiffness" in msgs[0]


def test_sample_scenes_render(tmp_path):
    from skeleton_blobs.addon.headless import render_blend

    try:
        for name in ("two_points", "point_line", "paper_mixed", "dual_layer", "lit_shot"):
            out = tmp_path / name
            render_blend(str(REPO / "sample_scenes" / f"{name}.blend"), str(out), frames="24", device="cpu",
                         width=64, height=36, log=lambda m: None)
            ids = next(v for k, v in read_exr(str(out / "frame_0024.exr")).items() if k.endswith("BlobID.X"))
            assert len(np.unique(ids)) >= 3, name  # background and at least two blobs
    finally:
        skeleton_blobs.unregister()  # render_blend registered the add-on in this process


def test_bad_transform_is_skipped_with_a_message(addon):
    new_empty("Zero", (0, 0, 0), 0.5, scale=0.0)
    new_empty("Ok", (1, 0, 0), 0.5)
    from skeleton_blobs.addon import gather

    msgs = []
    model, dfm = gather.scene_settings_snapshot(bpy.context.scene)
    objs = gather.gather_objects(bpy.context.evaluated_depsgraph_get(), model, dfm, report=lambda t, m: msgs.append(m))
    assert [o.name for o in objs] == ["Ok"] and "Zero" in msgs[0]


# --- render engine, image, turntable ----------------------------------------------------------


def test_f12_in_background_produces_the_passes(addon, tmp_path):
    from skeleton_blobs.addon.headless import configure_output

    scene = setup_two_blobs()
    scene.render.engine = "SKELETON_BLOBS"
    configure_output(scene, str(tmp_path))
    scene.render.filepath = str(tmp_path / "still.exr")
    bpy.ops.render.render(write_still=True)
    from skeleton_blobs.addon.engine import object_index_pass

    ch = read_exr(str(tmp_path / "still.exr"))
    names = {k.split(".", 1)[1] for k in ch}
    index_pass = f"{object_index_pass()}.X"
    for want in ("Combined.R", "Combined.A", "Depth.Z", "Normal.X", index_pass, "BlobID.X"):
        assert want in names, names
    get = lambda suffix: next(v for k, v in ch.items() if k.endswith(suffix))  # noqa: E731
    ids, index, depth = get("BlobID.X"), get(index_pass), get("Depth.Z")
    assert set(np.unique(ids)) == {0.0, 1.0, 2.0}
    assert set(np.unique(index)) == {0.0, 7.0, 9.0}
    assert np.all(index[ids == 1] == 7) and np.all(index[ids == 2] == 9)
    assert np.all(depth[ids == 0] == 1e10) and 6.9 < depth[ids > 0].min() < 7.3
    # EXR rows are top-down; blob A (x < 0) is on the left
    assert np.nonzero(ids == 1)[1].mean() < np.nonzero(ids == 2)[1].mean()
    assert get("Combined.A").max() == pytest.approx(1.0)


def test_engine_reports_bad_scene_instead_of_crashing(addon, tmp_path):
    scene = setup_two_blobs()
    scene.skeleton_blobs.m = 5.0  # m > iso: invalid
    scene.render.engine = "SKELETON_BLOBS"
    scene.render.filepath = str(tmp_path / "bad.png")
    # the engine reports the error (an operator error in Python) instead of crashing or writing a file
    with pytest.raises(RuntimeError, match=r"Iso Value: must be greater than Peak"):  # the panel's name
        bpy.ops.render.render(write_still=True)
    assert not (tmp_path / "bad.png").exists()


def test_image_datablock(addon):
    scene = setup_two_blobs()
    scene.skeleton_blobs.image_width = 48
    assert bpy.ops.skeleton_blobs.update_image() == {"FINISHED"}
    img = bpy.data.images["Skeleton Blobs"]
    assert img.is_float and tuple(img.size) == (48, 30)
    px = np.empty(48 * 30 * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(30, 48, 4)
    assert px[..., 3].max() == pytest.approx(1.0) and px[0, 0, 3] == 0.0


def test_image_follows_frames_in_background_when_used(addon):
    scene = setup_two_blobs()
    scene.skeleton_blobs.image_width = 32
    a = bpy.data.objects["A"]
    a.location = (-3.0, 0, 0)
    a.keyframe_insert("location", frame=1)
    a.location = (-0.8, 0, 0)
    a.keyframe_insert("location", frame=10)
    bpy.ops.skeleton_blobs.update_image()
    img = bpy.data.images["Skeleton Blobs"]
    img.use_fake_user = True  # something uses it (as a compositor node would)

    def coverage():
        px = np.empty(len(img.pixels), np.float32)
        img.pixels.foreach_get(px)
        return (px.reshape(-1, 4)[:, 3] > 0.5).mean()

    scene.frame_set(1)
    far = coverage()
    scene.frame_set(10)
    near = coverage()
    assert far != near  # re-rendered on the frame change


def test_image_renders_on_the_worker_thread(addon):
    import time

    from skeleton_blobs.addon.live import image
    from skeleton_blobs.addon.live.state import LIVE

    scene = setup_two_blobs()
    scene.skeleton_blobs.image_width = 40
    image.request_image(bpy.context.evaluated_depsgraph_get())
    deadline = time.time() + 60
    while LIVE.image_view.pending and time.time() < deadline:
        time.sleep(0.01)
    assert LIVE.image_view.result is not None
    image.collect_image()
    img = bpy.data.images["Skeleton Blobs"]
    assert tuple(img.size) == (40, 25)
    sync = image.update_image(bpy.context.evaluated_depsgraph_get())
    px_async = np.asarray(LIVE.image_view.shown[2]).ravel()
    px = np.empty(len(sync.pixels), np.float32)
    sync.pixels.foreach_get(px)
    assert np.allclose(px, px_async)  # the worker's Image equals the synchronous one


def test_turntable_writes_its_files(addon, tmp_path):
    setup_two_blobs()
    res = bpy.ops.skeleton_blobs.turntable(directory=str(tmp_path), frames=3)
    assert res == {"FINISHED"}
    files = sorted(os.listdir(tmp_path))
    assert files == [f"turntable_{i:04d}.{e}" for i in range(3) for e in ("exr", "png")]
    ch = read_exr(str(tmp_path / "turntable_0001.exr"))
    alpha = next(v for k, v in ch.items() if k.endswith("A"))
    assert 0.05 < (alpha > 0.5).mean() < 0.95
    assert "__skeleton_blobs_turntable__" not in bpy.data.images
    # a 360 degree turntable: the blobs in the middle of an equirectangular view
    res = bpy.ops.skeleton_blobs.turntable(directory=str(tmp_path / "360"), frames=2, projection="EQUIRECTANGULAR")
    assert res == {"FINISHED"}
    ch = read_exr(str(tmp_path / "360" / "turntable_0000.exr"))
    pano = next(v for k, v in ch.items() if k.endswith("A")) > 0.5
    ys, xs = np.nonzero(pano)
    h, w = pano.shape
    assert 0 < pano.mean() < (alpha > 0.5).mean() and abs(xs.mean() - w / 2) < w / 8


def test_export_json_roundtrip(addon, tmp_path):
    from skeleton_blobs.backend.sceneio import load_scene

    setup_two_blobs()
    path = str(tmp_path / "scene.json")
    assert bpy.ops.skeleton_blobs.export_json(filepath=path) == {"FINISHED"}
    sc = load_scene(path)
    assert sc.num_objects == 2 and sc.render.width == 64 and sc.camera.type == "PERSP"


# --- overlay ----------------------------------------------------------------------------------

def test_overlay_draws_into_an_offscreen(addon, tmp_path):
    from skeleton_blobs.addon.live import overlay

    scene = setup_two_blobs()
    # a GPU context exists in background mode after one Workbench render
    scene.render.engine = "BLENDER_WORKBENCH"
    w0, h0 = scene.render.resolution_x, scene.render.resolution_y
    scene.render.resolution_x = scene.render.resolution_y = 8
    scene.render.filepath = str(tmp_path / "wb.png")
    bpy.ops.render.render(write_still=True)
    scene.render.resolution_x, scene.render.resolution_y = w0, h0
    w, h = 80, 60
    cam = scene.camera
    view = cam.matrix_world.inverted()
    proj = cam.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=w, y=h)
    snap = overlay.view_scene(bpy.context.evaluated_depsgraph_get(), view, proj, w, h).validate()
    from skeleton_blobs.addon.runtime import get_renderer

    res = get_renderer("CPU").render(snap)
    up = get_renderer("CPU").render(snap, bottom_up=True, rgba_only=True)
    assert np.array_equal(up.rgba, res.rgba[::-1]) and up.depth is None
    drawn = offscreen(w, h, lambda: overlay.draw_texture(overlay.upload_texture(up.rgba), w, h))
    cov = res.object_id > 0
    assert ((drawn[..., 3] > 0.5) == cov).mean() > 0.99
    # what is drawn is the render through the scene's display transform (display.apply, the shader's twin)
    from skeleton_blobs.addon.live import display

    expect = display.apply(display.lut_for(scene, {}), res.rgba)
    assert np.abs(drawn[cov] - expect[cov]).max() < 0.02
    # and the viewport matrices give the same picture as the camera
    from skeleton_blobs.addon import gather

    cam_snap = gather.build_scene(bpy.context.evaluated_depsgraph_get(),
                                  gather.camera_from_object(cam), w, h, 1)
    ref = get_renderer("CPU").render(cam_snap)
    assert (ref.object_id == res.object_id).mean() > 0.995


def test_overlay_asks_for_the_right_resolution():
    from skeleton_blobs.addon.live.state import SETTLE_SECONDS, ViewState

    v = ViewState()
    full, moving = 1.0, 0.35
    assert v.wanted_scale(0.0, full, moving) is None  # never drawn
    v.key, v.changed_at = "k1", 0.0
    assert v.wanted_scale(0.0, full, moving) == full  # nothing shown yet: full at once
    v.pending = True
    assert v.wanted_scale(0.1, full, moving) is None  # one render in flight per view
    v.pending, v.shown = False, ("k1", full, "img")
    assert v.wanted_scale(0.2, full, moving) is None  # up to date
    v.key, v.changed_at = "k2", 1.0  # the view moves
    assert v.wanted_scale(1.0, full, moving) == moving
    v.pending = True
    v.key, v.changed_at = "k3", 1.05  # moves again while k2 renders
    assert v.wanted_scale(1.05, full, moving) is None
    v.pending, v.shown = False, ("k2", moving, "img")  # k2 lands: stale, ask again for k3
    assert v.wanted_scale(1.1, full, moving) == moving
    v.shown = ("k3", moving, "img")
    assert v.wanted_scale(1.1, full, moving) is None  # still moving: keep the low resolution
    assert v.wanted_scale(1.05 + SETTLE_SECONDS, full, moving) == full  # settled: full resolution
    v.shown = ("k3", full, "img")
    assert v.wanted_scale(9.0, full, moving) is None
    v.shown = ("k3", moving, None)  # a failed render is not retried for the same key
    assert v.wanted_scale(9.0, full, moving) is None


# --- undo, reload, registration ---------------------------------------------------------------

def test_undo_and_reload_keep_no_stale_references(addon, tmp_path):
    from skeleton_blobs.addon.live.state import LIVE

    scene = setup_two_blobs()
    bpy.ops.ed.undo_push(message="start")
    assert bpy.ops.skeleton_blobs.add_point_blob(radius=0.7) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="added")
    assert "Point Blob" in bpy.data.objects
    bpy.ops.ed.undo()
    assert bpy.ops.skeleton_blobs.update_image() == {"FINISHED"}
    path = str(tmp_path / "saved.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert LIVE.views == {}
    scene = bpy.context.scene
    assert scene.skeleton_blobs.device == "CPU"
    assert bpy.data.objects["A"].skeleton_blob.enabled and bpy.data.objects["A"].pass_index == 7
    assert bpy.ops.skeleton_blobs.update_image() == {"FINISHED"}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.skeleton_blobs.update_image() == {"CANCELLED"}  # no camera: a message, no crash


def test_properties_take_the_backends_defaults_and_models(addon):
    from skeleton_blobs.addon.properties import model_name
    from skeleton_blobs.backend.parameters import MODELS, PARAMETERS

    rna = {**bpy.types.Scene.bl_rna.properties["skeleton_blobs"].fixed_type.properties,
           **bpy.types.Object.bl_rna.properties["skeleton_blob"].fixed_type.properties}
    for key in ("c", "m", "h", "iso", "kappa", "a", "w_ratio", "radius", "stiffness", "influence"):
        p = PARAMETERS[key]
        assert rna[key].default == pytest.approx(p.default) and rna[key].hard_min == pytest.approx(p.minimum), key
        assert rna[key].soft_max == pytest.approx(p.soft_max), key
    model = rna["model"]
    assert sorted(model_name(item.identifier) for item in model.enum_items) == sorted(MODELS)
    # the numbers .blend files store
    assert [(i.identifier, i.value) for i in model.enum_items] == [
        ("SINGLE_LAYER_SCALED", 0), ("SINGLE_LAYER", 1), ("DUAL_LAYER", 2)]


def test_registration_is_clean_twice():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    before_handlers, before_classes = our_handlers(), our_classes()
    from skeleton_blobs.addon.live.state import LIVE

    for _ in range(2):
        skeleton_blobs.register()
        assert our_handlers() and our_classes() and LIVE.draw_handle is not None
        skeleton_blobs.unregister()
        assert our_handlers() == before_handlers == []
        assert our_classes() == before_classes == []
        assert LIVE.draw_handle is None and not hasattr(bpy.types.Scene, "skeleton_blobs")


# --- the extension, as a user installs it ------------------------------------------------------

@pytest.fixture(scope="module")
def built_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, str(REPO / "tools" / "build_extension.py"), "--no-wheels", "--kernels", "cpu",
                    "--out", str(out)], check=True, capture_output=True)
    zips = list(out.glob("skeleton_blobs-*.zip"))
    assert len(zips) == 1
    return zips[0]


@pytest.mark.slow
def test_extension_builds_installs_enables_and_renders(built_zip, tmp_path):
    import addon_utils

    bpy.ops.wm.read_factory_settings(use_empty=True)
    res = bpy.ops.extensions.package_install_files(filepath=str(built_zip), repo="user_default",
                                                   enable_on_install=True)
    assert "FINISHED" in res
    module = "bl_ext.user_default.skeleton_blobs"
    assert module in bpy.context.preferences.addons
    import zipfile

    names = zipfile.ZipFile(built_zip).namelist()
    dev_ends = (".pyc", "requirements.txt", ".pre-commit-config.yaml", "pyproject.toml", "/README.md")
    development = [n for n in names if n.split("/")[0] in ("tests", "tools", "docs", ".ci", "sample_scenes")
                   or n.endswith(dev_ends) or "requirements-" in n]
    assert not development, development[:10]  # the zip ships what Blender runs, no development files
    try:
        scene = setup_two_blobs()
        scene.render.engine = "SKELETON_BLOBS"
        scene.render.filepath = str(tmp_path / "ext.png")
        bpy.ops.render.render(write_still=True)
        assert (tmp_path / "ext.png").exists()
        assert bpy.ops.skeleton_blobs.doctor() == {"FINISHED"}  # the farm's preflight, in the installed add-on
        cache = Path(bpy.utils.extension_path_user(module, path="warp_cache"))
        installed = Path(sys.modules[module].__file__).parent
        # the kernel cache is in the user folder, never in the installed package: the package has
        # only the kernels it ships
        shipped = {p.relative_to(installed).as_posix() for p in installed.rglob("*")
                   if p.name.endswith((".o", ".ptx", ".cubin", ".meta", ".cpp"))}
        index = json.loads(next(installed.glob("kernels_prebuilt/*/index.json")).read_text())
        assert shipped == {f"kernels_prebuilt/{index['warp']}/{rel}" for rel in index["files"]}
        for _ in range(2):  # disable and enable twice: nothing left behind
            addon_utils.disable(module, default_set=True)
            assert our_classes() == [] and our_handlers() == []
            addon_utils.enable(module, default_set=True)
            assert our_classes()
        assert cache.parent.exists()
    finally:
        addon_utils.disable(module, default_set=True)
        repo = bpy.context.preferences.extensions.repos["User Default"]
        bpy.ops.extensions.package_uninstall(repo_directory=repo.directory, pkg_id="skeleton_blobs")
        assert module not in bpy.context.preferences.addons


# --- headless .blend rendering and the sample scenes ------------------------------------------

@pytest.mark.slow
def test_headless_blend_render_cli(tmp_path):
    out = tmp_path / "frames"
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render",
                        str(REPO / "sample_scenes" / "two_points.blend"),
                        "--out", str(out), "--frames", "12-13", "--device", "cpu", "--width", "64", "--height", "36"],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    files = sorted(os.listdir(out))
    assert files == ["frame_0012.exr", "frame_0013.exr"]
    ids = next(v for k, v in read_exr(str(out / "frame_0012.exr")).items() if k.endswith("BlobID.X"))
    assert ids.shape == (36, 64) and set(np.unique(ids)) == {0.0, 1.0, 2.0}


@pytest.mark.slow
def test_headless_bad_blend_exits_2(tmp_path):
    bad = tmp_path / "broken.blend"
    bad.write_bytes(b"BLENDER-v500 this is not a blend file")
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines()[-1].startswith("error: ")


def test_step_scale_is_a_multiple_of_the_scenes_own_default_step(addon):
    """The add-on hands Step Scale over as it is and computes no step of its own: a line of
    point radius 0.25 at Step Scale 1.01 gets 1.01 times the default step (it got 4.04)."""
    from skeleton_blobs.addon import gather

    ob = new_curve("L", "POLY", [(-1, 0, 0), (1, 0, 0)], 0.5)
    for p in ob.data.splines[0].points:
        p.radius = 0.25
    add_camera()
    scene = bpy.context.scene
    dg = bpy.context.evaluated_depsgraph_get()

    def snapshot():
        return gather.build_scene(dg, gather.scene_camera(dg), 32, 32, 1).validate()

    default = snapshot()
    scene.skeleton_blobs.step_scale = 1.01
    dg = bpy.context.evaluated_depsgraph_get()
    scaled = snapshot()
    assert scaled.render.step is None and scaled.render.step_scale == pytest.approx(1.01)
    assert scaled.marching_step / default.marching_step == pytest.approx(1.01, rel=1e-6)
    assert default.marching_step == pytest.approx(default.thinnest / 8.0)


def test_export_keeps_the_film_and_the_motion_blur(addon, tmp_path, capsys):
    """An opaque film and motion blur reach the JSON file, and the command line renders it with
    the world behind the blobs and each time sample's collision."""
    from skeleton_blobs.backend.output import read_exr
    from skeleton_blobs.backend.sceneio import load_scene
    from skeleton_blobs.cli import main

    scene = setup_two_blobs()
    scene.render.film_transparent = False
    scene.world = bpy.data.worlds.new("w")
    if bpy.app.version < (5, 0, 0):
        scene.world.use_nodes = True
    bg = next(n for n in scene.world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground")
    bg.inputs["Color"].default_value, bg.inputs["Strength"].default_value = (0.2, 0.1, 0.05, 1.0), 1.0
    scene.render.use_motion_blur = True
    scene.skeleton_blobs.samples = 4
    a = bpy.data.objects["A"]
    a.location = (-1.4, 0, 0)
    a.keyframe_insert("location", frame=1)
    a.location = (-0.4, 0, 0)
    a.keyframe_insert("location", frame=2)
    scene.frame_set(1)
    path = tmp_path / "scene.json"
    assert bpy.ops.skeleton_blobs.export_json(filepath=str(path)) == {"FINISHED"}
    assert scene.frame_current == 1 and scene.frame_subframe == 0.0  # the export put the frame back
    data = json.loads(path.read_text())
    assert data["render"]["film_transparent"] is False
    assert data["render"]["film_color"] == pytest.approx([0.2, 0.1, 0.05], abs=1e-6)
    assert len(data["motion"]) == 4
    xs = [step["points"][0][0] for step in data["motion"]]
    assert max(xs) - min(xs) > 0.05  # A moves within the shutter
    sc = load_scene(str(path))
    assert not sc.render.film_transparent and len(sc.motion) == 4
    out = tmp_path / "o.exr"
    assert main(["render", str(path), "--out", str(out), "--device", "cpu"]) == 0, capsys.readouterr().err
    ch = read_exr(str(out))
    alpha = next(v for k, v in ch.items() if k.endswith("Combined.A"))
    red = next(v for k, v in ch.items() if k.endswith("Combined.R"))
    ids = next(v for k, v in ch.items() if k.endswith("BlobID.X"))
    assert np.allclose(alpha, 1.0) and (ids == 0).any() and np.allclose(red[:3, :3], 0.2, atol=1e-6)
