"""The scene's lights, shadows, materials and world (docs/math.md 12), without bpy: each light
type against its closed form on a ball seen from above, shadows, the materials' layers, the world
as a furnace, validation and the scene file (Cycles' own pictures: test_blender_lights.py)."""

import json
import math

import numpy as np
import pytest

from skeleton_blobs.backend.blobs import BlobObject
from skeleton_blobs.backend.camera import Camera
from skeleton_blobs.backend.checks import SceneError
from skeleton_blobs.backend.parameters import surface_radius_params
from skeleton_blobs.backend.scene import Light, Scene, World
from skeleton_blobs.backend.sceneio import scene_from_dict, scene_to_dict

from conftest import make_scene

ALBEDO = 0.8
SIZE = 64
SPAN = 2.4  # the orthographic view's width, the unit ball in the middle


def ball_scene(lights=(), world=(0.0, 0.0, 0.0), extra=(), samples=16, **material):
    """A unit ball at the origin seen from +Z (orthographic), lit by the scene."""
    cam = np.eye(4)
    cam[2, 3] = 10.0
    objects = [BlobObject("ball", np.zeros((1, 3)), params=surface_radius_params("single_layer_scaled", 1.0),
                          color=(ALBEDO, ALBEDO, ALBEDO), **{"roughness": 1.0, "specular": 0.0, **material})]
    for name, centre, radius in extra:
        objects.append(BlobObject(name, np.array([centre], float),
                                  params=surface_radius_params("single_layer_scaled", radius)))
    return Scene(camera=Camera(type="ORTHO", matrix_world=cam, ortho_scale=SPAN), objects=objects,
                 lighting="SCENE", lights=list(lights), world=World(color=world),
                 render=make_scene().render.__class__(SIZE, SIZE, samples))


def ball_points():
    """Each pixel centre's point on the ball (its normal), and which pixels lie well inside it."""
    ys, xs = np.mgrid[0:SIZE, 0:SIZE]
    x = (xs + 0.5) / SIZE * SPAN - SPAN / 2
    y = SPAN / 2 - (ys + 0.5) / SIZE * SPAN
    z = np.sqrt(np.clip(1.0 - x * x - y * y, 0.0, 1.0))
    return np.stack([x, y, z], -1), x * x + y * y < 0.85


def at(pos, axis_to=None):
    """A light's matrix at pos, its -Z towards axis_to."""
    m = np.eye(4)
    m[:3, 3] = pos
    if axis_to is not None:
        z = np.asarray(pos, float) - np.asarray(axis_to, float)
        z /= np.linalg.norm(z)
        x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
        x /= np.linalg.norm(x)
        m[:3, 0], m[:3, 1], m[:3, 2] = x, np.cross(z, x), z
    return m


def relative_error(img, ref, mask):
    return float(np.abs(img[mask] - ref[mask]).mean() / ref[mask].mean())


def test_a_point_light_gives_the_inverse_square_law(renderer):
    pos = np.array([0.0, 0.5, 4.0])
    img = renderer.render(ball_scene([Light(type="POINT", matrix_world=at(pos), energy=1000.0, radius=0.0)])).rgba
    p, inside = ball_points()
    to = pos - p
    d2 = (to * to).sum(-1)
    cos = np.clip((p * to).sum(-1) / np.sqrt(d2), 0, None)
    ref = ALBEDO / math.pi * 1000.0 / (4 * math.pi) * cos / d2
    assert relative_error(img[..., 0], ref, inside) < 0.01


def test_a_sun_gives_its_strength_and_a_sphere_light_its_power(renderer):
    sun = Light(type="SUN", matrix_world=at([0.0, 0.0, 5.0], [0.0, 0.0, 0.0]), energy=3.0, angle=0.0)
    img = renderer.render(ball_scene([sun])).rgba
    p, inside = ball_points()
    assert relative_error(img[..., 0], ALBEDO / math.pi * 3.0 * p[..., 2], inside) < 0.01
    # a sphere light (no soft falloff) sends what a point light sends; with the soft falloff a
    # disc facing the point: d^2 / (d^2 + r^2) of it straight below (Cycles, measured)
    d = 4.0
    point, sphere, disc = (renderer.render(ball_scene([Light(type="POINT", matrix_world=at([0, 0, d + 1]), energy=500.0,
                                                             radius=r, soft_falloff=soft)],
                                                      samples=64)).rgba[31:33, 31:33, 0].mean()
                           for r, soft in ((0.0, True), (0.8, False), (0.8, True)))
    assert sphere == pytest.approx(point, rel=0.01)
    assert disc == pytest.approx(point * d * d / (d * d + 0.64), rel=0.01)


def test_a_spot_light_cuts_its_cone_and_softens_its_edge(renderer):
    pos = [0.0, 0.0, 4.0]
    half = math.radians(10.0)
    hard = Light(type="SPOT", matrix_world=at(pos, [0, 0, 0]), energy=1000.0, radius=0.0, spot_size=2 * half,
                 spot_blend=0.0)
    img = renderer.render(ball_scene([hard])).rgba[..., 0]
    p, inside = ball_points()
    to = np.array(pos) - p
    d = np.linalg.norm(to, axis=-1)
    cos_axis = to[..., 2] / d
    point = ALBEDO / math.pi * 1000.0 / (4 * math.pi) * np.clip((p * to).sum(-1) / d, 0, None) / d**2
    inner, outer = inside & (cos_axis > math.cos(half * 0.9)), inside & (cos_axis < math.cos(half * 1.1))
    assert relative_error(img, point, inner) < 0.01 and img[outer].max() == 0.0
    soft = Light(**{**vars(hard), "spot_blend": 0.5})
    img = renderer.render(ball_scene([soft])).rgba[..., 0]
    cos_half = math.cos(half)
    x = np.clip((cos_axis - cos_half) / ((1 - cos_half) * 0.5), 0, 1)
    ref = point * x * x * (3 - 2 * x)
    band = inside & (x > 0.1) & (x < 0.9)
    assert band.sum() > 20 and relative_error(img, ref, band) < 0.05


def test_an_area_light_is_one_sided_and_normalized_by_its_area(renderer):
    pos = [0.0, 0.0, 6.0]
    lights = {shape: Light(type="AREA", matrix_world=at(pos, [0, 0, 0]), energy=800.0, shape=shape, size=0.4,
                           size_y=0.2) for shape in ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")}
    p, inside = ball_points()
    to = np.array(pos) - p
    d = np.linalg.norm(to, axis=-1)
    ref = ALBEDO / math.pi * 800.0 / math.pi * np.clip((p * to).sum(-1) / d, 0, None) * (to[..., 2] / d) / d**2
    for shape, light in lights.items():  # small, far: its power over pi along its normal, whatever its shape
        img = renderer.render(ball_scene([light])).rgba[..., 0]
        assert relative_error(img, ref, inside) < 0.01, shape
    unnormalized = Light(**{**vars(lights["RECTANGLE"]), "normalize": False})
    img = renderer.render(ball_scene([unnormalized])).rgba[..., 0]
    assert relative_error(img, ref * 0.4 * 0.2, inside) < 0.01  # per square metre
    away = Light(**{**vars(lights["SQUARE"]), "matrix_world": at(pos, [0, 0, 20])})  # facing away: nothing
    assert renderer.render(ball_scene([away])).rgba[..., :3].max() == 0.0


def test_blobs_shadow_each_other_and_the_switch_turns_it_off(renderer):
    """A small ball between a point light and the big one (out of the camera's view): no light
    where the line to the light crosses it, all of it with Cast Shadow off; a soft light's
    penumbra lies between."""
    light = np.array([-5.0, 0.0, 2.5])
    centre, radius = np.array([-2.33, 0.0, 1.165]), 0.3
    extra = [("small", tuple(centre), radius)]
    kinds = {"hard": (0.0, True), "soft": (0.5, True), "off": (0.0, False)}
    imgs = {k: renderer.render(ball_scene([Light(type="POINT", matrix_world=at(light), energy=1000.0, radius=r,
                                                 cast_shadow=cast)], extra=extra, samples=32)).rgba[..., 0]
            for k, (r, cast) in kinds.items()}
    p, inside = ball_points()
    # how far the segment from each point to the light passes from the small ball's centre
    seg = light - p
    t = np.clip(((centre - p) * seg).sum(-1) / (seg * seg).sum(-1), 0, 1)
    miss = np.linalg.norm(p + seg * t[..., None] - centre, axis=-1)
    facing = inside & ((p * seg).sum(-1) > 0.3 * np.linalg.norm(seg, axis=-1))
    umbra, lit = facing & (miss < 0.8 * radius), facing & (miss > 1.2 * radius)
    assert umbra.sum() > 30
    assert imgs["hard"][umbra].max() == 0.0 and imgs["off"][umbra].min() > 0.1
    assert np.allclose(imgs["hard"][lit], imgs["off"][lit])
    edge = facing & (np.abs(miss - radius) < 0.1 * radius)
    assert 0.0 < imgs["soft"][umbra].mean() < imgs["off"][umbra].mean()  # the penumbra reaches in
    assert (imgs["soft"][edge] > 0).all()


def test_the_world_lights_as_a_furnace_and_materials_keep_their_energy(renderer):
    """A uniform world of radiance 1: a white diffuse ball returns 1 everywhere; a white metal
    about 1 too (multiple scattering included); a dielectric layer takes from the diffuse layer
    what it reflects."""
    white = dict(roughness=1.0, specular=0.0)
    scene = ball_scene([], world=(1.0, 1.0, 1.0), samples=4, **white)
    scene.objects[0].color = (1.0, 1.0, 1.0)
    img = renderer.render(scene).rgba
    _, inside = ball_points()
    assert np.allclose(img[inside, :3], 1.0, atol=1e-5)
    for rough in (0.2, 0.6, 1.0):
        scene.objects[0].roughness, scene.objects[0].metallic = rough, 1.0
        metal = renderer.render(scene).rgba[inside, 0]
        assert np.median(metal) == pytest.approx(1.0, abs=0.03), rough
    scene.objects[0].metallic, scene.objects[0].specular, scene.objects[0].roughness = 0.0, 0.5, 0.5
    coated = renderer.render(scene).rgba[inside, 0]
    assert np.median(coated) == pytest.approx(1.0, abs=0.03)


def test_the_world_is_shadowed_by_the_blobs_unless_occlusion_is_off(renderer):
    extra = [("lid", (0.0, 0.0, 1.6), 0.5)]
    scene = ball_scene([], world=(1.0, 1.0, 1.0), extra=extra, samples=32)
    res = renderer.render(scene)
    p, inside = ball_points()
    top = inside & (res.object_id == 1) & (np.hypot(p[..., 0], p[..., 1]) > 0.6)
    shaded = res.rgba[top, 0]
    scene.world.occlusion = False
    free = renderer.render(scene).rgba[top, 0]
    assert np.allclose(free, ALBEDO, atol=1e-5) and shaded.mean() < 0.99 * ALBEDO and shaded.min() < 0.9 * ALBEDO


def test_studio_lighting_ignores_the_lights_and_keeps_its_picture(renderer):
    studio = ball_scene([Light(energy=1e5)])
    studio.lighting = "STUDIO"
    plain = ball_scene()
    plain.lighting = "STUDIO"
    assert np.array_equal(renderer.render(studio).rgba, renderer.render(plain).rgba)


@pytest.mark.parametrize("change, needle", [
    (lambda li: setattr(li, "type", "LASER"), "lights[0].type"),
    (lambda li: setattr(li, "energy", -1.0), "lights[0].energy"),
    (lambda li: li.matrix_world.__setitem__((0, 3), float("nan")), "lights[0].matrix_world"),
    (lambda li: setattr(li, "spot_size", 0.0), "lights[0].spot_size"),
    (lambda li: setattr(li, "color", (1.0, -1.0, 0.0)), "lights[0].color"),
    (lambda li: setattr(li, "shape", "STAR"), "lights[0].shape"),
])
def test_bad_lights_are_named(change, needle):
    light = Light()
    change(light)
    with pytest.raises(SceneError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        ball_scene([light]).validate()


def test_bad_materials_and_worlds_are_named():
    for key, value in (("roughness", 1.5), ("metallic", float("nan")), ("ior", 0.5), ("specular", -1.0)):
        scene = ball_scene()
        setattr(scene.objects[0], key, value)
        with pytest.raises(SceneError, match=rf"objects\[0\].*{key}"):
            scene.validate()
    scene = ball_scene(world=(0.1, float("inf"), 0.0))
    with pytest.raises(SceneError, match="world.color"):
        scene.validate()
    scene = ball_scene()
    scene.lighting = "CANDLES"
    with pytest.raises(SceneError, match="lighting"):
        scene.validate()


def test_scene_files_carry_lights_world_and_materials(renderer, tmp_path):
    light = Light(name="key", type="AREA", matrix_world=at([1.0, -2.0, 5.0], [0, 0, 0]), energy=300.0, shape="ELLIPSE",
                  size=1.0, size_y=0.5, cast_shadow=False)
    scene = ball_scene([light, Light(type="SUN", energy=2.0)], world=(0.1, 0.2, 0.3), roughness=0.3, metallic=0.5)
    data = json.loads(json.dumps(scene_to_dict(scene)))
    assert data["version"] == 3 and data["lighting"] == "SCENE" and len(data["lights"]) == 2
    assert data["objects"][0]["roughness"] == 0.3 and data["world"]["color"] == [0.1, 0.2, 0.3]
    again = scene_from_dict(data)
    assert again.lights[0].shape == "ELLIPSE" and not again.lights[0].cast_shadow
    assert np.array_equal(renderer.render(again).rgba, renderer.render(scene).rgba)
    v2 = {k: v for k, v in data.items() if k not in ("lighting", "lights", "world")}
    v2["version"] = 2
    v2["objects"] = [{k: v for k, v in o.items() if k not in ("roughness", "metallic", "ior", "specular")}
                     for o in data["objects"]]
    assert not scene_from_dict(v2).lit  # the studio look, as version 2 rendered it
    with pytest.raises(SceneError, match="unknown key 'lights'"):
        scene_from_dict({**v2, "lights": data["lights"]})


def test_more_samples_of_a_picture_average_into_the_whole_picture(renderer):
    """render(first_sample=k) renders samples k.. of the same picture: batches averaged by their
    sample counts make the picture of all of them (the viewport's progressive refinement)."""
    light = Light(type="AREA", matrix_world=at([2.0, 1.0, 5.0], [0, 0, 0]), energy=500.0, size=2.0)
    scene = ball_scene([light], world=(0.2, 0.2, 0.2), extra=[("lid", (0.6, 0.0, 1.7), 0.5)], samples=8)
    whole = renderer.render(scene).rgba
    parts = [(renderer.render(scene, samples=n, first_sample=k).rgba, n) for k, n in ((0, 2), (2, 2), (4, 4))]
    mean = sum(p * n for p, n in parts) / 8.0
    assert np.abs(mean - whole).max() < 1e-5
    assert np.abs(parts[0][0] - whole).max() > 1e-3  # (the batches differ: soft shadows, occlusion)


def test_a_lights_diffuse_and_glossy_visibility_pick_the_layers_it_lights(renderer):
    sun = Light(type="SUN", matrix_world=at([0.0, 0.0, 5.0], [0, 0, 0]), energy=3.0, angle=0.0)
    shiny = dict(roughness=0.3, specular=0.5)
    both = renderer.render(ball_scene([sun], **shiny)).rgba
    diffuse = renderer.render(ball_scene([Light(**{**vars(sun), "specular": False})], **shiny)).rgba
    glossy = renderer.render(ball_scene([Light(**{**vars(sun), "diffuse": False})], **shiny)).rgba
    _, inside = ball_points()
    assert np.allclose(diffuse[inside] + glossy[inside] - [0, 0, 0, 1], both[inside], atol=1e-5)
    assert glossy[inside, 0].max() > 0.5 and np.median(glossy[inside, 0]) < 0.05  # a highlight only


def test_ray_visibility_hides_a_blob_from_the_camera_or_from_shadows(renderer):
    """Blender's ray visibility: a blob with visible_shadow off casts no shadow (as the light's
    Cast Shadow off would); with visible_camera off it still shadows."""
    light = np.array([-5.0, 0.0, 2.5])
    centre, radius = (-2.33, 0.0, 1.165), 0.3
    lights = [Light(type="POINT", matrix_world=at(light), energy=1000.0)]

    def render(**visibility):
        scene = ball_scene(lights, extra=[("small", centre, radius)], samples=8)
        for key, value in visibility.items():
            setattr(scene.objects[1], key, value)
        return renderer.render(scene)

    plain, no_shadow, no_camera = render(), render(visible_shadow=False), render(visible_camera=False)
    cast_off = renderer.render(ball_scene([Light(type="POINT", matrix_world=at(light), energy=1000.0,
                                                 cast_shadow=False)], extra=[("small", centre, radius)], samples=8))
    assert np.array_equal(no_shadow.rgba, cast_off.rgba)
    assert not np.array_equal(plain.rgba, no_shadow.rgba)
    # the small ball is out of the camera's view: hidden from the camera, it still shadows the big one
    assert np.array_equal(no_camera.rgba, plain.rgba)


def test_a_blob_hidden_from_the_camera_still_deforms_its_neighbour(renderer):
    """Hidden from camera rays, a blob is not drawn, its neighbour keeps the contact it gives
    (the same pixels where both drew it), and scene files carry the setting."""
    from skeleton_blobs.backend.sceneio import scene_from_dict, scene_to_dict

    blobs = [([-0.5, 0.0, 0.0], 0.8), ([0.5, 0.0, 0.0], 0.8)]
    both = renderer.render(make_scene(blobs=blobs, width=64, height=48, samples=1))
    hidden_scene = make_scene(blobs=[blobs[0], (*blobs[1], {"visible_camera": False})], width=64, height=48,
                              samples=1)
    hidden = renderer.render(hidden_scene)
    alone = renderer.render(make_scene(blobs=blobs[:1], width=64, height=48, samples=1))
    assert not (hidden.object_id == 2).any()
    first = both.object_id == 1
    assert np.array_equal(hidden.depth[first], both.depth[first])  # A, deformed by B, as before
    assert not np.array_equal(hidden.object_id == 1, alone.object_id == 1)  # not A alone: its bulge
    again = scene_from_dict(scene_to_dict(hidden_scene.validate()))
    assert again.hidden.tolist() == [0, 1]
    assert np.array_equal(renderer.render(again).object_id, hidden.object_id)
