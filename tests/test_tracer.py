"""The tracer's shortcuts and launch layout draw the paper's picture: the fast path against the
naive marcher, points per evaluation, tile dilation, the grid's cell runs and far blobs."""

import numpy as np
import pytest

from skeleton_blobs.backend import fields as F
from skeleton_blobs.backend.camera import Camera, look_at

from conftest import make_scene, ortho_camera, persp_camera
from helpers import cluster_blobs, random_blobs

MODELS = ["dual_layer", "single_layer", "single_layer_scaled"]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("seed", [11, 12])
def test_fast_path_draws_the_naive_picture(renderer, model, seed):
    from skeleton_blobs.backend.bench import agreement, naive_render

    blobs = random_blobs(seed, n=9, box=1.6)
    cam = persp_camera(eye=(4, -9, 3), lens=45) if seed % 2 else ortho_camera(eye=(-3, -9, 4), scale=7.0)
    scene = make_scene(model, blobs, camera=cam, width=56, height=48)
    fast = renderer.render(scene)
    naive = naive_render(renderer, scene)
    iou, owner, depth = agreement(fast, naive)
    assert iou >= 0.999 and owner >= 0.999 and depth <= 1e-4, (iou, owner, depth)


@pytest.mark.parametrize("model", MODELS)
def test_points_per_evaluation_do_not_change_the_picture(model):
    """Marching one to three lattice points per evaluation, with one or two bisection steps, gives
    the same bits: the same points, the same decisions (kernels.trace)."""
    from skeleton_blobs.backend.bench import generate_scene
    from skeleton_blobs.backend.renderer import Renderer

    r = Renderer("cpu")
    scene = generate_scene(14, 4, 64, 48, seed=5, model=model)  # colliding blobs filling the frame
    scene.render.samples = 2
    pictures = []
    for march, split in [(1, 0), (2, 0), (3, 0), (1, 1), (2, 1), (3, 1)]:
        r.tuning.march_points, r.tuning.bisect_split = march, split
        res = r.render(scene)
        pictures.append((res.depth, res.object_id, res.rgba, res.normal))
    assert (pictures[0][1] > 0).sum() > 150  # enough hits to mean something
    for other in pictures[1:]:
        for a, b in zip(pictures[0], other):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("lit,marching", [(False, "PAPER"), (True, "PAPER"), (False, "EXACT"),
                                         pytest.param(True, "EXACT", marks=pytest.mark.slow)])
def test_plain_and_full_frame_kernels_draw_the_same_picture(lit, marching, monkeypatch):
    """A frame without meshes or material programs takes the plain frame kernel (kernels.frame:
    no meshes' or programs' code, one opaque surface a ray, one marcher); the full kernel, which
    marches as the scene says, draws it to the bit, studio and lit, lens and all, paper and exact."""
    from skeleton_blobs.backend.bench import generate_scene, with_depth_of_field, with_two_lights
    from skeleton_blobs.backend.renderer import Renderer

    r = Renderer("cpu")
    scene = generate_scene(14, 4, 64, 48, seed=5)
    scene.render.samples = 2
    scene.render.marching = marching
    if lit:
        scene = with_two_lights(scene)
    pictures, asked = [], []
    kernel_for = r.frame_kernel_for
    for full in (False, True):
        def take(lit=False, full=False, exact=False, _full=full):
            asked.append(full)
            return kernel_for(lit=lit, full=_full, exact=exact)

        monkeypatch.setattr(r, "frame_kernel_for", take)
        for s in (scene, with_depth_of_field(scene)):
            res = r.render(s)
            pictures.append((res.depth, res.object_id, res.rgba, res.normal))
    assert asked and not any(asked)  # what the renderer asks for such a frame: the plain kernel
    assert (pictures[0][1] > 0).sum() > 150
    for a, b in zip(pictures[:2], pictures[2:]):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("size", [(96, 64), (157, 117)])
def test_tile_dilation_does_not_change_the_picture(size):
    """Dilated tiles (Renderer.tile_dilation) move pixels between threads, not what a pixel
    computes: the same bits for every dilation, in row bands on the CPU and in Blender's row
    order, also where the blocks pass the image's edges."""
    from skeleton_blobs.backend.bench import generate_scene
    from skeleton_blobs.backend.renderer import Renderer

    w, h = size
    r = Renderer("cpu")
    scene = generate_scene(40, 8, w, h, seed=7)
    assert r.tuning.tile_dilation is None and r.dilation(w, h) == (1, 1)  # the default: plain tiles
    pictures = {}
    for dilation in [(1, 1), (2, 1), (1, 3), (4, 2), (16, 4), (64, 1)]:
        r.tuning.tile_dilation = dilation
        for bottom_up in (False, True):
            res = r.render(scene, bottom_up=bottom_up)
            pictures[dilation, bottom_up] = (res.depth, res.object_id, res.rgba, res.normal)
    assert (pictures[(1, 1), False][1] > 0).sum() > w * h // 20  # enough hits to mean something
    for (dilation, bottom_up), pic in pictures.items():
        for a, b in zip(pictures[(1, 1), bottom_up], pic):
            np.testing.assert_array_equal(a, b, err_msg=f"dilation {dilation}, bottom_up {bottom_up}")


def test_tile_pixel_covers_every_pixel_once():
    """kernels.tile_pixel over tile_threads' threads, for dilations that do and do not divide the
    image: every pixel exactly once, and each warp's 32 lanes dx and dy pixels apart."""
    import warp as wp

    from skeleton_blobs.backend import kernels
    from skeleton_blobs.backend.launch import tile_threads

    @wp.kernel
    def pixels(width: int, dx: int, dy: int, out: wp.array(dtype=wp.vec2i)):
        t = wp.tid()
        x, y = kernels.tile_pixel(t, width, dx, dy)
        out[t] = wp.vec2i(x, y)

    for w, h, (dx, dy) in [(37, 23, (1, 1)), (37, 23, (4, 2)), (64, 48, (2, 3)), (130, 9, (16, 4))]:
        n = tile_threads(w, h, (dx, dy))
        out = wp.zeros(n, dtype=wp.vec2i, device="cpu")
        wp.launch(pixels, dim=n, inputs=[w, dx, dy, out], device="cpu")
        xy = out.numpy()
        inside = xy[(xy[:, 0] < w) & (xy[:, 1] < h)]
        assert len(inside) == w * h and len({tuple(p) for p in inside}) == w * h
        lanes = xy.reshape(-1, 32, 2)  # a warp: 8 x 4 lanes
        assert np.all(np.diff(lanes.reshape(-1, 4, 8, 2)[..., 0], axis=2) == dx)
        assert np.all(np.diff(lanes.reshape(-1, 4, 8, 2)[..., 1], axis=1) == dy)


def test_small_blob_far_from_the_origin_finishes_and_matches_naive(renderer):
    """200 units out, tol (radius * 1e-4) is below float32's spacing there: the bisection must
    stop when the bracket cannot be split any more, in both marchers (it used to spin forever)."""
    from skeleton_blobs.backend.bench import agreement, naive_render
    from skeleton_blobs.backend.camera import look_at

    far = 200.0
    cam = Camera(type="PERSP", matrix_world=look_at((far, -far, 0), (far, 0, 0), (0, 0, 1)), lens=12000.0,
                 clip_start=0.1, clip_end=3 * far)
    scene = make_scene(blobs=[([[far, 0, 0]], 0.1)], camera=cam, width=16, height=16)
    assert scene.validate().rho[0] * 1e-4 < np.spacing(np.float32(far))
    res = renderer.render(scene)
    hit = res.object_id > 0
    assert 0.05 < hit.mean() < 0.9
    assert np.allclose(res.depth[hit].min(), far - 0.1, atol=2e-3)
    assert agreement(res, naive_render(renderer, scene)) == (1.0, 1.0, 0.0)


def test_a_blob_parked_far_away_does_not_coarsen_the_grid(renderer):
    """One blob 1e5 units off used to stretch the grid over it (cells of ~100 units, the whole
    cluster in one cell, every sample evaluating everything). It now goes to the far list and
    the cluster keeps its fine grid and its picture."""
    cam = persp_camera(eye=(0, -12, 2), lens=35)
    near = renderer.prepare(make_scene(blobs=cluster_blobs(), camera=cam, width=48, height=32))
    scene = make_scene(blobs=cluster_blobs(far=[(1e5, 0, 0)]), camera=cam, width=48, height=32)
    frame = renderer.prepare(scene)
    assert frame.grid_cell == pytest.approx(near.grid_cell, rel=0.01)  # cells of 2 median bounds, as before
    assert np.abs(frame.grid_dims - near.grid_dims).max() <= 1
    far_items = frame.cell_items[frame.cell_start[-2]:frame.cell_start[-1]]
    assert far_items[:, 0].tolist() == [60]
    a = renderer.render(make_scene(blobs=cluster_blobs(), camera=cam, width=48, height=32))
    b = renderer.render(scene)
    assert np.array_equal(a.object_id, b.object_id) and np.array_equal(a.depth, b.depth)


@pytest.mark.parametrize("camera", ["outside", "among_far_blobs"])
def test_far_blobs_in_view_match_the_naive_picture(renderer, camera):
    """Blobs in the far list are drawn exactly as the naive reference draws them, whether a ray
    meets them before the grid, after it, or starts among them."""
    from skeleton_blobs.backend.bench import agreement, naive_render

    far = [(2000, 0, 0), (2000, 0, 0.8), (-1500, 5, 0)]  # too far for one grid of fine cells
    if camera == "outside":  # looking along +x: the blob at -1500 first, then the cluster, then 2000
        cam = Camera(type="ORTHO", matrix_world=look_at((-1520, 0, 0), (0, 0, 0), (0, 0, 1)), ortho_scale=14.0,
                     clip_start=0.1, clip_end=4000.0)
    else:  # from just beside the blobs at 2000, looking back at the cluster
        cam = Camera(type="PERSP", matrix_world=look_at((2005, -3, 0.4), (0, 0, 0), (0, 0, 1)), lens=30.0,
                     clip_start=0.1, clip_end=4000.0)
    scene = make_scene(blobs=cluster_blobs(n=20, far=far), camera=cam, width=24, height=16)
    scene.render.step = 0.25  # the naive reference marches all 4000 units of every ray
    frame = renderer.prepare(scene)
    assert frame.cell_start[-1] - frame.cell_start[-2] == 3 and frame.grid_dims.max() < 64
    res = renderer.render(scene)
    seen = set(np.unique(res.object_id).tolist())
    assert {21, 22, 23} & seen if camera == "outside" else {21, 22} & seen
    assert agreement(res, naive_render(renderer, scene)) == (1.0, 1.0, 0.0)


def test_a_sample_rounded_just_outside_the_grid_steps_on(renderer):
    """Outside the grid the marcher is in the far list's "cell", whose exit is where the ray
    enters the grid, or 1e30 past it; but a lattice point whose float32 position rounds to just
    outside the grid while its t lies within the ray's stretch through the grid takes one
    lattice step (its exit is t itself), as before the far list existed: ending the ray there
    lost a pixel of the paper's 50-point scene at 256x256."""
    import warp as wp

    from skeleton_blobs.backend import kernels

    @wp.kernel
    def far_exit(sd: kernels.SceneData, o: wp.vec3, d: wp.vec3, ts: wp.array(dtype=float), grid_in: float,
                 grid_out: float, out: wp.array(dtype=float)):
        i = wp.tid()
        c = wp.vec3i(-1, 0, 0)  # outside the grid
        out[i] = kernels.trace.cell_exit(sd, kernels.trace.cell_id(sd, c), c, o, d, ts[i], grid_in, grid_out)

    sd = renderer.upload(renderer.prepare(make_scene(blobs=random_blobs(3, n=5))))
    ts = wp.array([4.0, 5.0, 6.5, 8.0, 9.0], dtype=float, device="cpu")
    out = wp.zeros(5, dtype=float, device="cpu")
    wp.launch(far_exit, dim=5, inputs=[sd, wp.vec3(0.0), wp.vec3(1.0, 0.0, 0.0), ts, 5.0, 8.0, out], device="cpu")
    before, entry, within, leaving, past = out.numpy().tolist()
    assert before == 5.0  # before the grid: on to where the ray enters it
    assert (entry, within, leaving) == (5.0, 6.5, 8.0)  # rounded out of the grid: one step on
    assert past >= 1e29  # beyond the grid: nothing more


def test_cell_runs_entry_and_missing_runs(renderer):
    """kernels.cell_runs, for stretches of ray from random points: no sample of the stretch before
    its entry lies inside the bound rho+ of a run listed in the cell, one at the entry does (to
    rounding), and no sample at all lies inside the bound of a run it flags as missing."""
    import warp as wp

    from skeleton_blobs.backend import kernels

    @wp.kernel
    def runs(sd: kernels.SceneData, ps: wp.array(dtype=wp.vec3), ds: wp.array(dtype=wp.vec3), span: float,
             cells: wp.array(dtype=int), entry: wp.array(dtype=float), missing: wp.array(dtype=int)):
        i = wp.tid()
        cell = kernels.trace.cell_id(sd, kernels.trace.cell_coords(sd, ps[i]))
        cells[i] = cell
        e, m = kernels.trace.cell_runs(sd, cell, ps[i], ds[i], span)
        entry[i] = e
        missing[i] = m

    scene = make_scene("single_layer_scaled", random_blobs(5, n=14))
    fr = renderer.prepare(scene)
    sd = renderer.upload(fr)
    rng = np.random.default_rng(2)
    n = 300
    lo, hi = fr.grid_origin, fr.grid_origin + fr.grid_dims * fr.grid_cell
    ps = rng.uniform(lo, hi, (n, 3)).astype(np.float32)
    ds = rng.normal(size=(n, 3))
    ds = (ds / np.linalg.norm(ds, axis=1, keepdims=True)).astype(np.float32)
    span = 2.0 * fr.grid_cell
    out = [wp.zeros(n, dtype=t, device="cpu") for t in (int, float, int)]
    wp.launch(runs, dim=n, inputs=[sd, wp.array(ps, dtype=wp.vec3, device="cpu"),
                                   wp.array(ds, dtype=wp.vec3, device="cpu"), span, *out], device="cpu")
    cells, entry, missing = (a.numpy() for a in out)
    ts = np.linspace(0.0, span, 801)
    flagged = entered = 0
    for i in range(n):
        samples = ps[i] + ds[i] * ts[:, None]
        inside = np.zeros(len(ts), bool)
        at_entry = False
        first = fr.cell_start[cells[i]]
        for q in range(first, fr.cell_start[cells[i] + 1]):
            obj, s0, count = fr.cell_items[q]
            run = fr.seg_a[s0:s0 + count], fr.seg_b[s0:s0 + count]
            at_entry |= F.skeleton_distance(ps[i][None] + ds[i] * entry[i], *run)[0] < fr.obj_bound[obj] * 1.001
            dist = F.skeleton_distance(samples, *run)
            within = dist < fr.obj_bound[obj] * (1.0 - 1e-4)
            if q - first < 32 and (missing[i] >> (q - first)) & 1:
                flagged += 1
                assert not within.any(), f"ray {i}: run {q - first} flagged missing, yet the ray enters its bound"
            inside |= dist < fr.obj_bound[obj] * (1.0 + 1e-4)
        strictly = ts < entry[i] - 1e-4 * span
        assert not inside[strictly].any(), f"ray {i}: inside a bound before the entry"
        if entry[i] < span:
            entered += 1
            assert at_entry, f"ray {i}: at its entry, the ray is in no bound"
    assert flagged > 50 and entered > 20  # the check saw both kinds
