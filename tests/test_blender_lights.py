"""Blender's lights, shadows, materials and world in the engine's render, against Cycles (bpy, CPU,
small sizes): a point blob and a line blob lit by each light type as Cycles lights a UV sphere
and a capsule mesh of the same shapes (both with a Diffuse BSDF); the shadow one blob casts on
another; how roughness spreads a highlight; the world as ambient light and background."""

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from helpers_blender import (  # noqa: E402
    add_camera,
    add_light,
    black_world,
    capsule_mesh,
    f12_png,
    material,
    new_curve,
    new_empty,
    offscreen,
    render_still,
    sphere_mesh,
    stand_in_viewport,
)

pytestmark = pytest.mark.blender

BALL = ((0.0, 0.0, 0.0), 1.0)  # centre, radius
TUBE = ((1.9, -0.4, -0.7), (2.3, 0.5, 0.9), 0.55)  # ends, radius


def blobs_and_meshes(mat):
    """The ball and the tube as blobs (an empty, a curve) and as meshes (Cycles' stand-ins, which
    render_still() keeps out of the engine's picture), all wearing `mat`."""
    scene = bpy.context.scene
    scene.skeleton_blobs.device = "CPU"
    ball = new_empty("Ball", BALL[0], BALL[1])
    ball.skeleton_blob.material = mat
    tube = new_curve("Tube", "POLY", [TUBE[0], TUBE[1]], TUBE[2])
    tube.data.materials.append(mat)
    for ob in (sphere_mesh("BallMesh", *BALL), capsule_mesh("TubeMesh", *TUBE)):
        ob.data.materials.append(mat)
    add_camera(loc=(1.2, -7.0, 1.0), rot=(math.radians(84), 0, math.radians(4)))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 96, 64, 100
    black_world(scene)
    return scene


def lit_error(ours, cycles):
    """Mean absolute error of the colour over the pixels both cover fully and Cycles lights
    directly, relative to their mean; and how many such pixels there are."""
    both = (ours[..., 3] > 0.999) & (cycles[..., 3] > 0.999)
    lum = cycles[..., :3].mean(-1)
    lit = both & (lum > 0.05 * np.quantile(lum[both], 0.9))  # (not the highlight's peak)
    err = np.abs(ours[..., :3] - cycles[..., :3])[lit].mean() / cycles[..., :3][lit].mean()
    return float(err), int(lit.sum())


LIGHTS = {
    "POINT": dict(loc=(-2.5, -4.0, 3.0), energy=900.0, shadow_soft_size=0.2),
    "SPOT": dict(loc=(-1.5, -5.0, 2.5), energy=1500.0, shadow_soft_size=0.1, spot_size=math.radians(38),
                 spot_blend=0.4),
    "SUN": dict(loc=(-3.0, -3.0, 4.0), energy=4.0, angle=math.radians(6)),
    "AREA": dict(loc=(-2.0, -4.5, 2.0), energy=700.0, shape="RECTANGLE", size=1.5, size_y=0.6),
}


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(LIGHTS))
def test_each_light_type_lights_the_blobs_as_cycles_lights_the_meshes(addon, tmp_path, kind):
    scene = blobs_and_meshes(material("grey"))
    settings = dict(LIGHTS[kind])
    add_light(kind, settings.pop("loc"), **settings)
    ours = render_still(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 32)
    cycles = render_still(scene, "CYCLES", tmp_path / "cycles.exr", 256)
    err, count = lit_error(ours, cycles)
    assert count > 1200, count  # both shapes, most of their lit sides
    print(f"{kind}: mean absolute error {err:.4f} of the mean over {count} directly lit pixels")
    assert err <= 0.05, (kind, err)


@pytest.mark.slow
def test_a_blob_casts_the_shadow_cycles_casts(addon, tmp_path):
    """A small ball between a sun and the big ball: the shadow on the big ball, as the pixels that
    lose more than half their light when the light casts shadows."""
    scene = blobs_and_meshes(material("grey"))
    small = new_empty("Small", (-0.75, -1.2, 0.95), 0.5)
    small.skeleton_blob.material = bpy.data.materials["grey"]
    sphere_mesh("SmallMesh", (-0.75, -1.2, 0.95), 0.5).data.materials.append(bpy.data.materials["grey"])
    sun = add_light("SUN", (-3.0, -4.0, 4.0), target=(0.0, 0.0, 0.0), energy=4.0, angle=math.radians(3))
    masks = []
    for engine, samples in (("SKELETON_BLOBS", 16), ("CYCLES", 128)):
        sun.data.use_shadow = True
        lit = render_still(scene, engine, tmp_path / f"{engine}-shadow.exr", samples)
        sun.data.use_shadow = False
        unlit = render_still(scene, engine, tmp_path / f"{engine}-none.exr", samples)
        both = (lit[..., 3] > 0.999) & (unlit[..., 3] > 0.999)
        lum, ref = lit[..., :3].mean(-1), unlit[..., :3].mean(-1)
        masks.append(both & (ref > 0.05) & (lum < 0.5 * ref))
    ours, cycles = masks
    assert cycles.sum() > 150, cycles.sum()
    iou = (ours & cycles).sum() / (ours | cycles).sum()
    print(f"shadow: IoU {iou:.3f}, {ours.sum()} and {cycles.sum()} pixels")
    assert iou >= 0.9, iou


def highlight_size(img):
    """Pixels over half the picture's brightest: the highlight of a purely specular (metallic) ball."""
    lum = img[..., :3].mean(-1) * (img[..., 3] > 0.999)
    return int((lum > 0.5 * lum.max()).sum())


@pytest.mark.slow
def test_roughness_and_base_colour_change_the_picture_as_in_cycles(addon, tmp_path):
    """A metallic ball under a point light: the highlight grows with roughness, in the same order
    and nearly the same sizes as Cycles'; a red base colour tints it as it tints Cycles'."""
    scene = blobs_and_meshes(material("metal", (0.9, 0.3, 0.2), {"Metallic": 1.0, "Roughness": 0.2}))
    bpy.data.objects["Tube"].skeleton_blob.enabled = False
    bpy.data.objects["TubeMesh"].hide_render = True
    add_light("POINT", (-2.0, -5.0, 2.5), target=(0.0, 0.0, 0.0), energy=2000.0, shadow_soft_size=0.05)
    node = bpy.data.materials["metal"].node_tree.nodes["Principled BSDF"]
    sizes = {"ours": [], "cycles": []}
    for rough in (0.3, 0.5, 0.8):
        node.inputs["Roughness"].default_value = rough
        ours = render_still(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 16)
        cycles = render_still(scene, "CYCLES", tmp_path / "cycles.exr", 128)
        sizes["ours"].append(highlight_size(ours))
        sizes["cycles"].append(highlight_size(cycles))
        tint = lambda img: img[..., 0].sum() / img[..., 1].sum()  # noqa: E731
        assert tint(ours) == pytest.approx(tint(cycles), rel=0.1)
    print("highlight sizes", sizes)
    assert sizes["ours"] == sorted(sizes["ours"]) and sizes["cycles"] == sorted(sizes["cycles"]), sizes
    assert sizes["ours"][0] < sizes["ours"][-1] / 2
    for o, c in zip(sizes["ours"], sizes["cycles"]):
        assert o == pytest.approx(c, rel=0.35), sizes


@pytest.mark.slow
def test_the_world_lights_the_blobs_and_is_seen_behind_them(addon, tmp_path):
    """A uniform world and no light: the blobs lit by it as Cycles lights the meshes (the tube's
    shadow on the ball included), and seen behind them on an opaque film."""
    scene = blobs_and_meshes(material("grey"))
    black_world(scene, (0.3, 0.4, 0.5), 2.0)
    scene.skeleton_blobs.lighting = "SCENE"  # no light: Automatic would take the studio light
    ours = render_still(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 64)
    cycles = render_still(scene, "CYCLES", tmp_path / "cycles.exr", 256)
    err, count = lit_error(ours, cycles)
    print(f"world: mean absolute error {err:.4f} over {count} pixels")
    assert count > 1500 and err <= 0.05, (err, count)
    opaque = render_still(scene, "SKELETON_BLOBS", tmp_path / "opaque.exr", 1, transparent=False)
    assert np.allclose(opaque[0, 0], (0.6, 0.8, 1.0, 1.0), atol=1e-5)


def test_lights_materials_and_world_are_gathered(addon):
    from skeleton_blobs.addon import gather

    scene = bpy.context.scene
    mat = material("shiny", (0.2, 0.5, 0.9), {"Roughness": 0.3, "Metallic": 0.25, "IOR": 1.45})
    ball = new_empty("Ball", (0, 0, 0), 1.0)
    ball.skeleton_blob.material = mat
    new_empty("Plain", (3, 0, 0), 0.5)
    add_camera()
    spot = add_light("SPOT", (0, -4, 3), energy=250.0, spot_size=math.radians(50), spot_blend=0.2)
    spot.data.color = (1.0, 0.5, 0.25)
    if hasattr(spot.data, "exposure"):
        spot.data.exposure = 1.0
    hidden = add_light("POINT", (1, 1, 1), energy=1000.0)
    hidden.hide_render = True
    black_world(scene, (0.1, 0.2, 0.3), 0.5)
    dg = bpy.context.evaluated_depsgraph_get()
    snap = gather.build_scene(dg, gather.scene_camera(dg), 32, 32, 1, for_render=True).validate()
    assert snap.lighting == "SCENE" and [li.name for li in snap.lights] == ["spot"]
    li = snap.lights[0]
    assert li.type == "SPOT" and li.spot_size == pytest.approx(math.radians(50)) and li.spot_blend == pytest.approx(0.2)
    assert li.energy == pytest.approx(500.0 if hasattr(spot.data, "exposure") else 250.0)
    assert li.color == pytest.approx((1.0, 0.5, 0.25))
    assert np.allclose(li.matrix_world, np.array(spot.matrix_world))
    assert snap.world.color == pytest.approx((0.05, 0.1, 0.15))
    i = snap.names.index("Ball")
    assert snap.color[i] == pytest.approx((0.2, 0.5, 0.9))
    assert snap.material[i] == pytest.approx((0.3, 0.25, 1.45, 0.5))
    j = snap.names.index("Plain")  # no material: the blob's own colour
    assert snap.color[j] == pytest.approx(tuple(bpy.data.objects["Plain"].skeleton_blob.color))
    spot.visible_glossy = False  # Glossy ray visibility off: the light leaves the specular layer alone
    spot.data.use_shadow = False
    dg = bpy.context.evaluated_depsgraph_get()
    li = gather.build_scene(dg, gather.scene_camera(dg), 32, 32, 1).validate().lights[0]
    assert li.diffuse and not li.specular and not li.cast_shadow
    scene.skeleton_blobs.lighting = "STUDIO"
    assert not gather.build_scene(dg, gather.scene_camera(dg), 32, 32, 1).validate().lit
    scene.skeleton_blobs.lighting = "AUTO"
    bpy.data.objects.remove(spot)
    dg = bpy.context.evaluated_depsgraph_get()
    assert not gather.build_scene(dg, gather.scene_camera(dg), 32, 32, 1, for_render=True).validate().lit


@pytest.mark.slow
@pytest.mark.parametrize("settings", [{"Roughness": 0.5}, {"Roughness": 0.25, "Metallic": 0.6}],
                         ids=["dielectric", "part-metal"])
def test_a_principled_material_shades_as_in_cycles(addon, tmp_path, settings):
    """The Principled BSDF's diffuse and specular layers under a point and an area light."""
    scene = blobs_and_meshes(material("principled", (0.7, 0.5, 0.3), settings))
    add_light("POINT", (-2.5, -4.0, 3.0), energy=600.0, shadow_soft_size=0.2)
    add_light("AREA", (3.5, -3.0, 1.0), energy=400.0, shape="DISK", size=1.0)
    ours = render_still(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 32)
    cycles = render_still(scene, "CYCLES", tmp_path / "cycles.exr", 256)
    err, count = lit_error(ours, cycles)
    print(f"principled {settings}: mean absolute error {err:.4f} over {count} pixels")
    assert count > 1500 and err <= 0.05, (err, count)


@pytest.mark.slow
def test_the_exported_scene_renders_the_lit_picture_f12_renders(addon, tmp_path):
    """File > Export > Skeleton Blobs Scene carries the lights, world and materials: the command
    line's picture of it is F12's."""
    from skeleton_blobs.backend.renderer import Renderer
    from skeleton_blobs.backend.sceneio import load_scene

    scene = blobs_and_meshes(material("principled", (0.7, 0.5, 0.3), {"Roughness": 0.4, "Metallic": 0.3}))
    black_world(scene, (0.2, 0.3, 0.4), 0.5)
    add_light("AREA", (-2.0, -4.5, 2.0), energy=500.0, shape="ELLIPSE", size=1.2, size_y=0.5)
    add_light("SPOT", (2.5, -4.0, 3.0), energy=900.0, spot_size=math.radians(40), spot_blend=0.3)
    f12 = render_still(scene, "SKELETON_BLOBS", tmp_path / "f12.exr", 8)
    path = str(tmp_path / "scene.json")
    assert bpy.ops.skeleton_blobs.export_json(filepath=path) == {"FINISHED"}
    exported = load_scene(path)
    assert exported.lit and len(exported.lights) == 2 and exported.world.color == pytest.approx((0.1, 0.15, 0.2))
    ours = Renderer("cpu").render(exported).rgba
    assert np.abs(ours - f12).max() < 1e-4


def test_editing_a_blobs_material_updates_the_picture_and_other_materials_do_not(addon):
    from skeleton_blobs.addon.live import timer

    worn, other = material("worn"), material("other")
    new_empty("Ball", (0, 0, 0), 1.0).skeleton_blob.material = worn
    image = bpy.data.images.new("unrelated", 4, 4)
    assert not timer.changes_no_blob([worn])
    assert timer.changes_no_blob([other, image])
    assert not timer.changes_no_blob([bpy.data.objects["Ball"]])


def test_a_settled_lit_viewport_refines_its_picture_in_doubling_batches():
    from skeleton_blobs.addon.live.state import LIT_VIEWPORT_SAMPLES, SETTLE_SECONDS, ViewState

    v = ViewState()
    v.key, v.changed_at, v.samples_target = "k", 0.0, LIT_VIEWPORT_SAMPLES
    v.shown, v.shown_samples = ("k", 1.0, "img"), 1
    assert v.wanted_refinement(SETTLE_SECONDS / 2, 1.0) is None  # not settled yet
    batches = []
    while (batch := v.wanted_refinement(1.0, 1.0)) is not None:
        batches.append(batch)
        v.shown_samples += batch[1]
    assert batches == [(1, 1), (2, 2), (4, 4), (8, 8), (16, 16)] and v.shown_samples == LIT_VIEWPORT_SAMPLES
    v.shown_samples, v.shown = 1, ("k", 0.35, "img")  # a low-resolution picture gets its full one first
    assert v.wanted_refinement(1.0, 1.0) is None
    v.shown, v.key = ("k", 1.0, "img"), "moved"
    assert v.wanted_refinement(1.0, 1.0) is None
    v.key, v.samples_target = "k", 1  # a studio-lit view stops at its render's samples
    assert v.wanted_refinement(1.0, 1.0) is None


def test_the_overlay_refines_a_lit_view_to_the_picture_of_all_its_samples(addon, tmp_path):
    """The worker's batches, averaged into the shown picture, make the picture all those samples
    make in one render."""
    import time

    from skeleton_blobs.addon import runtime
    from skeleton_blobs.addon.live import worker
    from skeleton_blobs.addon.live.state import ViewState

    blobs_and_meshes(material("grey"))
    add_light("AREA", (-2.0, -4.5, 2.0), energy=700.0, shape="RECTANGLE", size=1.5, size_y=0.6)
    dg = bpy.context.evaluated_depsgraph_get()
    from skeleton_blobs.addon import gather

    def snap(samples):
        return gather.build_scene(dg, gather.scene_camera(dg), 48, 32, samples).validate()

    view = ViewState()
    view.key = "k"
    for first, samples in ((0, 1), (1, 1), (2, 2)):
        worker.submit(view, "k", 1.0, snap(samples), "CPU", first_sample=first)
        for _ in range(400):
            if view.collect():
                break
            time.sleep(0.01)
        assert view.shown_samples == first + samples
    whole = runtime.get_renderer("CPU", "overlay").render(snap(4), bottom_up=True, rgba_only=True).rgba
    assert np.abs(view.shown[2] - whole).max() < 1e-5


@pytest.mark.parametrize("shading", ["SOLID", "RENDERED"])
def test_a_lit_viewport_draws_what_f12_renders(addon, tmp_path, shading):
    """A scene lit by its lights, in the overlay (Solid shading) and in Rendered shading: the view
    settles, its picture is refined to LIT_VIEWPORT_SAMPLES samples, and it is F12's picture of
    that many samples (the PNG, through the scene's view transform), where F12 covers a pixel.
    The overlay failed with a NameError for every lit scene before a test drew one."""
    import time

    from skeleton_blobs.addon import engine
    from skeleton_blobs.addon.live import overlay, timer
    from skeleton_blobs.addon.live.state import LIT_VIEWPORT_SAMPLES, LIVE

    scene = blobs_and_meshes(material("grey"))
    for ob in [o for o in bpy.data.objects if o.type == "MESH"]:
        ob.hide_viewport = ob.hide_render = True  # the engine draws blobs only; keep the picture theirs
    add_light("POINT", (0.5, -3.0, 3.0), energy=900.0, shadow_soft_size=0.4)
    settings = scene.skeleton_blobs
    settings.lighting, settings.viewport_samples, settings.samples = "SCENE", 1, LIT_VIEWPORT_SAMPLES
    scene.render.resolution_x, scene.render.resolution_y = 48, 32
    scene.render.film_transparent = shading == "SOLID"
    f12 = f12_png(scene, tmp_path)

    w, h = scene.render.resolution_x, scene.render.resolution_y
    ctx = stand_in_viewport(scene, w, h, shading)
    assert overlay.rendered_by_engine(ctx) == (shading == "RENDERED")
    background = engine.film_background(scene) if shading == "RENDERED" else (0.0, 0.0, 0.0, 0.0)
    drawn = None
    deadline = time.time() + 120
    while time.time() < deadline:
        pixels = offscreen(w, h, lambda: overlay.draw_view(ctx, 1.0, background, rendered=shading == "RENDERED"))
        view = LIVE.views[12345]
        view.collect()
        if (view.shown is not None and view.shown_samples == LIT_VIEWPORT_SAMPLES and view.texture is not None
                and view.texture[0] is view.shown and view.shown[1] == 1.0):
            drawn = pixels
            break
        time.sleep(0.05)  # the view settles (SETTLE_SECONDS) before it is refined
        timer.tick()
    assert drawn is not None, "the viewport's picture never reached its samples"
    covered = f12[..., 3] == 1.0
    assert covered.sum() > 200
    assert drawn[covered][:, :3].mean() > 0.05  # lit, not black
    assert np.abs(drawn[covered][:, :3] - f12[covered][:, :3]).max() <= 2.0 / 255 + 1e-6
