"""The Warp kernels against the float64 reference, contact placement, outputs and cameras."""

import math

import numpy as np
import pytest

from skeleton_blobs.backend import fields as F
from skeleton_blobs.backend.camera import Camera, camera_matrices, look_at
from skeleton_blobs.backend.prepare import prepare

from conftest import make_scene, ortho_camera, persp_camera
from helpers import random_blobs

MODELS = ["dual_layer", "single_layer", "single_layer_scaled"]


@pytest.mark.parametrize("model", MODELS)
def test_kernel_field_matches_reference(renderer, model):
    scene = make_scene(model, random_blobs(3, n=10))
    ref = F.ReferenceScene(scene)
    pts = np.random.default_rng(1).uniform(-2.8, 2.8, (4000, 3))
    g_ref, own_ref = ref.evaluate(pts)
    g, own = renderer.evaluate(scene, pts)
    near = g > -1e29  # inside some object's bound: the kernel evaluated it
    # everything the reference calls inside is inside a bound
    assert np.all(near[g_ref > 1e-5])
    # where either says inside, the values agree (outside, the kernel only bounds G below 0)
    pos = (g > 0) | (g_ref > 0)
    assert pos.sum() > 100
    assert np.allclose(g[pos], g_ref[pos], rtol=2e-4, atol=2e-4)
    clear = np.abs(g_ref) > 1e-3
    assert np.array_equal(g[clear] > 0, g_ref[clear] > 0)
    inside = g_ref > 1e-3
    assert np.mean(own[inside] == own_ref[inside]) > 0.999
    # per-object deformed field g_i too
    for i in (0, 4):
        gi = renderer.object_field(scene, i, pts)
        assert np.allclose(gi, ref.g(i, pts), rtol=2e-4, atol=2e-4)


@pytest.mark.parametrize("model", MODELS)
def test_bounds_contain_every_object(model):
    """Points just outside rho_i+ are outside i, with the deformation included (docs/math.md 6.2)."""
    scene = make_scene(model, random_blobs(5, n=12))
    fr = prepare(scene.validate())
    ref = F.ReferenceScene(scene)
    r = np.random.default_rng(2)
    for i in range(len(scene.objects)):
        segs = ref.segs[i]
        pts = r.uniform(-4, 4, (6000, 3))
        dist = F.skeleton_distance(pts, *segs)
        outside = pts[dist > fr.obj_bound[i] * 1.0001]
        assert np.all(ref.g(i, outside) <= ref.iso() + 1e-9)


@pytest.mark.parametrize("model", ["dual_layer", "single_layer", "single_layer_scaled"])
def test_equal_blobs_meet_on_the_midplane(renderer, model):
    scene = make_scene(model, [([-0.8, 0, 0], 1.0), ([0.8, 0, 0], 1.0)], width=96, height=64,
                       camera=ortho_camera(scale=6.0))
    res = renderer.render(scene)
    ids = res.object_id
    rows = np.nonzero((ids == 1).any(1) & (ids == 2).any(1))[0]
    assert len(rows) > 10
    for y in rows:
        # columns 0..47 are x < 0, 48..95 x > 0: the boundary is exactly the middle
        assert np.all(ids[y, :48][ids[y, :48] > 0] == 1)
        assert np.all(ids[y, 48:][ids[y, 48:] > 0] == 2)
    # on the axis the two surfaces coincide at x = 0: G = 0 there, inside on both sides
    g, own = renderer.evaluate(scene, [[-1e-3, 0, 0], [1e-3, 0, 0], [0, 0, 0.19]])
    assert own[0] == 0 and own[1] == 1 and g[0] > 0 and g[1] > 0


def contact_on_axis(renderer, scene, lo, hi):
    xs = np.linspace(lo, hi, 4001)
    _, own = renderer.evaluate(scene, np.c_[xs, np.zeros_like(xs), np.zeros_like(xs)])
    switch = np.nonzero(np.diff(own) != 0)[0]
    return xs[switch]


def test_unequal_single_layer_contact_at_F(renderer):
    scene = make_scene("single_layer", [([0, 0, 0], 1.0), ([1.2, 0, 0], 0.5)])
    x = contact_on_axis(renderer, scene, 0.2, 1.0)
    assert len(x) == 1
    assert x[0] == pytest.approx(1.2 * 1.0 / 1.5, abs=1e-3)  # X = F


def test_unequal_dual_layer_contact_where_spec_puts_it(renderer):
    a = {"params": {"rigid_radius": 1.0, "stiffness": 2.0, "influence_radius": 2.0}}
    b = {"params": {"rigid_radius": 1.0, "stiffness": 0.5, "influence_radius": 2.0}}
    scene = make_scene("dual_layer", [([0, 0, 0], 1.0, a), ([1.5, 0, 0], 1.0, b)])
    x = contact_on_axis(renderer, scene, 0.4, 1.2)
    delta_i = 0.5 * 0.5 / 2.5
    assert x[0] == pytest.approx(1.0 - delta_i, abs=1e-3)  # |X - C_i| = rho_i - delta_i


@pytest.mark.parametrize("model", MODELS)
def test_no_deformation_without_collision(renderer, model):
    scene = make_scene(model, [([-1.05, 0, 0], 1.0), ([1.05, 0, 0], 1.0)], width=80, height=48)
    fr = prepare(scene.validate())
    assert len(fr.pairs) == 0 and np.allclose(fr.obj_bound, [1.0, 1.0], rtol=1e-4)
    res = renderer.render(scene)
    # the silhouette is the two undeformed discs of radius 1 (ortho scale 6 over 80 px)
    px = 6.0 / 80
    xs = (np.arange(80) + 0.5) * px - 3.0
    ys = 1.8 - (np.arange(48) + 0.5) * px
    gx, gy = np.meshgrid(xs, ys)
    discs = (np.hypot(gx + 1.05, gy) < 1.0) | (np.hypot(gx - 1.05, gy) < 1.0)
    assert np.mean(discs == (res.object_id > 0)) > 0.995


def surface_radius(scene, i, direction, r_max=3.0):
    """Distance from object i's centre to its deformed surface along `direction` (reference)."""
    ref = F.ReferenceScene(scene)
    c = np.asarray(scene.objects[i].points[0])
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    lo, hi = 0.0, r_max
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if ref.g(i, (c + d * mid)[None])[0] > ref.iso():
            lo = mid
        else:
            hi = mid
    return lo


def test_scaled_bulge_starts_from_zero_and_grows():
    bulges = []
    for gap in (2.0, 1.999, 1.98, 1.9, 1.7, 1.5):
        scene = make_scene("single_layer_scaled", [([-gap / 2, 0, 0], 1.0), ([gap / 2, 0, 0], 1.0)])
        # the bulge: beyond radius 1 of the left blob, off the contact, about 55 degrees from the axis
        bulges.append(max(surface_radius(scene, 0, [np.cos(a), np.sin(a), 0]) for a in np.radians([40, 50, 60, 70]))
                      - 1.0)
    assert abs(bulges[0]) < 1e-9  # touching: no deformation
    assert bulges[1] < 2e-3  # barely overlapping: barely bulging
    assert all(b1 > b0 for b0, b1 in zip(bulges[1:], bulges[2:]))
    assert bulges[-1] > 0.02
    # the unscaled single layer bulges already at first contact (the paper's complaint)
    scene = make_scene("single_layer", [([-0.9995, 0, 0], 1.0), ([0.9995, 0, 0], 1.0)])
    assert max(surface_radius(scene, 0, [np.cos(a), np.sin(a), 0]) for a in np.radians([40, 50, 60, 70])) - 1 > 0.02


def test_outputs(renderer):
    scene = make_scene("single_layer_scaled", [([-0.7, 0, 0], 1.0, {"color": (1, 0, 0)}), ([0.7, 0, 0.3], 0.8)],
                       width=64, height=48, samples=4, camera=persp_camera(eye=(0, -8, 0)))
    res = renderer.render(scene)
    bg = res.object_id == 0
    assert bg.any() and (~bg).any()
    assert np.all(res.depth[bg] == 1e10)
    assert np.all(res.normal[bg] == 0)
    n = np.linalg.norm(res.normal[~bg], axis=-1)
    assert np.allclose(n, 1.0, atol=1e-4)
    assert res.rgba.dtype == np.float32 and res.rgba.shape == (48, 64, 4)
    a = res.rgba[..., 3]
    assert a.min() >= 0 and a.max() <= 1
    assert np.all(res.rgba[..., :3] <= a[..., None] * 1.5 + 1e-6)  # premultiplied
    assert ((a > 0) & (a < 1)).sum() > 20  # antialiased edges
    # depth along the view axis: about 8 - 1 at the front of the blobs
    front = res.depth[~bg].min()
    assert 6.7 < front < 7.4
    # normals face the camera (-y)
    assert np.median(res.normal[~bg][:, 1]) < -0.5
    # centre-sample outputs do not depend on the sample count
    one = renderer.render(scene, samples=1)
    assert np.array_equal(one.object_id, res.object_id)
    assert np.allclose(one.depth, res.depth) and np.allclose(one.normal, res.normal)


def test_rows_are_top_down_and_columns_left_right(renderer):
    scene = make_scene("single_layer", [([-2, 0, 1.5], 0.6), ([2, 0, -1.5], 0.6)], width=60, height=60,
                       camera=ortho_camera(scale=6.0))
    ids = renderer.render(scene).object_id
    ys, xs = np.nonzero(ids == 1)
    assert ys.mean() < 30 and xs.mean() < 30  # upper left
    ys, xs = np.nonzero(ids == 2)
    assert ys.mean() > 30 and xs.mean() > 30


def test_ray_starting_inside_hits_at_clip_start(renderer):
    cam = Camera(type="PERSP", matrix_world=np.eye(4), clip_start=0.1, clip_end=10.0)
    scene = make_scene("single_layer", [([0, 0, 0], 2.0)], camera=cam, width=8, height=8)
    res = renderer.render(scene)
    assert np.all(res.object_id == 1)
    assert np.allclose(res.depth, 0.1, atol=1e-6)


def test_matrix_camera_equals_the_blender_camera(renderer):
    blobs = random_blobs(21, n=6, box=1.2)
    for cam in (persp_camera(eye=(3, -8, 2)), ortho_camera(eye=(3, -8, 2), scale=6)):
        scene = make_scene("single_layer_scaled", blobs, camera=cam, width=40, height=30)
        a = renderer.render(scene)
        m = camera_matrices(scene.camera, 40, 30)
        scene.camera = Camera(type="MATRIX", view_matrix=m.view, projection_matrix=m.projection,
                              clip_start=cam.clip_start, clip_end=cam.clip_end)
        b = renderer.render(scene)
        assert np.array_equal(a.object_id, b.object_id)
        assert np.allclose(a.depth, b.depth, rtol=1e-5)


@pytest.mark.parametrize("fit,w,h", [("AUTO", 80, 40), ("AUTO", 40, 80), ("HORIZONTAL", 40, 80), ("VERTICAL", 80, 40)])
def test_camera_rays_go_through_projected_pixels(fit, w, h):
    cam = Camera(type="PERSP", matrix_world=persp_camera(eye=(1, -6, 2)).matrix_world, lens=35, sensor_fit=fit,
                 shift_x=0.1, shift_y=-0.05)
    cam.validate()
    m = camera_matrices(cam, w, h)
    o, d, t0, t1 = m.pixel_rays(w, h)
    pts = o + d * 5.0
    px = m.world_to_pixel(pts.reshape(-1, 3), w, h)
    gx, gy = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    assert np.allclose(px, np.c_[gx.ravel(), gy.ravel()], atol=1e-6)
    # view depth of the ray parameter range is clip_start..clip_end
    assert np.allclose(m.view_depth((o + d * t0[..., None]).reshape(-1, 3)), cam.clip_start)
    assert np.allclose(m.view_depth((o + d * t1[..., None]).reshape(-1, 3)), cam.clip_end)


def test_empty_scene_renders_background(renderer):
    scene = make_scene("single_layer_scaled", [], width=16, height=8)
    res = renderer.render(scene)
    assert np.all(res.object_id == 0) and np.all(res.rgba == 0) and np.all(res.depth == 1e10)


def test_nan_point_names_the_object():
    from skeleton_blobs.backend.checks import SceneError

    with pytest.raises(SceneError, match=r"objects\[1\] \(b1\)\.points: contains NaN"):
        make_scene("single_layer", [([0, 0, 0], 1.0), ([[0, 0, 0], [np.nan, 1, 0]], 0.5)])


def test_concurrent_renders_on_one_renderer_do_not_mix(renderer):
    from concurrent.futures import ThreadPoolExecutor

    a = make_scene("single_layer", [([-1.5, 0, 0], 0.8)], width=48, height=32)
    b = make_scene("single_layer", [([1.5, 0, 0.5], 0.6), ([0, 0, -1], 0.5)], width=48, height=32)
    want_a, want_b = renderer.render(a).object_id, renderer.render(b).object_id
    with ThreadPoolExecutor(4) as pool:
        futures = [pool.submit(renderer.render, s) for s in (a, b) * 6]
    for k, f in enumerate(futures):
        assert np.array_equal(f.result().object_id, want_a if k % 2 == 0 else want_b)


@pytest.mark.parametrize("model", MODELS)
def test_analytic_gradient_matches_reference_differences(renderer, model):
    """The normal is the gradient of the owner's g_i: the kernel's analytic one against float64
    central differences of the reference, at points near the surfaces (deformed regions included)."""
    scene = make_scene(model, random_blobs(8, n=10, box=1.6))
    ref = F.ReferenceScene(scene)
    r = np.random.default_rng(4)
    pts = r.uniform(-2.5, 2.5, (6000, 3))
    g, owner = ref.evaluate(pts)
    near = (np.abs(g) < 0.3) & (owner >= 0)
    pts, owner = pts[near][:400], owner[near][:400]
    assert len(pts) > 150
    h = 1e-5
    for i in np.unique(owner):
        p = pts[owner == i]
        fd = np.stack([(ref.g(i, p + h * e) - ref.g(i, p - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
        an = renderer.object_gradient(scene, int(i), p)
        ok = np.linalg.norm(fd, axis=1) > 1e-3
        # away from the C1 joins finite differences are exact to ~1e-6; allow float32 in the kernel
        err = np.linalg.norm(an[ok] - fd[ok], axis=1) / np.linalg.norm(fd[ok], axis=1)
        assert np.median(err) < 1e-4 and np.mean(err < 1e-2) > 0.98, (i, np.median(err), np.max(err))


def test_camera_only_changes_reuse_the_prepared_frame():
    from skeleton_blobs.backend.renderer import Renderer

    r = Renderer("cpu", notice=lambda m: None)
    blobs = random_blobs(41, n=8, box=1.5)
    scene = make_scene("single_layer_scaled", blobs, camera=persp_camera(eye=(3, -8, 2)), width=40, height=30)
    r.render(scene)
    scene.camera = ortho_camera(eye=(-4, -8, 3), scale=7)  # the view moves: nothing to prepare again
    cached = r.render(scene, width=48, height=32)
    assert r.prepared_frames == 1
    fresh = Renderer("cpu", notice=lambda m: None).render(scene, width=48, height=32)
    assert np.array_equal(cached.object_id, fresh.object_id) and np.array_equal(cached.rgba, fresh.rgba)
    # any change to the skeletons, their parameters, colours or the model prepares again
    scene.objects[0].points = scene.objects[0].points + 0.01
    r.render(scene)
    scene.objects[1].color = (0.1, 0.9, 0.1)
    r.render(scene)
    scene.deformation.h = 0.8
    moved = r.render(scene)
    assert r.prepared_frames == 4
    fresh = Renderer("cpu", notice=lambda m: None).render(scene)
    assert np.array_equal(moved.object_id, fresh.object_id) and np.array_equal(moved.rgba, fresh.rgba)


def test_absurdly_fine_step_is_refused_with_a_clear_message():
    """A step that would take more than 1e5 samples across a blob would never finish a frame."""
    from skeleton_blobs.backend.checks import SceneError

    with pytest.raises(SceneError, match=r"the default step .* set by objects\[1\] \(b1\) of radius 1e-06 .*"
                                         r"enlarge or hide objects\[1\] \(b1\)"):
        make_scene(blobs=[([0, 0, 0], 1.0), ([3, 0, 0], 1e-6)])
    scene = make_scene(blobs=[([0, 0, 0], 1.0)])
    scene.render.step = 1e-9
    with pytest.raises(SceneError, match=r"render.step = 1e-09 takes 2e\+09 steps across objects\[0\] \(b0\)"):
        scene.validate()
    scene.render.step = 1e-4  # 2e4 steps across: slow, but allowed
    assert scene.validate().num_objects == 1


def test_read_back_into_caller_buffers(renderer):
    """render(into=) gives the same picture as the owning read-back, as views of the caller's
    buffers (no copy of its own); buffers of another size are refused."""
    scene = make_scene(blobs=random_blobs(5, n=6), width=40, height=24)
    own = renderer.render(scene)
    host = renderer.host_buffers(40, 24)
    lent = renderer.render(scene, into=host)
    for a, b in ((own.rgba, lent.rgba), (own.depth, lent.depth), (own.normal, lent.normal),
                 (own.object_id, lent.object_id)):
        assert np.array_equal(a, b) and a.dtype == b.dtype and a.shape == b.shape
    assert host.holds(lent.rgba) and host.holds(lent.object_id) and not host.holds(own.rgba)
    assert renderer.host_buffers(40, 24, reuse=host) is host  # reused while they fit
    assert renderer.host_buffers(40, 24, rgba_only=True, reuse=host) is host
    assert renderer.host_buffers(20, 12, reuse=host) is not host
    colour = renderer.host_buffers(40, 24, rgba_only=True)
    only = renderer.render(scene, rgba_only=True, bottom_up=True, into=colour)
    assert np.array_equal(only.rgba, own.rgba[::-1]) and only.depth is None
    with pytest.raises(ValueError, match="colour only"):
        renderer.render(scene, into=colour)  # colour-only buffers cannot take all four outputs
    with pytest.raises(ValueError, match="buffers for 40x24 on cpu cannot take 20x12"):
        renderer.render(scene, width=20, height=12, into=host)


@pytest.mark.parametrize("window", [(0, 0, 37, 29), (5, 7, 11, 13), (36, 28, 1, 1), (0, 10, 37, 3)])
def test_a_window_renders_the_same_pixels_as_the_whole_image(renderer, window):
    """A border render: the window's pixels are the whole image's, bit for bit, in every output,
    also in Blender's row order."""
    scene = make_scene("single_layer_scaled", random_blobs(4, n=8), camera=persp_camera(eye=(3, -9, 2)),
                       width=37, height=29, samples=3)
    full = renderer.render(scene)
    part = renderer.render(scene, window=window)
    x0, y0, w, h = window
    for out in ("rgba", "depth", "normal", "object_id"):
        assert np.array_equal(getattr(part, out), getattr(full, out)[y0:y0 + h, x0:x0 + w]), out
    up = renderer.render(scene, window=window, bottom_up=True)
    assert np.array_equal(up.rgba, full.rgba[y0:y0 + h, x0:x0 + w][::-1])


def test_a_window_outside_the_image_is_refused(renderer):
    from skeleton_blobs.backend.checks import SceneError

    scene = make_scene(blobs=[([0, 0, 0], 1.0)], width=20, height=10)
    with pytest.raises(SceneError, match=r"window: \(15, 0, 10, 5\) is not inside the 20x10 image"):
        renderer.render(scene, window=(15, 0, 10, 5))


def test_holdout_and_background(renderer):
    """A holdout hides what is behind it and leaves alpha 0; an opaque background fills the rest."""
    blobs = [([0, 0, 0], 1.0, {"color": (0.8, 0.2, 0.1)}), ([0, -2.5, 0], 0.6, {"holdout": True})]
    scene = make_scene("single_layer_scaled", blobs, width=48, height=48, samples=1)  # edges: no mixed pixels
    plain = renderer.render(scene)
    ids = plain.object_id
    front = ids == 2  # the holdout, in front of the big blob
    assert front.sum() > 50 and (ids == 1).sum() > front.sum()
    assert np.all(plain.rgba[front] == 0) and np.all(plain.depth[front] < 10)
    assert np.all(plain.rgba[ids == 1][:, 3] > 0)
    world = (0.05, 0.1, 0.2, 1.0)
    opaque = renderer.render(scene, background=world)
    miss = ids == 0
    assert np.allclose(opaque.rgba[miss], world) and np.all(opaque.rgba[front] == 0)
    assert np.array_equal(opaque.rgba[ids == 1], plain.rgba[ids == 1])


def test_combined_is_scene_linear_hdr_without_a_clamp(renderer):
    bright = make_scene(blobs=[([0, 0, 0], 1.0, {"color": (4.0, 2.0, 1.0)})], width=32, height=32)
    rgba = renderer.render(bright).rgba
    assert rgba[..., 0].max() > 3.0 and rgba[..., 1].max() > 1.5  # a colour above 1 stays above 1


def _symmetric_pair(model, rng, camera, width, samples):
    r = rng.uniform(0.6, 1.2)
    half = r * rng.uniform(0.35, 0.9)  # the overlap: from deep to light
    blobs = [([-half, 0, 0], r), ([half, 0, 0], r)]
    scene = make_scene(model, blobs, camera=camera, width=width, height=width - 16, samples=samples)
    return scene, math.sqrt(r * r - half * half)  # and the radius of the contact disk, in the plane x = 0


def _rows_through_the_contact(scene, disk, width):
    """The rows whose centre-column ray crosses the contact disk (centre 0, radius `disk`, in the
    plane x = 0, which holds every centre-column ray of these cameras)."""
    m = camera_matrices(scene.camera, width, scene.render.height)
    o, d, _, _ = m.pixel_rays(width, scene.render.height)
    o, d = o[:, width // 2], d[:, width // 2]
    closest = o - d * np.einsum("ij,ij->i", o, d)[:, None]
    return np.nonzero(np.linalg.norm(closest, axis=-1) < disk * 0.98)[0]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("kind", ["persp", "ortho"])
def test_no_see_through_seam_between_a_symmetric_pair(renderer, model, kind):
    """The contact surface of two equal blobs lies on the image's centre column at odd widths:
    rays along it used to see G = 0 all the way and hit nothing (docs/math.md section 5)."""
    from skeleton_blobs.backend.bench import agreement, naive_render

    rng = np.random.default_rng(hash((model, kind)) % 2**32)
    for width in (65, 97):
        if kind == "persp":
            cam = Camera(type="PERSP", matrix_world=look_at((0, -6, 2.5), (0, 0, 0), (0, 0, 1)), lens=50.0,
                         clip_start=0.1, clip_end=50.0)
        else:
            cam = Camera(type="ORTHO", matrix_world=look_at((0, -6, 2.5), (0, 0, 0), (0, 0, 1)), ortho_scale=5.0,
                         clip_start=0.1, clip_end=50.0)
        scene, disk = _symmetric_pair(model, rng, cam, width, 1)
        res = renderer.render(scene)
        mid = width // 2
        ids = res.object_id
        rows = _rows_through_the_contact(scene, disk, width)
        assert len(rows) > 5 and np.all(ids[rows, mid - 1] > 0) and np.all(ids[rows, mid + 1] > 0)
        assert np.all(ids[rows, mid] > 0), f"{width}: {np.sum(ids[rows, mid] == 0)} background pixels on the seam"
        assert np.all(res.depth[rows, mid] < 1e9)
        assert np.all(np.linalg.norm(res.normal[rows, mid], axis=-1) > 0.5)
        # no dark line in colour at 4 samples
        four, disk4 = _symmetric_pair(model, np.random.default_rng(7), cam, width, 4)
        lit = renderer.render(four).rgba
        rows4 = _rows_through_the_contact(four, disk4, width)
        lum = lit[..., :3].mean(axis=-1)
        sides = np.minimum(lum[rows4, mid - 2], lum[rows4, mid + 2])
        assert np.all(lum[rows4, mid] >= 0.5 * sides - 1e-6), "a dark line on the seam"
        # and the naive reference draws the same picture (it takes the same rule)
        iou, owner, depth = agreement(res, naive_render(renderer, scene))
        assert (iou, owner, depth) == (1.0, 1.0, 0.0)
