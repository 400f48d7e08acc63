"""CPU and CUDA draw the same picture (skips cleanly where there is no CUDA device)."""

import numpy as np
import pytest

from skeleton_blobs.backend.bench import agreement
from skeleton_blobs.backend.renderer import Renderer, cuda_available

from conftest import make_scene, ortho_camera, persp_camera
from helpers import random_blobs

needs_gpu = pytest.mark.skipif(not cuda_available(), reason="no CUDA device")
pytestmark = [pytest.mark.cuda]


@pytest.mark.slow
@pytest.mark.parametrize("arch", [90])  # Hopper (H100/H200); Ampere's CUBIN: test_prebuilt's CUDA build
def test_kernels_compile_for_cuda_without_a_gpu(arch, tmp_path):
    """Warp's NVRTC compiles the CUDA code ahead of time even where no GPU is present: the naive
    reference here, every module a Renderer loads in test_prebuilt's CUDA build (the frame
    kernels' builds differ only in their options; each target takes minutes of a core)."""
    from skeleton_blobs.backend import naive
    from skeleton_blobs.backend.renderer import warp

    wp = warp()
    for module in (naive,):
        try:
            out = wp.compile_aot_module(module, arch=arch, module_dir=str(tmp_path), use_ptx=False)
        except RuntimeError as exc:
            if "NVRTC" in str(exc) or "CUDA" in str(exc):
                pytest.skip(f"no CUDA compiler in this Warp build: {exc}")
            raise
        assert out and all(p.exists() and p.stat().st_size > 5_000 for p in out)


@pytest.fixture(scope="module")
def gpu():
    return Renderer("cuda")


@needs_gpu
@pytest.mark.parametrize("model", ["dual_layer", "single_layer", "single_layer_scaled"])
@pytest.mark.parametrize("seed", [31, 32, 33])
def test_cpu_and_cuda_agree(renderer, gpu, model, seed):
    cam = persp_camera(eye=(4, -9, 3), lens=40) if seed % 2 else ortho_camera(eye=(-3, -9, 4), scale=7.0)
    scene = make_scene(model, random_blobs(seed, n=16, box=1.8), camera=cam, width=160, height=120, samples=2)
    a, b = renderer.render(scene), gpu.render(scene)
    iou, owner, depth = agreement(b, a)  # CUDA against the CPU
    assert iou >= 0.999 and owner >= 0.999 and depth <= 1e-4, (iou, owner, depth)
    both = (a.object_id > 0) & (b.object_id > 0)
    assert np.median(np.abs(a.rgba[both] - b.rgba[both])) < 1e-3  # the same shading where both hit
    assert b.device.startswith("cuda")


@needs_gpu
@pytest.mark.parametrize("kind", ["EQUIRECTANGULAR", "FISHEYE_EQUISOLID", "MIRRORBALL", "CENTRAL_CYLINDRICAL", None])
def test_cpu_and_cuda_agree_through_panoramas_and_a_lens(renderer, gpu, kind):
    from skeleton_blobs.backend.camera import Camera, DepthOfField, Panorama, look_at

    if kind is None:
        cam = persp_camera(eye=(4, -9, 3), lens=40)
    else:
        cam = Camera(type="PANO", matrix_world=look_at((0, -4, 0), (0, 0, 0)), clip_start=0.01, clip_end=60.0,
                     panorama=Panorama(type=kind))
    cam.dof = DepthOfField(focus_distance=5.0, aperture_fstop=0.3, aperture_blades=6)
    scene = make_scene("single_layer_scaled", random_blobs(41, n=12, box=1.8), camera=cam, width=128, height=64,
                       samples=8)
    a, b = renderer.render(scene), gpu.render(scene)
    iou, owner, depth = agreement(b, a)
    assert iou >= 0.999 and owner >= 0.999 and depth <= 1e-4, (iou, owner, depth)
    assert np.median(np.abs(a.rgba - b.rgba)) < 1e-3 and np.abs(a.rgba[..., 3] - b.rgba[..., 3]).mean() < 2e-3


@needs_gpu
@pytest.mark.parametrize("model", ["dual_layer", "single_layer", "single_layer_scaled"])
def test_cpu_and_cuda_agree_on_tapered_lines(renderer, gpu, model):
    line = [[-2.2, 0, -0.4], [0.1, 0, 0.6], [2.0, 0, -0.2]]
    blobs = [(line, 0.5, {"widths": [0.3, 1.5, 0.6]}), ([0.3, 0, 1.2], 0.6),
             ([[-1, 0.2, -1.3], [1.5, -0.1, -1.0]], 0.4, {"widths": [1.6, 0.5]})]
    scene = make_scene(model, blobs, camera=persp_camera(eye=(1, -9, 2), lens=40), width=128, height=96, samples=2)
    a, b = renderer.render(scene), gpu.render(scene)
    iou, owner, depth = agreement(b, a)
    assert iou >= 0.999 and owner >= 0.999 and depth <= 1e-4, (iou, owner, depth)


@needs_gpu
@pytest.mark.parametrize("model", ["dual_layer", "single_layer", "single_layer_scaled"])
@pytest.mark.parametrize("tapered", [False, True])
def test_cpu_and_cuda_agree_in_exact_marching(renderer, gpu, model, tapered):
    """Exact marching's windows and ray bounds (docs/math.md 6.5) on CUDA draw the CPU's picture."""
    blobs = random_blobs(34, n=12, box=1.8)
    if tapered:
        blobs.append(([[-2.2, 0, -0.4], [0.1, 0, 0.6], [2.0, 0, -0.2]], 0.5, {"widths": [0.3, 1.5, 0.6]}))
    scene = make_scene(model, blobs, camera=persp_camera(eye=(4, -9, 3), lens=40), width=160, height=120)
    scene.render.marching = "EXACT"
    a, b = renderer.render(scene), gpu.render(scene)
    iou, owner, depth = agreement(b, a)
    assert iou >= 0.999 and owner >= 0.999 and depth <= 1e-4, (iou, owner, depth)


@needs_gpu
@pytest.mark.parametrize("n", [200, 3000])
def test_cuda_prepare_agrees_with_numpy(gpu, n):
    """The pair search and grid build on CUDA (atomics, LBVH, radix sort) give numpy's frame."""
    from skeleton_blobs.backend.bench import generate_scene
    from skeleton_blobs.backend.prepare import prepare

    scene = generate_scene(n - n // 5, n // 5, 64, 48, seed=n)
    ref, got = prepare(scene), gpu.prepare(scene)
    assert len(ref.pairs) > n // 2
    assert np.array_equal(got.pairs, ref.pairs)
    np.testing.assert_allclose(got.pair_delta, ref.pair_delta, rtol=0, atol=1e-12)
    assert np.array_equal(got.cell_start, ref.cell_start) and np.array_equal(got.cell_items, ref.cell_items)


@needs_gpu
@pytest.mark.parametrize("model", ["dual_layer", "single_layer_scaled"])
def test_cuda_device_frame_agrees_with_numpy_and_draws_the_cpu_picture(renderer, gpu, model):
    """The whole preparation on CUDA (prepare.device): numpy's pairs, neighbours and grid, its
    values to float64 rounding (CUDA contracts multiply-adds), and the CPU's picture."""
    from skeleton_blobs.backend.bench import generate_scene
    from skeleton_blobs.backend.prepare import prepare

    scene = generate_scene(2400, 600, 160, 90, seed=5, model=model)
    ref, got = prepare(scene), gpu.device_prepare.frame(scene).host()
    for name in ("pairs", "obj_seg", "obj_nbr", "nbr_obj", "grid_dims", "cell_start", "cell_items"):
        assert np.array_equal(getattr(got, name), getattr(ref, name)), name
    for name in ("pair_delta", "obj_bound", "nbr_par", "nbr_coef", "seg_d"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-6, atol=1e-12, err_msg=name)
    gpu.forget_frame()
    iou, owner, depth = agreement(gpu.render(scene), renderer.render(scene))
    assert iou > 0.999 and owner > 0.999 and depth < 1e-5


def _same_bits_for_each(gpu, settings, apply):
    """The CUDA renderer's pictures with each of `settings` applied (apply(setting)) are the
    first's, bit for bit, also on an image whose edge tiles are partly outside it."""
    from skeleton_blobs.backend.bench import generate_scene

    for w, h in [(160, 120), (157, 117)]:
        scene = generate_scene(40, 8, w, h, seed=7)
        pictures = []
        for setting in settings:
            apply(setting)
            res = gpu.render(scene)
            pictures.append((res.depth, res.object_id, res.rgba))
        assert (pictures[0][1] > 0).sum() > 500
        for other in pictures[1:]:
            for a, b in zip(pictures[0], other):
                np.testing.assert_array_equal(a, b)


@needs_gpu
def test_cuda_tile_dilation_gives_the_same_bits(gpu):
    """On CUDA too, dilated tiles change nothing."""
    saved = gpu.tuning.tile_dilation
    try:
        _same_bits_for_each(gpu, [(1, 1), (4, 2), (16, 4), (64, 1), None],
                            lambda d: setattr(gpu, "tile_dilation", d))
    finally:
        gpu.tuning.tile_dilation = saved


@needs_gpu
def test_cuda_points_per_evaluation_give_the_same_bits(gpu):
    """On CUDA too (the renderer's fast-math build), several points per evaluation change nothing."""
    def points(setting):
        gpu.tuning.march_points, gpu.tuning.bisect_split = setting

    saved = gpu.tuning.march_points, gpu.tuning.bisect_split
    try:
        _same_bits_for_each(gpu, [(1, 0), (2, 1), (3, 1), (3, 0)], points)
    finally:
        gpu.tuning.march_points, gpu.tuning.bisect_split = saved


@needs_gpu
def test_cuda_fast_math_build_keeps_the_picture(gpu):
    """The renderer's CUDA build (kernels.CUDA_RENDER_BUILD, fast math) against the same kernel
    with IEEE arithmetic on a bench scene: the same objects but at a few grazing pixels (the H100
    showed 2.4 in a million at 1000 skeletons), depths within 1e-4 where both hit the same object."""
    from skeleton_blobs.backend import kernels
    from skeleton_blobs.backend.bench import generate_scene

    scene = generate_scene(160, 40, 480, 270, seed=11)
    try:
        fast = gpu.render(scene)
        gpu.frame_build = str(kernels.RENDER_MAX_REGISTERS)
        precise = gpu.render(scene)
    finally:
        gpu.frame_build = None
    assert (precise.object_id > 0).mean() > 0.1  # 16% of the frame
    assert (fast.object_id != precise.object_id).mean() <= 1e-4
    same = (fast.object_id == precise.object_id) & (fast.object_id > 0)
    rel = np.abs(fast.depth[same] - precise.depth[same]) / precise.depth[same]
    assert np.median(rel) <= 1e-6 and np.quantile(rel, 0.9999) <= 1e-4


def _vertices_by_edge(m):
    """(the lattice edge of each vertex as (lower corner, axis), its place along that edge in
    voxels), sorted by edge: the lattice's origin is 0 and its spacing m.voxel (mesh.py)."""
    u = m.vertices.astype(np.float64) / m.voxel
    lo = np.round(u)
    axis = np.argmax(np.abs(u - lo), axis=1)
    rows = np.arange(len(u))
    lo[rows, axis] = np.floor(u[rows, axis])
    edges = np.column_stack([lo, axis])
    order = np.lexsort(edges.T)
    return edges[order], u[rows, axis][order]


@needs_gpu
@pytest.mark.parametrize("separate", [False, True])
def test_cuda_mesh_matches_the_cpu_mesh(renderer, gpu, separate):
    from skeleton_blobs.backend import mesh as M

    scene = make_scene("single_layer_scaled", random_blobs(5, n=8, box=1.5))
    cpu = M.extract(renderer, scene, separate=separate)
    cuda = M.extract(gpu, scene, separate=separate)
    assert len(cuda.triangles) == len(cpu.triangles) and len(cuda.vertices) == len(cpu.vertices)
    # the same lattice edges, in another order (the device's surface cells come in any order),
    # each vertex refined to the same point along its edge up to the refinement's tolerance
    # (kernels.REFINE_TOL; fast math steps differently): H200, median 1.6e-6 voxel, worst 3.6e-3
    edges_cpu, along_cpu = _vertices_by_edge(cpu)
    edges_cuda, along_cuda = _vertices_by_edge(cuda)
    assert np.array_equal(edges_cpu, edges_cuda)
    diff = np.abs(along_cuda - along_cpu)
    assert np.median(diff) < 1e-5 and diff.max() < 0.02
    _, counts = np.unique(np.sort(np.concatenate([cuda.triangles[:, [0, 1]], cuda.triangles[:, [1, 2]],
                                                  cuda.triangles[:, [2, 0]]]), axis=1), axis=0, return_counts=True)
    assert np.all(counts == 2) or separate


@needs_gpu
def test_cuda_lights_shadows_and_materials_match_the_cpu(renderer, gpu):
    """The lit kernel (two lights with shadows, a world with occlusion, materials) on both
    devices: the same objects, and the same colour but at a few shadow and grazing edges."""
    from dataclasses import replace

    from skeleton_blobs.backend.bench import generate_scene, with_two_lights
    from skeleton_blobs.backend.scene import World

    scene = with_two_lights(generate_scene(40, 10, 320, 180, seed=5).with_render(samples=4))
    scene = replace(scene, world=World(color=(0.05, 0.06, 0.08)),
                    material=np.column_stack([np.linspace(0.1, 1.0, scene.num_objects),
                                              np.linspace(0.0, 1.0, scene.num_objects) % 1.0,
                                              np.full(scene.num_objects, 1.5), np.full(scene.num_objects, 0.5)]))
    cpu, cuda = renderer.render(scene), gpu.render(scene)
    assert (cpu.object_id != cuda.object_id).mean() <= 1e-4
    diff = np.abs(cpu.rgba[..., :3] - cuda.rgba[..., :3])
    assert diff.mean() <= 0.005 * cpu.rgba[..., :3].mean() and np.median(diff) <= 1e-4


@needs_gpu
def test_cuda_dynamics_follow_the_cpu():
    """The same pile stepped on both devices: the bodies fall, touch and settle alike (contacts
    in float32 sums of another order drift apart slowly, so the trajectories are compared early
    and the pile's height late)."""
    from skeleton_blobs.backend.bench import dynamics_scene
    from skeleton_blobs.backend.dynamics import DynamicsSettings, Simulation

    runs = {}
    for device in ("cpu", "cuda"):
        scene, bodies = dynamics_scene(64)
        sim = Simulation(scene, bodies, DynamicsSettings(ground=True), device=device)
        early = None
        for frame in range(60):
            sim.step_frame()
            if frame == 11:
                early = sim.state()[0].copy()
        runs[device] = (early, sim.state()[0], sim.pair_count)
    (e_cpu, x_cpu, _), (e_gpu, x_gpu, pairs_gpu) = runs["cpu"], runs["cuda"]
    assert np.abs(e_cpu - e_gpu).max() < 1e-3  # free fall: the same to float32 rounding
    assert np.isfinite(x_gpu).all() and pairs_gpu > 0
    assert abs(np.median(x_cpu[:, 2]) - np.median(x_gpu[:, 2])) < 0.05  # the pile settles to one height
    assert x_gpu[:, 2].min() > 0.1  # on the ground, not through it


@needs_gpu
def test_cuda_draws_the_scenes_meshes_as_the_cpu(renderer, gpu):
    """The benchmark's 1M-triangle set around lit blobs: the same objects on both devices, the
    same colour but at a few shadow and grazing edges."""
    from skeleton_blobs.backend.bench import generate_scene, with_mesh_set, with_two_lights

    scene = with_two_lights(with_mesh_set(generate_scene(50, 10, 320, 180, seed=7))).with_render(samples=2)
    cpu, cuda = renderer.render(scene), gpu.render(scene)
    assert (cpu.object_id < 0).mean() > 0.5 and (cpu.object_id > 0).mean() > 0.05
    assert (cpu.object_id != cuda.object_id).mean() <= 1e-3
    diff = np.abs(cpu.rgba[..., :3] - cuda.rgba[..., :3])
    assert diff.mean() <= 0.01 * cpu.rgba[..., :3].mean() and np.median(diff) <= 1e-3


@needs_gpu
def test_cuda_textured_materials_match_the_cpu(renderer, gpu):
    """The benchmark's three-texture material on every blob, lit: the same picture on both devices
    (Perlin noise's integer hash and floors alike; fast math moves a few grazing pixels)."""
    from skeleton_blobs.backend.bench import generate_scene, with_textures, with_two_lights

    scene = with_two_lights(with_textures(generate_scene(40, 10, 240, 160, seed=9))).with_render(samples=2)
    cpu, cuda = renderer.render(scene), gpu.render(scene)
    assert (cpu.object_id != cuda.object_id).mean() <= 1e-3
    diff = np.abs(cpu.rgba[..., :3] - cuda.rgba[..., :3])
    assert diff.mean() <= 0.01 * cpu.rgba[..., :3].mean() and np.median(diff) <= 1e-3


@needs_gpu
def test_cuda_bumps_and_transparency_match_the_cpu(renderer, gpu):
    """A bumped, partly transparent material on every blob (a noise's Bump, alpha 0.6) before
    opaque ones: the same picture and film alpha on both devices but at a few grazing pixels."""
    from skeleton_blobs.backend.bench import generate_scene
    from skeleton_blobs.backend.shaders import Instruction, Program

    program = Program("bumped glass", [
        Instruction("CONST", 9, params=(4.0, 2.0, 0.5, 2.0)),
        Instruction("CONST", 10, params=(0.0, 1.0, 0.0, 0.0)),
        *[ins for k in range(3) for ins in (Instruction("TEXCOORD", 4 + k, mode=0, params=(float(k), 0.1, 0.0, 0.0)),
                                           Instruction("NOISE", 11 + k, (4 + k, 9, 10)))],
        Instruction("PACK", 14, (11, 12, 13, 11)),
        Instruction("CONST", 15, params=(1.0, 0.2, 0.1, 0.0)),
        Instruction("BUMP", 16, (14, 15, -1)),
        Instruction("NORMAL", 17, (16,)),
        Instruction("CONST", 3, params=(0.6, 0.4, 0.0, 0.0)),
    ])
    scene = generate_scene(30, 6, 240, 160, seed=5).with_render(samples=2)
    from dataclasses import replace

    from skeleton_blobs.backend.shaders import validate_programs

    n = scene.num_objects
    prog = np.where(np.arange(n) % 2 == 0, 0, -1).astype(np.int32)
    scene = replace(scene, programs=validate_programs([program]), program=prog, to_local=np.tile(np.eye(4), (n, 1, 1)),
                    texspace=np.tile([[-5.0, -5.0, -5.0], [10.0, 10.0, 10.0]], (n, 1, 1)))
    cpu, cuda = renderer.render(scene), gpu.render(scene)
    assert ((cpu.object_id > 0) & (cpu.rgba[..., 3] < 0.999)).mean() > 0.01  # see-through blobs
    assert (cpu.object_id != cuda.object_id).mean() <= 2e-3
    diff = np.abs(cpu.rgba - cuda.rgba)
    assert diff.mean() <= 0.01 * cpu.rgba.mean() and np.median(diff) <= 1e-3
