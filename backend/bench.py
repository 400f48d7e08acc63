"""The project's benchmark: python -m skeleton_blobs bench [--device ...] [--quick].

Cases: the paper's table (256x256 and 512x512, its five skeleton mixes), 1920x1080 with 50
points and 10 lines (through a pinhole, and through a lens with depth of field; and whole
frames with 8 samples through a pinhole, a lens and with motion blur, each against the first),
and a scale series at 1920x1080 (100, 1 000, 10 000, 100 000 skeletons, and 1 000 000 point
skeletons). Scenes
come from a seeded generator: skeletons in a box sized so that each blob touches about two
others, a fifth of them 3-point polylines unless the case fixes the mix, a camera framing the
box, one sample per pixel, a few frames of motion so that collisions change.

For each case it reports the median over frames and repeats of: preparation (collision
detection, bounds, grid and upload, where the renderer does it: on the device, or with
--prepare host in numpy), kernel time (launch to synchronise), kernel plus read-back to host
memory, FPS and Mrays/s from the kernel time, and against the naive reference (the paper's
algorithm ported literally, see naive.py) its time, the speed-up and the agreement of the two
pictures (coverage IoU, owner agreement, median relative depth error).

`--mesh` times instead mesh extraction (mesh.py) of the generator's scenes at the default voxel.
`--first-render` times instead the first render of a fresh process with an empty kernel cache
(640x360, CPU), with the kernels the package ships (prebuilt.py) and without them.
"""

from __future__ import annotations

import json
import math
import platform
import statistics
import sys
import time

import numpy as np

from .blobs import BlobObject
from .camera import camera_matrices, frame_bounds
from .parameters import surface_radius_params
from .renderer import Renderer, RenderResult, RenderTuning
from .scene import Deformation, RenderSettings, Scene, ValidScene, valid_scene

PAPER_MIXES = [(10, 0), (5, 2), (40, 0), (50, 0), (4, 3)]
PAPER_FPS = {(256, 10, 0): 47, (256, 5, 2): 23, (256, 40, 0): 17, (256, 50, 0): 16, (256, 4, 3): 17,
             (512, 10, 0): 24, (512, 5, 2): 10, (512, 40, 0): 7, (512, 50, 0): 6, (512, 4, 3): 7}


def generate_scene(n_points: int, n_lines: int, width: int, height: int, seed: int = 0, frame: int = 0,
                   model: str = "single_layer_scaled", radius: float = 1.0) -> ValidScene:
    """Skeletons in a box where each blob touches about two others; `frame` moves them."""
    rng = np.random.default_rng(seed)
    n = n_points + n_lines
    radii = radius * rng.uniform(0.8, 1.2, n)
    # a line blob (2 segments of length ~1.5 r) occupies about 2.5 spheres
    equiv = n_points + 2.5 * n_lines
    # expected contacts: neighbours within 2r; 2 = equiv * (4/3 pi (2r)^3) / V
    side = (equiv * (4.0 / 3.0) * math.pi * 8.0 * radius**3 / 2.0) ** (1.0 / 3.0)
    centres = rng.uniform(0.0, side, (n, 3))
    phase = rng.uniform(0, 2 * math.pi, (n, 3))
    amp = 0.35 * radius
    t = 0.6 * frame
    centres = centres + amp * np.sin(t + phase)
    dfm = Deformation()
    scene = Scene(model=model, deformation=dfm, render=RenderSettings(width, height, 1))
    palette = rng.uniform(0.15, 0.9, (n, 3))
    for i in range(n):
        c = centres[i]
        if i < n_lines:
            d1 = rng.normal(size=3)
            d1 /= np.linalg.norm(d1)
            d2 = d1 + 0.6 * rng.normal(size=3)
            d2 /= np.linalg.norm(d2)
            rot = 0.25 * math.sin(t + phase[i, 0])
            pts = np.array([c - 1.5 * radius * d1, c, c + 1.5 * radius * (d2 + rot * d1)])
            r = radii[i] * 0.6
        else:
            pts = c[None]
            r = radii[i]
        scene.objects.append(BlobObject(name=f"s{i}", points=pts, params=surface_radius_params(model, r, dfm.iso),
                                        color=tuple(palette[i])))
    pad = 2.0 * radius
    scene.camera = frame_bounds(np.full(3, -pad), np.full(3, side + pad), width=width, height=height, margin=0.9)
    return scene.validate()


def naive_render(renderer: Renderer, scene: Scene | ValidScene, timing: list | None = None) -> RenderResult:
    """Depth and owner images from the naive reference kernel."""
    from . import naive

    scene = valid_scene(scene)
    wp = renderer.wp
    dev = renderer.device
    w, h = scene.render.width, scene.render.height
    frame = renderer.prepare(scene)
    nd = naive.naive_data(frame, dev)
    cd = renderer.camera_data(camera_matrices(scene.camera, w, h), w, h)
    depth = wp.empty(w * h, dtype=float, device=dev)
    oid = wp.empty(w * h, dtype=int, device=dev)
    wp.load_module(naive, device=dev)
    wp.synchronize_device(dev)
    t0 = time.perf_counter()
    # rows split across the CPU cores exactly as the fast path's are
    renderer.launch_rows(naive.naive_kernel, [nd, cd], [depth, oid], w, h)
    wp.synchronize_device(dev)
    if timing is not None:
        timing.append((time.perf_counter() - t0) * 1e3)
    return RenderResult(rgba=np.zeros((h, w, 4), np.float32), depth=depth.numpy().reshape(h, w),
                        normal=np.zeros((h, w, 3), np.float32), object_id=oid.numpy().reshape(h, w), device=dev)


def agreement(fast: RenderResult, ref: RenderResult):
    ca, cb = fast.object_id > 0, ref.object_id > 0
    union = (ca | cb).sum()
    both = ca & cb
    iou = float((ca & cb).sum() / union) if union else 1.0
    owner = float((fast.object_id[both] == ref.object_id[both]).mean()) if both.any() else 1.0
    rel = np.abs(fast.depth[both] - ref.depth[both]) / np.abs(ref.depth[both])
    depth = float(np.median(rel)) if both.any() else 0.0
    return iou, owner, depth


NAIVE_MAX_SKELETONS = 2000  # beyond this the naive N^2 pair loop is not even probed


def _naive_estimate_ms(renderer, scene) -> float:
    """Time the naive kernel on a small image through the same camera, scaled by pixel count."""
    w, h = scene.render.width, scene.render.height
    if scene.num_objects > NAIVE_MAX_SKELETONS:
        return float("inf")
    pw = min(w, 32)
    ph = max(1, round(h * pw / w))
    small = scene.with_render(pw, ph, 1)
    times: list = []
    naive_render(renderer, small, times)
    return times[-1] * (w * h) / (pw * ph)


def _device_memory_mb(renderer):
    """What Warp's memory pool holds on a CUDA device now (None on the CPU)."""
    wp = renderer.wp
    if not renderer.device.startswith("cuda") or not wp.is_mempool_enabled(renderer.device):
        return None
    return wp.get_mempool_used_mem_current(renderer.device) / 2**20


def with_depth_of_field(scene: ValidScene, fstop: float = 0.5) -> ValidScene:
    """The scene through a thin lens focused on the middle of its blobs."""
    from .camera import DepthOfField

    cam = scene.camera.copy()
    m = np.asarray(cam.matrix_world, np.float64)
    focus = float(np.dot(scene.points.mean(axis=0) - m[:3, 3], -m[:3, 2] / np.linalg.norm(m[:3, 2])))
    cam.dof = DepthOfField(focus_distance=max(focus, 1e-3), aperture_fstop=fstop)
    return scene.with_camera(cam)


def with_two_lights(scene: ValidScene) -> ValidScene:
    """The scene lit by the scene's lighting: a soft point light over the camera's left and a sun
    from its right, both casting shadows (no world light)."""
    from dataclasses import replace

    from .scene import Light, World

    lo, hi = scene.points.min(axis=0), scene.points.max(axis=0)
    centre, size = (lo + hi) / 2, float(np.max(hi - lo)) + 1e-3
    cam = np.asarray(scene.camera.matrix_world, np.float64)
    right, up, back = (cam[:3, k] / np.linalg.norm(cam[:3, k]) for k in range(3))
    key = np.eye(4)
    key[:3, 3] = centre + size * (-0.8 * right + 1.0 * up + 1.2 * back)
    sun = np.eye(4)
    z = 0.7 * right + 0.5 * up + 0.5 * back
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    sun[:3, 0], sun[:3, 1], sun[:3, 2] = x, np.cross(z, x), z
    lights = (Light(name="key", type="POINT", matrix_world=key, energy=150.0 * size * size, radius=0.05 * size),
              Light(name="sun", type="SUN", matrix_world=sun, energy=1.5, angle=0.05))
    return replace(scene, lighting="SCENE", lights=lights, world=World())


def with_exact_marching(scene: ValidScene) -> ValidScene:
    """The scene traced by exact marching (docs/math.md 6.5) instead of the paper's fixed step."""
    from dataclasses import replace

    return replace(scene, render=replace(scene.render, marching="EXACT"))


SET_TRIANGLES = 1_000_000  # the mesh set's triangles (floor and back wall, half each)
_sets = {}  # (triangles, box) -> the set's SceneMeshes: one set for every frame of a case


def mesh_set(lo: np.ndarray, hi: np.ndarray, camera: np.ndarray, triangles: int = SET_TRIANGLES):
    """(meshes, instances): a bumpy floor under the box lo..hi (below it as the camera, a
    matrix_world, sees it) and a bumpy wall behind it, each an instance of one grid of
    triangles/2 triangles: the scene's meshes beside the blobs."""
    from .scenemeshes import Look, MeshInstance, SceneMesh

    if triangles not in _sets:
        n = int(math.sqrt(triangles / 4)) + 1  # n x n vertices: 2 (n - 1)^2 triangles
        u, v = np.meshgrid(np.linspace(-1.0, 1.0, n), np.linspace(-1.0, 1.0, n), indexing="ij")
        i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
        quads = np.stack([i, i + n, i + n + 1, i + 1], -1).reshape(-1, 4)
        tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]).astype(np.int32)
        bumps = 0.02 * np.sin(23.0 * u) * np.cos(19.0 * v)
        _sets[triangles] = SceneMesh("set grid", np.column_stack([u.ravel(), v.ravel(), bumps.ravel()]), tris)
    size = float(np.max(hi - lo))
    centre = (lo + hi) / 2
    right, up, back = (camera[:3, k] / np.linalg.norm(camera[:3, k]) for k in range(3))

    def placed(x, y, z, at):
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = 1.5 * size * x, 1.5 * size * y, size * z, at
        return m

    looks = [Look(color=(0.55, 0.5, 0.45))]
    return [_sets[triangles]], [MeshInstance("floor", 0, placed(right, -back, up, centre - 0.55 * size * up), looks),
                                MeshInstance("wall", 0, placed(right, up, back, centre - 0.6 * size * back), looks)]


def with_mesh_set(scene: ValidScene) -> ValidScene:
    """The scene with a SET_TRIANGLES set of meshes around its blobs (mesh_set)."""
    from dataclasses import replace

    from .scenemeshes import validate_meshes

    lo, hi = scene.points.min(axis=0), scene.points.max(axis=0)
    meshes, instances = mesh_set(lo - 1.0, hi + 1.0, np.asarray(scene.camera.matrix_world, np.float64))
    return replace(scene, meshes=validate_meshes(meshes, instances))


def three_textures():
    """A material of three textures (docs/math.md 15): a noise's colour over a checker, lit up by
    a spherical gradient, all of the Generated coordinates."""
    from .shaders import GRADIENTS, MIX_BLENDS, Instruction, Program

    mix = MIX_BLENDS.index("MIX")
    return Program("three textures", [
        Instruction("TEXCOORD", 4, mode=0),
        Instruction("CONST", 5, params=(0.8, 0.3, 0.1, 0.0)),
        Instruction("CONST", 6, params=(0.1, 0.3, 0.7, 0.0)),
        Instruction("CONST", 7, params=(4.0, 4.0, 4.0, 0.0)),
        Instruction("CHECKER", 8, (4, 5, 6, 7)),
        Instruction("CONST", 9, params=(3.0, 2.0, 0.5, 2.0)),  # scale, detail, roughness, lacunarity
        Instruction("CONST", 10, params=(0.3, 1.0, 0.0, 0.0)),  # distortion, normalize
        Instruction("NOISE", 11, (4, 9, 10), mode=1),
        Instruction("CONST", 12, params=(0.5, 0.5, 0.5, 0.0)),
        Instruction("MIX", 13, (12, 8, 11), mix, (1.0, 0.0, 0.0, 0.0)),
        Instruction("GRADIENT", 14, (4,), GRADIENTS.index("SPHERICAL")),
        Instruction("MIX", 0, (14, 13, 5), MIX_BLENDS.index("SCREEN"), (1.0, 0.0, 0.0, 0.0)),
    ])


def with_textures(scene: ValidScene) -> ValidScene:
    """Every blob of the scene in three_textures, its texture space its own bounds."""
    from dataclasses import replace

    from .shaders import validate_programs

    n = scene.num_objects
    starts = np.cumsum(scene.point_counts) - scene.point_counts
    texspace = np.zeros((n, 2, 3))
    for i in range(n):
        pts = scene.points[starts[i]:starts[i] + scene.point_counts[i]]
        r = scene.rho[i]
        texspace[i] = pts.min(axis=0) - r, np.ptp(pts, axis=0) + 2 * r
    return replace(scene, programs=validate_programs([three_textures()]), program=np.zeros(n, np.int32),
                   to_local=np.tile(np.eye(4), (n, 1, 1)), texspace=texspace)


VARIANTS = {"dof": with_depth_of_field, "lit": with_two_lights,  # a case's variant of its scene
            "exact": with_exact_marching, "set": with_mesh_set, "textured": with_textures,
            "lit textured": lambda s: with_two_lights(with_textures(s))}


def run_case(renderer, name, n_points, n_lines, width, height, frames, repeats, naive_budget_s, log, variant=None):
    wp = renderer.wp
    prep_ms, kern_ms, read_ms, rgba_ms = [], [], [], []
    result = None
    scenes = [generate_scene(n_points, n_lines, width, height, seed=n_points * 131 + n_lines, frame=f)
              for f in range(frames)]
    full = variant == "full kernel"  # the same frames through the full frame kernel (RenderTuning.full_frames)
    if variant and not full:
        scenes = [VARIANTS[variant](s) for s in scenes]
    renderer.tuning.full_frames = full
    cd = renderer.camera_data(camera_matrices(scenes[0].camera, width, height), width, height)
    # read-backs land in buffers of ours (pinned on CUDA), as the Image and the overlay have them
    host = renderer.host_buffers(width, height)
    host_rgba = renderer.host_buffers(width, height, rgba_only=True)
    if scenes[0].meshes is not None:  # the set's BVH, built once (as a mesh datablock's is)
        renderer.scene_meshes.data(scenes[0].meshes)
    for scene in scenes:
        t0 = time.perf_counter()
        sd = renderer.scene_data(scene)  # prepared and uploaded, as a changed frame's render does it
        shading = renderer.shade_data(scene, sd)  # (None: the studio look)
        meshes = renderer.scene_meshes.data(scene.meshes)  # (the set's instances; its BVH refitted if moved)
        wp.synchronize_device(renderer.device)
        prep_ms.append((time.perf_counter() - t0) * 1e3)
        renderer.launch(sd, cd, 1, shading=shading, meshes=meshes)  # warm
        wp.synchronize_device(renderer.device)
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = renderer.launch(sd, cd, 1, shading=shading, meshes=meshes)
            wp.synchronize_device(renderer.device)
            t1 = time.perf_counter()
            res = renderer.read_back(out, width, height, into=host)
            t2 = time.perf_counter()
            kern_ms.append((t1 - t0) * 1e3)
            read_ms.append((t2 - t0) * 1e3)
            # what the Blender Image / overlay path costs: Blender's row order, colour only
            t3 = time.perf_counter()
            renderer.read_back(renderer.launch(sd, cd, 1, bottom_up=True, shading=shading, meshes=meshes), width,
                               height, rgba_only=True, into=host_rgba)
            rgba_ms.append((time.perf_counter() - t3) * 1e3)
        device_memory_mb = _device_memory_mb(renderer)  # the frame's data and outputs, still alive
        if result is None:  # the first frame's picture, for the agreement with the naive reference
            result = RenderResult(res.rgba.copy(), res.depth.copy(), res.normal.copy(), res.object_id.copy(),
                                  device=res.device)
    k = statistics.median(kern_ms)
    row = {
        "case": name, "width": width, "height": height, "points": n_points, "lines": n_lines,
        "prepare_ms": statistics.median(prep_ms), "kernel_ms": k, "kernel_readback_ms": statistics.median(read_ms),
        "kernel_readback_rgba_ms": statistics.median(rgba_ms),
        "fps": 1e3 / k, "mrays_s": width * height / k / 1e3,
        "coverage": float((result.object_id > 0).mean()),
        "device_memory_mb": device_memory_mb,
        "prepared_on": renderer.last_prepared_on, "tile_dilation": list(renderer.dilation(width, height)),
    }
    # a changed frame for the viewport: preparation, then the colour in Blender's row order
    row["end_to_end_ms"] = row["prepare_ms"] + row["kernel_readback_rgba_ms"]
    row["end_to_end_fps"] = 1e3 / row["end_to_end_ms"]
    paper = PAPER_FPS.get((width, n_points, n_lines)) if width == height else None
    if paper:
        row["paper_fps"] = paper
    # naive reference, on the first frame, if it can finish within the budget
    est = _naive_estimate_ms(renderer, scenes[0])
    row["naive_estimate_ms"] = est if math.isfinite(est) else None
    if est <= naive_budget_s * 1e3 and variant != "set":  # (the naive port has no meshes)
        times: list = []
        ref = naive_render(renderer, scenes[0], times)
        iou, owner, depth = agreement(result, ref)  # result: the fast path's picture of frame 0
        row.update(naive_ms=times[0], speedup=times[0] / k, iou=iou, owner=owner, depth_err=depth)
    renderer.tuning.full_frames = False
    log(row)
    return row


def _matches(pattern: str, name: str) -> bool:
    """--only: the case's name contains the pattern, or with a final $ ends with it."""
    return name.endswith(pattern[:-1]) if pattern.endswith("$") else pattern in name


def cases(quick: bool):
    if quick:
        return ([(f"paper {p}p+{ln}l @128", p, ln, 128, 128) for p, ln in PAPER_MIXES]
                + [("paper 50p+0l @128, exact marching", 50, 0, 128, 128, "exact")])
    out = []
    for res in (256, 512):
        out += [(f"paper {p}p+{ln}l @{res}", p, ln, res, res) for p, ln in PAPER_MIXES]
    out += [(f"paper {p}p+{ln}l @512, exact marching", p, ln, 512, 512, "exact") for p, ln in PAPER_MIXES]
    out.append(("1080p 50p+10l", 50, 10, 1920, 1080))
    out.append(("1080p 50p+10l, full kernel", 50, 10, 1920, 1080, "full kernel"))
    out.append(("paper 50p+0l @512, full kernel", 50, 0, 512, 512, "full kernel"))
    out.append(("1080p 50p+10l, exact marching", 50, 10, 1920, 1080, "exact"))
    out.append(("1080p 50p+10l, depth of field", 50, 10, 1920, 1080, "dof"))
    out.append(("1080p 50p+10l, two lights and shadows", 50, 10, 1920, 1080, "lit"))
    out.append(("paper 50p+0l @512, two lights and shadows", 50, 0, 512, 512, "lit"))
    out.append(("paper 10p+0l @256, two lights and shadows", 10, 0, 256, 256, "lit"))
    out.append(("viewport 480x270 50p+10l", 50, 10, 480, 270))  # what an artist drags blobs around in
    out.append(("viewport 480x270 50p+10l, exact marching", 50, 10, 480, 270, "exact"))
    out.append(("viewport 480x270 50p+10l, full kernel", 50, 10, 480, 270, "full kernel"))
    out.append(("1080p 50p+10l, 1M-triangle set", 50, 10, 1920, 1080, "set"))
    out.append(("1080p 50p+10l, three textures", 50, 10, 1920, 1080, "textured"))
    out.append(("viewport 480x270 50p+10l, three textures", 50, 10, 480, 270, "textured"))
    out.append(("viewport 480x270 50p+10l, two lights and shadows", 50, 10, 480, 270, "lit"))
    out.append(("viewport 480x270 50p+10l, two lights and shadows, three textures", 50, 10, 480, 270,
                "lit textured"))
    out.append(("viewport 480x270 50p+10l, 1M-triangle set", 50, 10, 480, 270, "set"))
    for n in (100, 1000, 10000, 100000):
        out.append((f"1080p scale {n}", n - n // 5, n // 5, 1920, 1080))
    out.append(("1080p scale 1000000 points", 1000000, 0, 1920, 1080))
    return out


OPTICS = (50, 10, 1920, 1080, 8)  # points, lines, width, height, samples


def optics_cases(renderer, repeats: int = 3, log=print) -> list:
    """A changed 1080p frame of 60 skeletons with 8 samples, rendered whole (preparation,
    launches, read-back): through a pinhole, through a lens (depth of field), and with motion
    blur (8 time steps over a 0.5-frame shutter, each prepared on its own); medians, and each
    against the pinhole."""
    from .scene import MotionStep, shutter_times

    p, ln, w, h, samples = OPTICS
    scene = generate_scene(p, ln, w, h, seed=p * 131 + ln).with_render(samples=samples)
    steps = [MotionStep(t, generate_scene(p, ln, w, h, seed=p * 131 + ln, frame=t).points)
             for t in shutter_times(0.5, "CENTER", None, samples)]
    from dataclasses import replace

    variants = [("pinhole", scene), ("depth of field", with_depth_of_field(scene)),
                ("motion blur", replace(scene, motion=tuple(steps)))]
    rows = []
    for label, sc in variants:
        times = []
        for _ in range(repeats + 1):
            renderer.forget_frame()  # a changed frame: prepared again
            t0 = time.perf_counter()
            renderer.render(sc)
            times.append((time.perf_counter() - t0) * 1e3)
        row = {"case": f"optics {w}x{h} {p}p+{ln}l {samples} samples, {label}", "ms": statistics.median(times[1:])}
        row["vs_pinhole"] = row["ms"] / rows[0]["ms"] if rows else 1.0
        rows.append(row)
        log(row)
    return rows


def _fmt_optics(r) -> str:
    return f"{r['case']:<56} {r['ms']:9.1f} ms  x{r['vs_pinhole']:.2f} the pinhole's"


def _fmt_row(r):
    mem = f"device memory {r['device_memory_mb']:.0f} MB  " if r.get("device_memory_mb") is not None else ""
    if "naive_ms" in r:
        naive = (f"naive {r['naive_ms']:9.1f} ms  x{r['speedup']:7.1f}  IoU {r['iou']:.4f} owner {r['owner']:.4f} "
                 f"depth {r['depth_err']:.1e}")
    elif r["naive_estimate_ms"] is not None:
        naive = f"naive skipped (est. {r['naive_estimate_ms'] / 1e3:.0f} s)"
    else:
        naive = "naive not attempted (N^2 pairs per sample)"
    return (f"{r['case']:<24} prep {r['prepare_ms']:7.2f} ms  kernel {r['kernel_ms']:8.3f} ms  +readback "
            f"{r['kernel_readback_ms']:8.3f} ms (rgba {r['kernel_readback_rgba_ms']:7.3f})  {r['fps']:8.1f} FPS  "
            f"{r['mrays_s']:8.1f} Mrays/s  "
            f"end to end {r['end_to_end_fps']:7.1f} FPS  {mem}{naive}")


def cpu_name() -> str:
    """The CPU's model name where the OS tells it (Linux), else what platform knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def hardware(renderer) -> str:
    wp = renderer.wp
    if renderer.device.startswith("cuda"):
        return f"{wp.get_device(renderer.device).name} (Warp {wp.__version__})"
    import os
    return f"CPU {cpu_name()}, {os.cpu_count()} cores (Warp {wp.__version__})"


def plot_frame_times(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = [r for r in rows if r["width"] == 1920]
    n = [r["points"] + r["lines"] for r in series]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.loglog(n, [r["kernel_ms"] for r in series], "o-", label="fast path (kernel)")
    ax.loglog(n, [r["prepare_ms"] for r in series], "s--", label="fast path (preparation)")
    nv = [(a, r["naive_ms"]) for a, r in zip(n, series) if "naive_ms" in r]
    ne = [(a, r["naive_estimate_ms"]) for a, r in zip(n, series)
          if "naive_ms" not in r and r["naive_estimate_ms"] is not None]
    if nv:
        ax.loglog(*zip(*nv), "x-", label="naive reference (measured)")
    if ne:
        ax.loglog(*zip(*ne), "x:", label="naive reference (extrapolated)")
    ax.set_xlabel("skeletons")
    ax.set_ylabel("ms per frame, 1920x1080")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)


# --- dynamics --------------------------------------------------------------------------------------
DYNAMICS_CASES = [("dynamics 500 blobs", 500, "cpu"), ("dynamics 500 blobs", 500, "cuda"),
                  ("dynamics 10 000 blobs", 10000, "cuda")]  # name, blobs, where


def dynamics_scene(n: int, seed: int = 7):
    """n point blobs (radius 0.2 to 0.35) on a jittered lattice above the ground, a line in every fifth, to
    fall into a settling pile: the contacts a simulation steps through."""
    from .dynamics import Body
    from .scene import BlobObject, Scene, surface_radius_params

    rng = np.random.default_rng(seed)
    side = math.ceil(n ** (1 / 3))  # a jittered lattice one unit apart: no blob starts in another
    scene = Scene(model="dual_layer")
    for i in range(n):
        cell = np.array([i % side, (i // side) % side, i // (side * side)], np.float64)
        c = cell - (side - 1) / 2 + rng.uniform(-0.1, 0.1, 3) + (0.0, 0.0, side / 2 + 1.0)
        r = float(rng.uniform(0.2, 0.35))
        pts = c[None] if i % 5 else np.array([c - (0.3, 0, 0), c + (0.3, 0, 0)])
        scene.objects.append(BlobObject(name=f"b{i}", points=pts, params=surface_radius_params("dual_layer", r, 1.0)))
    return scene.validate(), [Body("ACTIVE", restitution=0.3) for _ in range(n)]


def dynamics_cases(device: str, frames: int = 48, log=print, only=None) -> list:
    """Seconds per frame of the simulation (its substeps included) once the pile has formed, and
    frames per second against the scene's 24: >= 1 is real time."""
    from .device import cuda_available
    from .dynamics import DynamicsSettings, Simulation

    rows = []
    for name, n, where in DYNAMICS_CASES:
        if where == "cuda" and not (device != "cpu" and cuda_available()):
            continue
        if where == "cpu" and device not in ("cpu", "auto"):
            continue
        if only and not any(_matches(o, name) for o in only):
            continue
        scene, bodies = dynamics_scene(n)
        sim = Simulation(scene, bodies, DynamicsSettings(ground=True), device="cuda" if where == "cuda" else "cpu")
        for _ in range(frames):  # falling and piling up
            sim.step_frame()
        sim.wp.synchronize_device(sim.device)
        times, search = [], []
        for _ in range(12):
            t0 = time.perf_counter()
            sim.step_frame()
            sim.wp.synchronize_device(sim.device)
            times.append(time.perf_counter() - t0)
            search.append(sim.pair_search_s)
        ms = statistics.median(times) * 1e3
        row = {"case": f"{name} ({where})", "blobs": n, "substeps": sim.substeps, "ms_per_frame": ms,
               "frames_per_s": 1e3 / ms, "real_time": 1e3 / ms / sim.settings.fps,
               "contacts": int(sim.pair_count), "pair_search_ms": statistics.median(search) * 1e3}
        rows.append(row)
        log(row)
    return rows


def _fmt_dynamics(r) -> str:
    return (f"{r['case']:<32} {r['substeps']:4d} substeps  {r['ms_per_frame']:8.2f} ms a frame  "
            f"{r['frames_per_s']:8.1f} frames/s  x{r['real_time']:.2f} real time  ({r['contacts']} candidate pairs, "
            f"found in {r['pair_search_ms']:.1f} ms)")


# --- meshes ----------------------------------------------------------------------------------------
# name, points, lines, voxel as a multiple of the default (1 000 skeletons at the default voxel
# would pass the 4 000 000-triangle budget)
MESH_CASES = [("mesh 60 skeletons", 50, 10, 1.0), ("mesh 1 000 skeletons, voxel x4", 800, 200, 4.0)]


def mesh_cases(renderer, repeats: int = 3, log=print, only=None) -> list:
    """mesh.extract of the benchmark's scenes (the default voxel is the smallest radius / 16),
    union and separate: median seconds over `repeats` after one warm-up, triangles, the lattice
    blocks and surface cells it took, and the milliseconds of each phase in the last run."""
    from . import mesh

    rows = []
    for name, p, ln, scale in MESH_CASES:
        if only and not any(_matches(o, name) for o in only):
            continue
        scene = generate_scene(p, ln, 256, 256)
        voxel = mesh.default_voxel(scene) * scale
        for separate in (False, True):
            m = mesh.extract(renderer, scene, voxel=voxel, separate=separate)  # warm-up (and kernel load)
            times = []
            for _ in range(repeats):
                stats = {}
                t0 = time.perf_counter()
                mesh.extract(renderer, scene, voxel=voxel, separate=separate, stats=stats)
                times.append(time.perf_counter() - t0)
            row = {"case": f"{name}{' separate' if separate else ''}", "points": p, "lines": ln,
                   "seconds": statistics.median(times), "triangles": int(len(m.triangles)),
                   "vertices": int(len(m.vertices)), "voxel": m.voxel, **stats}
            rows.append(row)
            log(row)
    return rows


def _fmt_mesh(r) -> str:
    phases = ", ".join(f"{k} {v:.0f}" for k, v in r["ms"].items())
    return (f"{r['case']:<40} {r['seconds'] * 1e3:9.1f} ms  {r['triangles']:>9,} triangles  voxel {r['voxel']:.4f}  "
            f"{r['blocks']:>7,} blocks  {r['cells']:>9,} surface cells  ({phases} ms)")


# --- the first render on a machine ----------------------------------------------------------------
FIRST_RENDER = (640, 360, 5, 2)  # width, height, points, lines: the paper's mixed scene


def first_render_child(device: str = "cpu", lit: bool = False):
    """What the timed process does: import, start Warp, render one frame (lit: by two lights
    with shadows), read it back."""
    width, height, n_points, n_lines = FIRST_RENDER
    scene = generate_scene(n_points, n_lines, width, height)
    result = Renderer(device).render(with_two_lights(scene) if lit else scene)
    assert result.rgba.shape == (height, width, 4)


def _timed_first_render(cache: str, prebuilt_dir: str | None, device: str = "cpu",
                        lit: bool = False) -> tuple[float, int]:
    """(seconds, modules compiled) of a fresh process's first render with an empty kernel cache."""
    import os
    import subprocess

    from .prebuilt import package_name

    env = dict(os.environ, SKELETON_BLOBS_KERNEL_CACHE=cache, SKELETON_BLOBS_PREBUILT=prebuilt_dir or "none")
    env.pop("WARP_CACHE_PATH", None)
    code = (f"import sys; sys.path[:0] = {sys.path!r}; "
            f"from {package_name()}.backend.bench import first_render_child; first_render_child({device!r}, {lit!r})")
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"the first-render process failed:\n{done.stderr.strip()[-2000:]}")
    compiled = sum(1 for dirpath, _, names in os.walk(cache) for n in names if n.endswith((".cpp", ".cu")))
    return seconds, compiled


def first_render(repeats: int = 3, log=print, device: str = "cpu") -> list:
    """The first render at 640x360 on `device` (the CPU unless asked) in a fresh process with an
    empty kernel cache: with the kernels the package ships (or, when it ships none, those built
    here first: the CPU objects, or on CUDA a CUBIN for this GPU's architecture) and without them
    (Warp compiles every module). Medians over `repeats` processes of each."""
    import os
    import shutil
    import tempfile

    from . import prebuilt, prebuilt_build
    from .device import resolve_device, warp

    wp = warp()
    work = tempfile.mkdtemp(prefix="skeleton_blobs_first_render_")
    try:
        where, files = prebuilt.describe(wp)
        source = "shipped with the package"
        if not files:  # none shipped: build what this device loads, as the extension would ship it
            if device == "cpu":
                where = prebuilt_build.build(os.path.join(work, "prebuilt"), cpu=True, ptx_arch=None, cubin_archs=(),
                                             log=lambda m: None)
                source = "the CPU kernels, built for this measurement"
            else:
                arch = int(wp.get_device(resolve_device(device)).arch)
                log({"note": f"no shipped kernels: compiling a CUBIN for sm_{arch} first (a minute or two)"})
                where = prebuilt_build.build(os.path.join(work, "prebuilt"), cpu=False, ptx_arch=None,
                                             cubin_archs=(arch,), log=lambda m: None)
                source = f"a CUBIN for sm_{arch}, built for this measurement"
        shipped_dir = str(where.parent)
        rows = []
        for label, pdir in (("compile", None), ("shipped kernels", shipped_dir)):
            runs = []
            for i in range(repeats):
                cache = os.path.join(work, f"cache-{label[0]}{i}")
                runs.append(_timed_first_render(cache, pdir, device))
                shutil.rmtree(cache, ignore_errors=True)
            width, height, p, ln = FIRST_RENDER
            row = {"case": f"first render {width}x{height} {device} ({label})", "width": width, "height": height,
                   "points": p, "lines": ln, "seconds": statistics.median(r[0] for r in runs),
                   "runs_s": [round(r[0], 3) for r in runs], "modules_compiled": max(r[1] for r in runs)}
            if pdir:
                row["kernels"] = source
            rows.append(row)
            log(row)
        rows[1]["speedup"] = rows[0]["seconds"] / rows[1]["seconds"]
        return rows
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _fmt_first(r) -> str:
    if "note" in r:
        return r["note"]
    extra = f", {r['kernels']}" if "kernels" in r else ""
    return (f"{r['case']:<40} {r['seconds']:6.2f} s median of {len(r['runs_s'])} "
            f"({', '.join(f'{s:.2f}' for s in r['runs_s'])}); modules compiled: {r['modules_compiled']}{extra}")


def main(device="auto", quick=False, out=None, plot_path=None, plot=None, log=None, only=None, frames=None,
         repeats=None, naive_budget=None, build=None, first=False, meshes=False, prepare="auto",
         dilation=None, dynamics=False) -> int:
    plot_path = plot_path or plot
    if dynamics:  # only the dynamics cases
        where = f"CPU {cpu_name()}" if device == "cpu" else hardware(Renderer(device))
        print(f"# skeleton_blobs bench: dynamics on {where}", flush=True)
        rows = dynamics_cases(device, log=lambda r: print(_fmt_dynamics(r), flush=True), only=only)
        if out:
            with open(out, "w") as fh:
                json.dump({"hardware": where, "rows": rows}, fh, indent=1)
        return 0
    if meshes:  # only the mesh cases
        renderer = Renderer(device)
        print(f"# skeleton_blobs bench: meshes on {hardware(renderer)}", flush=True)
        rows = mesh_cases(renderer, repeats or 3, log=lambda r: print(_fmt_mesh(r), flush=True), only=only)
        if out:
            with open(out, "w") as fh:
                json.dump({"hardware": hardware(renderer), "rows": rows}, fh, indent=1)
        return 0
    if first:  # only the first render of a fresh process (the CPU unless a device is named)
        import os

        dev = "cpu" if device in (None, "auto") else device
        where = f"CPU {cpu_name()}, {os.cpu_count()} cores"
        if dev != "cpu":
            where = hardware(Renderer(dev))
        print(f"# skeleton_blobs bench: first render, {where}", flush=True)
        rows = first_render(repeats or 3, log=lambda r: print(_fmt_first(r), flush=True), device=dev)
        print(f"shipped kernels: x{rows[1]['speedup']:.1f} faster first render")
        if out:
            with open(out, "w") as fh:
                json.dump({"hardware": where, "rows": rows}, fh, indent=1)
        return 0
    renderer = Renderer(device, tuning=RenderTuning(tile_dilation=dilation,
                                                    device_frames={"auto": None, "device": True,
                                                                   "host": False}[prepare or "auto"]))
    from . import kernels

    if build:  # another build of the render kernel (kernels.render_kernel_build), for tuning on a GPU
        renderer.frame_build = build
    elif renderer.device != "cpu":
        build = kernels.CUDA_RENDER_BUILD
    log = log or (lambda r: print(_fmt_row(r), flush=True))
    print(f"# skeleton_blobs bench on {hardware(renderer)}, {'quick' if quick else 'full'} set"
          + (f", render kernel build {build}" if build else "")
          + (f", preparation on the {prepare}" if prepare not in (None, "auto") else "")
          + (f", tile dilation {dilation[0]}x{dilation[1]}" if dilation else ""), flush=True)
    frames = frames or 3
    repeats = repeats or (3 if quick else 5)
    budget = naive_budget or (20.0 if quick else (60.0 if renderer.device.startswith("cuda") else 120.0))
    selected = [c for c in cases(quick) if not only or any(_matches(o, c[0]) for o in only)]
    rows = [run_case(renderer, *case[:5], frames, repeats, budget, log, *case[5:]) for case in selected]
    plain = {r["case"]: r for r in rows}
    for r in rows:  # what a lens, or lights and shadows, cost against the same plain frame
        # against the case one variant less (the lit frame for a lit textured one), else the plain one
        base = (plain.get(r["case"].rsplit(",", 1)[0]) or plain.get(r["case"].split(",")[0])) if "," in r["case"] \
            else None
        if base is not None:
            r["kernel_vs_plain"] = r["kernel_ms"] / base["kernel_ms"]
            r["end_to_end_vs_plain"] = r["end_to_end_ms"] / base["end_to_end_ms"]
            print(f"{r['case']}: kernel x{r['kernel_vs_plain']:.2f}, end to end x{r['end_to_end_vs_plain']:.2f} "
                  "the plain frame's", flush=True)
    optics = []
    if not quick and (not only or any(_matches(o, "optics") for o in only)):
        optics = optics_cases(renderer, log=lambda r: print(_fmt_optics(r), flush=True))
    speedups = [r["speedup"] for r in rows if "speedup" in r]
    geo = math.exp(sum(math.log(s) for s in speedups) / len(speedups)) if speedups else float("nan")
    if out:
        with open(out, "w") as fh:
            json.dump({"hardware": hardware(renderer), "quick": quick, "prepare": prepare, "rows": rows,
                       "optics": optics,
                       "speedup_vs_naive": geo if math.isfinite(geo) else None}, fh, indent=1)
    if plot_path:
        plot_frame_times(rows, plot_path)
    print(f"speedup_vs_naive: {geo:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
