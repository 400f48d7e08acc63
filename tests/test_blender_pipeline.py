"""The render engine inside Blender's pipeline, as Blender's own engines are: panels, border
renders, view layers, pass toggles and names, film, holdout, files, warnings, preferences."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import skeleton_blobs  # noqa: E402
from skeleton_blobs.backend.output import read_exr  # noqa: E402

from helpers_blender import f12_png, new_curve, offscreen, setup_two_blobs, stand_in_viewport  # noqa: E402

pytestmark = pytest.mark.blender

PANELS = ("RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_output", "RENDER_PT_color_management",
          "VIEWLAYER_PT_layer_passes", "DATA_PT_camera", "DATA_PT_lens", "DATA_PT_camera_dof", "DATA_PT_light")


class _Context:
    engine = "SKELETON_BLOBS"


def polls(name):
    panel = getattr(bpy.types, name)
    return "SKELETON_BLOBS" in panel.COMPAT_ENGINES and panel.poll(_Context()) if hasattr(panel, "poll") else \
        "SKELETON_BLOBS" in panel.COMPAT_ENGINES


def test_blenders_panels_show_with_the_engine_and_go_with_it():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    skeleton_blobs.register()
    try:
        for name in PANELS:
            assert "SKELETON_BLOBS" in getattr(bpy.types, name).COMPAT_ENGINES, name
        for name in ("RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_output"):
            assert getattr(bpy.types, name).poll(_Context()), name
        assert bpy.types.SKELETON_BLOBS_PT_film.poll(_Context())
        assert bpy.types.SKELETON_BLOBS_PT_layer_passes.poll(_Context())
    finally:
        skeleton_blobs.unregister()
    for name in PANELS:
        assert "SKELETON_BLOBS" not in getattr(bpy.types, name).COMPAT_ENGINES, name
    assert not bpy.types.RENDER_PT_format.poll(_Context())


# Cycles' panels of settings the engine does not read: with the engine selected they stay hidden
CYCLES_ONLY = ("CYCLES_RENDER_PT_sampling", "CYCLES_RENDER_PT_light_paths", "CYCLES_RENDER_PT_volumes",
               "CYCLES_RENDER_PT_performance", "CYCLES_RENDER_PT_passes_crypto", "CYCLES_RENDER_PT_passes_aov",
               "CYCLES_RENDER_PT_passes_lightgroups", "CYCLES_RENDER_PT_film", "CYCLES_RENDER_PT_simplify",
               "CYCLES_RENDER_PT_motion_blur", "CYCLES_OBJECT_PT_visibility", "CYCLES_WORLD_PT_settings",
               "CYCLES_MATERIAL_PT_settings", "CYCLES_LIGHT_PT_nodes")
HONOURED = ("CYCLES_LIGHT_PT_light", "CYCLES_MATERIAL_PT_surface", "CYCLES_WORLD_PT_surface",
            "SKELETON_BLOBS_PT_motion_blur", "SKELETON_BLOBS_PT_film", "RENDER_PT_format", "DATA_PT_lens")


def test_only_the_panels_the_engine_honours_show():
    """Each honoured Cycles panel gets a COMPAT_ENGINES of its own: the set Cycles shares among
    its 85 panels is left as it was, so Sampling, Light Paths and the rest stay hidden, and
    unregistering gives every panel back its own set."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    cycles_set = bpy.types.CYCLES_RENDER_PT_sampling.COMPAT_ENGINES
    before = {n: getattr(bpy.types, n).COMPAT_ENGINES for n in CYCLES_ONLY + HONOURED[:3] if hasattr(bpy.types, n)}
    skeleton_blobs.register()
    try:
        for name in CYCLES_ONLY:  # their polls ask for context.engine in COMPAT_ENGINES first
            panel = getattr(bpy.types, name, None)
            if panel is not None:
                assert "SKELETON_BLOBS" not in panel.COMPAT_ENGINES, name
        for name in HONOURED:
            assert "SKELETON_BLOBS" in getattr(bpy.types, name).COMPAT_ENGINES, name
        for name in ("SKELETON_BLOBS_PT_motion_blur", "SKELETON_BLOBS_PT_film", "RENDER_PT_format"):
            assert getattr(bpy.types, name).poll(_Context()), name
        assert "SKELETON_BLOBS" not in cycles_set
    finally:
        skeleton_blobs.unregister()
    assert {n: getattr(bpy.types, n).COMPAT_ENGINES for n in before} == before
    assert all(getattr(bpy.types, n).COMPAT_ENGINES is engines for n, engines in before.items())
    assert "SKELETON_BLOBS" not in bpy.types.CYCLES_LIGHT_PT_light.COMPAT_ENGINES


def test_without_cycles_the_light_and_material_settings_come_from_eevee():
    from skeleton_blobs.addon import ui

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_disable(module="cycles")
    try:
        assert not hasattr(bpy.types, "CYCLES_LIGHT_PT_light")
        skeleton_blobs.register()
        try:
            assert {"DATA_PT_EEVEE_light", "EEVEE_MATERIAL_PT_surface", "EEVEE_WORLD_PT_surface"} <= \
                set(ui.honoured_panels())
            for name in ("DATA_PT_EEVEE_light", "EEVEE_MATERIAL_PT_surface", "EEVEE_WORLD_PT_surface"):
                panel = getattr(bpy.types, name)
                assert "SKELETON_BLOBS" in panel.COMPAT_ENGINES and "BLENDER_EEVEE" in panel.COMPAT_ENGINES, name
        finally:
            skeleton_blobs.unregister()
        assert "SKELETON_BLOBS" not in bpy.types.DATA_PT_EEVEE_light.COMPAT_ENGINES
    finally:
        bpy.ops.preferences.addon_enable(module="cycles")


def render_to(tmp_path, name, scene=None, layer=None):
    """F12 into a multilayer EXR; its channels as {name: array}."""
    from skeleton_blobs.addon.headless import configure_output

    scene = scene or bpy.context.scene
    scene.render.engine = "SKELETON_BLOBS"
    configure_output(scene, str(tmp_path))
    for vl in scene.view_layers:  # configure_output turns every pass on; the test decides
        vl.use_pass_z = vl.use_pass_normal = vl.use_pass_object_index = True
    scene.render.filepath = str(tmp_path / f"{name}.exr")
    bpy.ops.render.render(write_still=True)
    return read_exr(str(tmp_path / f"{name}.exr"))


def channel(ch, suffix, layer="ViewLayer"):
    return ch[f"{layer}.{suffix}"]


@pytest.mark.parametrize("crop", [False, True])
def test_a_border_render_is_the_same_region_of_the_full_render(addon, tmp_path, crop):
    scene = setup_two_blobs()
    scene.render.resolution_x, scene.render.resolution_y = 61, 37
    full = render_to(tmp_path, "full")
    r = scene.render
    r.use_border, r.use_crop_to_border = True, crop
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.21, 0.73, 0.12, 0.64
    part = render_to(tmp_path, f"border_{crop}")
    W, H = 61, 37
    x0, x1, y0, y1 = int(0.21 * W), int(0.73 * W), int(0.12 * H), int(0.64 * H)  # y from the bottom
    rows = slice(H - y1, H - y0)  # EXR rows top-down
    for suffix in ("Combined.R", "Combined.A", "Depth.Z", "BlobID.X"):
        want = channel(full, suffix)[rows, x0:x1]
        got = channel(part, suffix)
        if not crop:  # the full frame with only the border rendered
            assert got.shape == (H, W)
            got = got[rows, x0:x1]
        assert got.shape == want.shape and np.array_equal(got, want), suffix
    assert (channel(full, "BlobID.X")[rows, x0:x1] > 0).sum() > 100


def test_each_view_layer_renders_its_own_blobs_into_its_own_layer(addon, tmp_path):
    scene = setup_two_blobs()
    coll = bpy.data.collections.new("right")
    scene.collection.children.link(coll)
    b = bpy.data.objects["B"]
    scene.collection.objects.unlink(b)
    coll.objects.link(b)
    second = scene.view_layers.new("NoRight")
    second.layer_collection.children["right"].exclude = True
    ch = render_to(tmp_path, "layers")
    first_ids, second_ids = channel(ch, "BlobID.X"), channel(ch, "BlobID.X", "NoRight")
    assert set(np.unique(first_ids)) == {0, 1, 2}
    assert set(np.unique(second_ids)) == {0, 1}  # only A in the second layer
    assert channel(ch, "Combined.A", "NoRight").max() > 0.9


def test_pass_toggles_decide_the_passes_and_names_match_cycles(addon, tmp_path):
    scene = setup_two_blobs()
    vl = scene.view_layers[0]
    from skeleton_blobs.addon.headless import configure_output

    def names(engine):
        scene.render.engine = engine
        configure_output(scene, str(tmp_path))
        vl.use_pass_z, vl.use_pass_normal, vl.use_pass_object_index = True, False, True
        vl.skeleton_blobs.use_pass_blob_id = False
        if engine == "CYCLES":
            scene.cycles.samples = 1
            scene.cycles.device = "CPU"
        scene.render.filepath = str(tmp_path / f"{engine}.exr")
        bpy.ops.render.render(write_still=True)
        return {k.split(".", 1)[1].rsplit(".", 1)[0] for k in read_exr(str(tmp_path / f"{engine}.exr"))}

    ours = names("SKELETON_BLOBS")
    assert "Normal" not in ours and "BlobID" not in ours
    assert ours == names("CYCLES") - {"Noisy Image", "Denoising Albedo", "Denoising Normal"}


def test_film_opaque_gives_the_world_behind_the_blobs_with_alpha_1(addon, tmp_path):
    scene = setup_two_blobs()
    scene.skeleton_blobs.samples = 1  # a pixel is a hit or a miss
    world = bpy.data.worlds.new("w")
    scene.world = world
    world.color = (0.2, 0.1, 0.05)
    background = next((n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground"), None) \
        if world.node_tree is not None else None
    if background is not None:  # a world of nodes (every new world in 5.0): its Background node counts
        background.inputs["Color"].default_value = (0.1, 0.05, 0.025, 1.0)
        background.inputs["Strength"].default_value = 2.0
    scene.render.film_transparent = True
    clear = render_to(tmp_path, "transparent")
    scene.render.film_transparent = False
    opaque = render_to(tmp_path, "opaque")
    miss = channel(clear, "BlobID.X") == 0
    assert miss.sum() > 100 and np.all(channel(clear, "Combined.A")[miss] == 0)
    assert np.allclose(channel(opaque, "Combined.A"), 1.0)
    assert np.allclose(channel(opaque, "Combined.R")[miss], 0.2)
    assert np.allclose(channel(opaque, "Combined.B")[miss], 0.05)


def test_holdout_collections_and_objects_cut_alpha(addon, tmp_path):
    scene = setup_two_blobs()
    scene.skeleton_blobs.samples = 1
    before = render_to(tmp_path, "plain")
    bpy.data.objects["B"].is_holdout = True
    held = render_to(tmp_path, "held")
    ids = channel(before, "BlobID.X")
    assert np.all(channel(held, "Combined.A")[ids == 2] == 0) and np.all(channel(held, "Combined.A")[ids == 1] > 0)
    bpy.data.objects["B"].is_holdout = False
    coll = bpy.data.collections.new("hold")
    scene.collection.children.link(coll)
    a = bpy.data.objects["A"]
    scene.collection.objects.unlink(a)
    coll.objects.link(a)
    scene.view_layers[0].layer_collection.children["hold"].holdout = True
    held = render_to(tmp_path, "held_collection")
    assert np.all(channel(held, "Combined.A")[ids == 1] == 0) and np.all(channel(held, "Combined.A")[ids == 2] > 0)


def test_settings_not_honoured_are_named_once_each(addon, tmp_path):
    scene = setup_two_blobs()
    scene.camera.data.dof.use_dof = True
    scene.render.use_motion_blur = True
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))  # honoured
    area = bpy.data.objects.new("area", bpy.data.lights.new("area", "AREA"))
    area.data.spread = 1.0  # not yet
    scene.collection.objects.link(sun)
    scene.collection.objects.link(area)
    from skeleton_blobs.addon import engine, gather

    dg = bpy.context.evaluated_depsgraph_get()
    said = engine.unhonoured(scene, dg, scene.camera.evaluated_get(dg))
    assert said == ["an area light's spread (it lights as a full 180 degrees)"]
    scene.camera.data.type = "PANO"  # honoured, as depth of field and motion blur are
    assert engine.unhonoured(scene, dg, scene.camera) == said
    if "CUSTOM" in {i.identifier for i in scene.camera.data.bl_rna.properties["type"].enum_items}:
        scene.camera.data.type = "CUSTOM"
        assert engine.unhonoured(scene, dg, scene.camera)[0] == "custom (OSL) cameras (rendered as perspective)"
    assert gather  # the warnings go through the engine's report (rendered below without error)
    scene.camera.data.type = "PERSP"
    render_to(tmp_path, "warned")


def test_reports_use_the_interfaces_names(addon, tmp_path):
    from skeleton_blobs.addon.messages import ui_names

    assert ui_names("deformation.iso: must be greater than m (1.3), got 1.2") == \
        "Iso Value: must be greater than Peak (1.3), got 1.2"
    assert ui_names("deformation.iso: must be greater than m (0.8999999761581421), got 0.5") == \
        "Iso Value: must be greater than Peak (0.9), got 0.5"
    assert ui_names("render.step = 1.2345678e-07 takes") == "Step Scale = 1.235e-07 takes"
    assert ui_names("objects[1] (B).params.width: must be > 0") == "B: Radius: must be > 0"
    scene = setup_two_blobs()
    scene.skeleton_blobs.m = 5.0
    scene.render.engine = "SKELETON_BLOBS"
    scene.render.filepath = str(tmp_path / "bad.png")
    with pytest.raises(RuntimeError, match=r"Skeleton Blobs: Iso Value: must be greater than Peak \(5.0\), got 2.3"):
        bpy.ops.render.render(write_still=True)


def test_preferences_hold_the_default_device_and_kernel_cache(addon):
    from skeleton_blobs.addon.properties import SkeletonBlobsPreferences

    assert SkeletonBlobsPreferences.bl_idname == "skeleton_blobs"
    props = SkeletonBlobsPreferences.bl_rna.properties
    assert props["device"].default == "AUTO" and props["kernel_cache"].subtype == "DIR_PATH"


def test_the_image_survives_save_and_reload_when_a_material_uses_it(addon, tmp_path):
    setup_two_blobs()
    assert bpy.ops.skeleton_blobs.update_image() == {"FINISHED"}
    img = bpy.data.images["Skeleton Blobs"]
    mat = bpy.data.materials.new("uses it")
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = img
    before = np.empty(len(img.pixels), np.float32)
    img.pixels.foreach_get(before)
    path = str(tmp_path / "saved.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    img = bpy.data.images["Skeleton Blobs"]
    after = np.empty(len(img.pixels), np.float32)
    img.pixels.foreach_get(after)
    assert len(after) == len(before) and np.allclose(after, before, atol=1e-3) and before[3::4].max() > 0.9


def test_the_command_lines_exr_has_blenders_layout(addon, tmp_path, capsys):
    """A JSON scene's EXR and the engine's multilayer EXR of the same scene have the same channels
    and, for the same samples, the same blob ids."""
    from skeleton_blobs.backend.output import EXR_CHANNELS
    from skeleton_blobs.cli import main

    scene = setup_two_blobs()
    blender = render_to(tmp_path, "blender")
    assert bpy.ops.skeleton_blobs.export_json(filepath=str(tmp_path / "s.json")) == {"FINISHED"}
    assert main(["render", str(tmp_path / "s.json"), "--out", str(tmp_path / "json.exr"), "--device", "cpu"]) == 0
    ours = read_exr(str(tmp_path / "json.exr"))
    assert set(ours) == set(blender) == set(EXR_CHANNELS)
    assert np.array_equal(ours["ViewLayer.BlobID.X"], blender["ViewLayer.BlobID.X"])
    assert np.array_equal(ours["ViewLayer.Object Index.X"], blender["ViewLayer.Object Index.X"])
    assert scene.name


@pytest.mark.parametrize("view", ["AgX", "Standard"])
def test_png_previews_go_through_the_scenes_colour_management(addon, tmp_path, view):
    """The PNG beside each headless frame is what Blender itself saves of the render as a PNG."""
    from PIL import Image

    from skeleton_blobs.addon.headless import combined_to_png

    scene = setup_two_blobs()
    scene.view_settings.view_transform = view
    scene.render.dither_intensity = 0.0  # Blender's own PNG would carry +-1 of noise
    render_to(tmp_path, "frame")
    combined_to_png(str(tmp_path / "frame.exr"), str(tmp_path / "preview.png"), scene)
    if hasattr(scene.render.image_settings, "media_type"):
        scene.render.image_settings.media_type = "IMAGE"
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.image_settings.color_depth = "8"
    scene.render.filepath = str(tmp_path / "blender.png")
    bpy.ops.render.render(write_still=True)
    ours = np.asarray(Image.open(tmp_path / "preview.png"), np.int16)
    theirs = np.asarray(Image.open(tmp_path / "blender.png"), np.int16)
    assert ours.shape == theirs.shape and np.abs(ours - theirs).max() <= 1
    assert np.abs(ours[..., :3] - theirs[..., :3]).mean() < 0.1


def test_the_overlay_shows_only_what_a_local_view_shows(addon):
    from skeleton_blobs.addon import gather
    from skeleton_blobs.addon.live import overlay

    setup_two_blobs()

    class Space:  # a 3D viewport in local view that holds A
        local_view = True

    class Plain:
        local_view = None

    assert overlay.local_view_filter(Plain()) is None and overlay.local_view_filter(None) is None
    test = overlay.local_view_filter(Space())
    assert callable(test)
    dg = bpy.context.evaluated_depsgraph_get()
    model, dfm = gather.scene_settings_snapshot(bpy.context.scene)
    shown = gather.gather_objects(dg, model, dfm, include=lambda ob: ob.name == "A")
    assert [o.name for o in shown] == ["A"]


@pytest.mark.parametrize("view,exposure", [("AgX", 0.0), ("Standard", 0.0), ("AgX", 1.5)])
def test_the_viewport_shows_what_f12_shows(addon, tmp_path, view, exposure):
    """The overlay (and the rendered viewport, which draws the same way) against the F12 PNG
    under the scene's view transform: within 1/255 where the blobs cover a pixel."""
    from skeleton_blobs.addon import runtime
    from skeleton_blobs.addon.live import overlay

    scene = setup_two_blobs()
    scene.skeleton_blobs.samples = 1
    scene.view_settings.view_transform = view
    scene.view_settings.exposure = exposure
    f12 = f12_png(scene, tmp_path)
    w, h = scene.render.resolution_x, scene.render.resolution_y
    res = runtime.get_renderer("CPU").render(gather_camera(scene), bottom_up=True, rgba_only=True)
    drawn = offscreen(w, h, lambda: overlay.draw_texture(overlay.upload_texture(res.rgba), w, h, scene=scene))
    full = f12[..., 3] == 1.0
    assert full.sum() > 500
    assert np.abs(drawn[full][:, :3] - f12[full][:, :3]).max() <= 1.0 / 255 + 1e-6


def gather_camera(scene):
    from skeleton_blobs.addon import gather

    dg = bpy.context.evaluated_depsgraph_get()
    cam = gather.camera_from_object(scene.camera.evaluated_get(dg))
    w, h = gather.render_size(scene)
    return gather.build_scene(dg, cam, w, h, 1).validate()


def test_rendered_shading_draws_what_f12_renders_with_the_film(addon, tmp_path):
    """The engine's view_draw is overlay.draw_view over the film's background: a stand-in viewport
    (the camera's matrices) asks the worker for a render, then draws it like F12's PNG."""
    import time

    from skeleton_blobs.addon import engine
    from skeleton_blobs.addon.live import overlay, timer
    from skeleton_blobs.addon.live.state import LIVE

    scene = setup_two_blobs()
    scene.skeleton_blobs.samples = scene.skeleton_blobs.viewport_samples = 1
    scene.render.film_transparent = False
    scene.world = bpy.data.worlds.new("w")
    f12 = f12_png(scene, tmp_path)
    w, h = scene.render.resolution_x, scene.render.resolution_y

    ctx = stand_in_viewport(scene, w, h, "RENDERED")
    assert overlay.rendered_by_engine(ctx)  # the overlay stays out of the engine's way there
    background = engine.film_background(scene)
    view = None
    drawn = None
    deadline = time.time() + 60
    while time.time() < deadline:
        pixels = offscreen(w, h, lambda: overlay.draw_view(ctx, 1.0, background))
        view = LIVE.views[12345]
        view.collect()
        if view.shown is not None and view.shown[1] == 1.0 and view.texture is not None and \
                view.texture[0] is view.shown:
            drawn = pixels
            break
        time.sleep(0.05)
        timer.tick()
    assert drawn is not None, "the worker's render never arrived"
    assert np.allclose(drawn[..., 3], 1.0)  # an opaque film: the world behind the blobs
    assert np.abs(drawn[..., :3] - f12[..., :3]).max() <= 1.0 / 255 + 1e-6


def test_preserve_volume_reaches_the_render_from_the_scene_settings(addon):
    from skeleton_blobs.addon import gather

    scene = setup_two_blobs()
    scene.skeleton_blobs.preserve_volume = True
    dg = bpy.context.evaluated_depsgraph_get()
    snap = gather.build_scene(dg, gather.camera_from_object(scene.camera), 32, 20, 1).validate()
    assert snap.deformation.preserve_volume is True


def test_unhonoured_materials_passes_meshes_and_visibility_are_named(addon, tmp_path):
    """Each thing the engine does not render yet is named once: a material's alpha and
    transmission, a shader its programs do not evaluate, shadow catchers, the Mist/Vector passes,
    and hair curves (a texture, an emission and a blob's ray visibility are honoured: no word)."""
    from skeleton_blobs.addon import engine

    scene = setup_two_blobs()
    a, b = bpy.data.objects["A"], bpy.data.objects["B"]
    dg = bpy.context.evaluated_depsgraph_get()
    assert engine.unhonoured(scene, dg, scene.camera.evaluated_get(dg)) == []

    def principled(name):
        mat = bpy.data.materials.new(name)
        if bpy.app.version < (5, 0, 0):
            mat.use_nodes = True
        return mat, next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")

    skin, node = principled("Skin")
    checker = skin.node_tree.nodes.new("ShaderNodeTexChecker")
    skin.node_tree.links.new(checker.outputs["Color"], node.inputs["Base Color"])
    node.inputs["Emission Strength"].default_value = 2.0
    node.inputs["Emission Color"].default_value = (1.0, 0.5, 0.2, 1.0)
    node.inputs["Alpha"].default_value = 0.5
    node.inputs["Transmission Weight"].default_value = 1.0
    a.skeleton_blob.material = skin
    toon = bpy.data.materials.new("Toon")
    if bpy.app.version < (5, 0, 0):
        toon.use_nodes = True
    tree = toon.node_tree
    tree.nodes.remove(next(n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"))
    mix = tree.nodes.new("ShaderNodeMixShader")
    tree.links.new(mix.outputs[0], next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
                   .inputs["Surface"])
    tree.links.new(tree.nodes.new("ShaderNodeBsdfToon").outputs[0], mix.inputs[1])
    b.skeleton_blob.material = toon
    b.visible_shadow = False
    floor = bpy.data.objects.new("Floor", bpy.data.meshes.new("Floor"))
    scene.collection.objects.link(floor)
    floor.is_shadow_catcher = True
    hair = bpy.data.objects.new("Hair", bpy.data.hair_curves.new("Hair"))
    scene.collection.objects.link(hair)
    scene.view_layers[0].use_pass_mist = scene.view_layers[0].use_pass_vector = True
    dg = bpy.context.evaluated_depsgraph_get()
    said = engine.unhonoured(scene, dg, scene.camera.evaluated_get(dg))
    assert said == ["transparent shadows (partly transparent surfaces cast full shadow) in material 'Skin'",
                    "the transmission of material 'Skin'",
                    "the Toon BSDF shader in material 'Toon' (its viewport colour is used)",
                    "shadow catchers", "the Mist, Vector passes",
                    "hair curves, point clouds, volumes and grease pencil (the scene's meshes, curves and text "
                    "are drawn)"], said
    assert len(said) == len(set(said))


def test_an_objects_ray_visibility_reaches_f12(addon, tmp_path):
    setup_two_blobs()
    bpy.data.objects["B"].visible_camera = False
    ch = render_to(tmp_path, "hidden")
    ids = channel(ch, "BlobID.X")
    assert (ids == 1).any() and not (ids == 2).any()


@pytest.mark.parametrize("shading", ["SOLID", "RENDERED"])
def test_a_wall_in_front_hides_the_blobs_in_the_viewport(addon, tmp_path, shading):
    """The overlay and Rendered shading draw each pixel at its blob's depth against the
    viewport's depth buffer: a wall between the camera and blob B (drawn first, as the viewport
    draws its meshes) hides B, and A beside it shows as before."""
    import time

    import gpu
    from gpu_extras.batch import batch_for_shader

    from skeleton_blobs.addon import engine
    from skeleton_blobs.addon.live import overlay, timer
    from skeleton_blobs.addon.live.state import LIVE

    scene = setup_two_blobs()
    scene.skeleton_blobs.samples = scene.skeleton_blobs.viewport_samples = 1
    scene.render.film_transparent = shading == "SOLID"
    f12_png(scene, tmp_path)  # (background mode's GPU context for drawing)
    w, h = scene.render.resolution_x, scene.render.resolution_y
    ctx = stand_in_viewport(scene, w, h, shading)
    background = engine.film_background(scene) if shading == "RENDERED" else (0.0, 0.0, 0.0, 0.0)
    wall_color = (1.0, 0.0, 1.0, 1.0)

    def draw(wall):
        if wall:  # a wall at y = -3 over x >= 0.3, in front of B (the camera looks along +y from y = -8)
            from mathutils import Matrix

            shader = gpu.shader.from_builtin("UNIFORM_COLOR")
            quad = batch_for_shader(shader, "TRI_STRIP", {"pos": ((0.3, -3, -3), (4, -3, -3), (0.3, -3, 3),
                                                                  (4, -3, 3))})
            with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
                gpu.matrix.load_matrix(Matrix(ctx.region_data.view_matrix))
                gpu.matrix.load_projection_matrix(Matrix(ctx.region_data.window_matrix))
                gpu.state.depth_test_set("LESS_EQUAL")
                shader.bind()
                shader.uniform_float("color", wall_color)
                quad.draw(shader)
                gpu.state.depth_test_set("NONE")
        overlay.draw_view(ctx, 1.0, background)

    pictures = {}
    for wall in (False, True):
        deadline = time.time() + 60
        while time.time() < deadline:
            pixels = offscreen(w, h, lambda wall=wall: draw(wall))
            view = LIVE.views[12345]
            view.collect()
            if view.shown is not None and view.shown[1] == 1.0 and view.texture is not None and \
                    view.texture[0] is view.shown:
                pictures[wall] = pixels
                break
            time.sleep(0.05)
            timer.tick()
        assert wall in pictures, "the worker's render never arrived"
    plain, walled = pictures[False], pictures[True]
    is_wall = np.all(np.abs(walled - wall_color) < 1e-3, axis=-1)
    right, left = np.zeros((h, w), bool), np.zeros((h, w), bool)
    right[:, w // 2 + 8:], left[:, : w // 2 - 8] = True, True
    blob = plain[..., 3] > 0.99 if shading == "SOLID" else np.any(np.abs(plain - plain[0, 0]) > 1e-3, axis=-1)
    assert (blob & right).sum() > 50 and (blob & left).sum() > 50
    assert is_wall[blob & right].all()  # B is behind the wall: the wall shows there
    assert np.allclose(walled[blob & left], plain[blob & left], atol=1e-6)  # A is not behind it


def test_scales_a_blob_cannot_follow_are_named(addon):
    """A point blob scaled (1, 1, 2) stays a sphere, a curve scaled across its line stays round:
    each is named; a curve scaled along its length is drawn as Blender bevels it, without a word."""
    from skeleton_blobs.addon import engine

    scene = setup_two_blobs()
    line = new_curve("L", "POLY", [(-1, 0, -1), (1, 0, -1)], 0.3)

    def said():
        dg = bpy.context.evaluated_depsgraph_get()
        return engine.unhonoured(scene, dg, scene.camera.evaluated_get(dg))

    line.scale = (2.0, 1.0, 1.0)  # along its length (x)
    assert said() == []
    line.scale = (1.0, 1.0, 2.0)  # across it
    assert said() == ["a line blob's scale that differs across the line (it is round, of the mean thickness, "
                      "not elliptic)"]
    line.scale = (1.0, 1.0, 1.0)
    bpy.data.objects["A"].scale = (1.0, 1.0, 2.0)
    assert said() == ["a point blob's non-uniform scale (it is a sphere of its largest axis' scale, not an "
                      "ellipsoid)"]
