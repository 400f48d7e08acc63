"""The fused frame kernel, its CUDA builds, the tile layout of its threads, and the point
queries the tests use."""

import warp as wp

from .data import FAR, MODULE_OPTIONS, CameraData, SceneData
from .fields import deformed_field_gradient, owner_field
from .shade import sample_ray, pixel_jitter, shade, surface_normal
from .trace import eval_scene, trace

wp.set_module_options(MODULE_OPTIONS)


TILE_W = 8  # a warp of 32 threads takes an 8x4 tile of pixels: neighbouring rays march together
TILE_H = 4


@wp.func
def tile_pixel(t: int, width: int):
    """Pixel (x, y) of thread t: threads go tile by tile, tiles row by row (x may pass the width)."""
    tiles_x = (width + TILE_W - 1) / TILE_W
    tile = t / (TILE_W * TILE_H)
    lane = t - tile * (TILE_W * TILE_H)
    return (tile % tiles_x) * TILE_W + lane % TILE_W, (tile / tiles_x) * TILE_H + lane / TILE_W


# --- the fused frame kernel -----------------------------------------------------------------

# CUDA register cap of the render kernel: measured on an H200 and an H100 (BENCHMARKS.md); a cap lets more warps stay resident, which these latency-bound rays need more
# than registers
RENDER_MAX_REGISTERS = 128
# The build of render_kernel the Renderer launches on CUDA (render_kernel_build): the cap above
# and fast math (approximate division and square root, denormals flushed), 1.4-2.1x faster on the
# H100; it moves a few grazing pixels in a million, within the CPU-against-CUDA agreement. "128"
# is the same cap with IEEE arithmetic. The CPU ignores both (it runs render_kernel as is).
CUDA_RENDER_BUILD = "128f"


def build_options(spec: str) -> dict:
    """wp.kernel's options for a build spec of the frame kernel: a CUDA register cap (255: none)
    with optional suffixes, s for spilling to shared memory and f for fast math ("255", "96s",
    "128f"). Each build is a module of its own, so that loading this module compiles none of
    them, and builds the renderer does not launch are never compiled."""
    return {"cuda_max_registers": int(spec.rstrip("sf")), "enable_backward": False, "module": "unique",
            "enable_cuda_smem_spilling": ("s" in spec) or None,
            "module_options": {**MODULE_OPTIONS, "fast_math": True} if "f" in spec else dict(MODULE_OPTIONS)}



@wp.kernel(**build_options(str(RENDER_MAX_REGISTERS)))
def render_kernel(
    sd: SceneData,
    cam: CameraData,
    samples: int,
    seed: int,
    bottom_up: int,
    first_thread: int,
    rgba: wp.array(dtype=wp.vec4),
    depth: wp.array(dtype=float),
    normal: wp.array(dtype=wp.vec3),
    object_id: wp.array(dtype=int),
):
    """The frame (or the window of it that cam names): every pixel's samples traced and shaded,
    into the four outputs. A pixel's rays and jitter are those of the whole image's pixel."""
    wx, wy = tile_pixel(first_thread + wp.tid(), cam.width)
    if wx >= cam.width or wy >= cam.height:
        return
    px = wx + cam.x0
    py = wy + cam.y0
    rx, ry = pixel_jitter(seed, py * cam.image_width + px)
    out = wy * cam.width + wx
    if bottom_up != 0:  # Blender's row order: the output row of window row wy
        out = (cam.height - 1 - wy) * cam.width + wx
    color = wp.vec3(0.0, 0.0, 0.0)
    cover = float(0.0)
    depth[out] = FAR
    normal[out] = wp.vec3(0.0, 0.0, 0.0)
    object_id[out] = 0
    for s in range(samples):
        o, d, t0, t1, cosv = sample_ray(cam, px, py, s, rx, ry)
        t, owner = trace(sd, o, d, t0, t1)
        if owner >= 0:
            p = o + d * t
            n = surface_normal(sd, owner, p)
            if sd.obj_holdout[owner] == 0:
                color += shade(n, -d, sd.obj_color[owner], cam.inv_view)
                cover += 1.0
            if s == 0:
                depth[out] = t * cosv
                normal[out] = n
                object_id[out] = owner + 1
        else:
            color += wp.vec3(cam.background[0], cam.background[1], cam.background[2])
            cover += cam.background[3]
    inv = 1.0 / float(samples)
    rgba[out] = wp.vec4(color[0] * inv, color[1] * inv, color[2] * inv, cover * inv)


_builds = {}


def render_kernel_build(spec: str):
    """The frame kernel a build spec names (build_options): "built" for render_kernel as
    decorated (the CPU's, and the IEEE build with the default cap), else a build of the same
    function. One kernel (and module) per spec and process."""
    if spec in ("", "built", "none"):
        return render_kernel
    if spec not in _builds:
        _builds[spec] = wp.kernel(render_kernel.func, **build_options(spec))
    return _builds[spec]


@wp.kernel
def field_kernel(sd: SceneData, points: wp.array(dtype=wp.vec3), g_out: wp.array(dtype=float),
                 owner_out: wp.array(dtype=int)):
    """G and its owner at arbitrary points (tests and tools)."""
    tid = wp.tid()
    g, owner = eval_scene(sd, points[tid])
    g_out[tid] = g
    owner_out[tid] = owner


@wp.kernel
def object_field_kernel(sd: SceneData, obj: int, points: wp.array(dtype=wp.vec3), g_out: wp.array(dtype=float)):
    """g_obj (deformed field of one object) at arbitrary points."""
    tid = wp.tid()
    g_out[tid] = owner_field(sd, obj, points[tid])


@wp.kernel
def gradient_kernel(sd: SceneData, obj: int, points: wp.array(dtype=wp.vec3), g_out: wp.array(dtype=wp.vec3)):
    """The analytic gradient of g_obj at arbitrary points."""
    tid = wp.tid()
    g_out[tid] = deformed_field_gradient(sd, obj, points[tid])


@wp.kernel
def volume_kernel(sd: SceneData, blobs: wp.array(dtype=int), lo: wp.array(dtype=wp.vec3), size: wp.array(dtype=wp.vec3),
                  n: int, seed: int, counts: wp.array(dtype=int)):
    """Stratified samples of the boxes of the blobs listed (n^3 cells, one jittered point each):
    counts[b] is how many lie in blob blobs[b], the part of the union it owns (docs/math.md 5.1)."""
    tid = wp.tid()
    per = n * n * n
    b = tid / per
    c = tid - b * per
    iz = c / (n * n)
    iy = (c - iz * n * n) / n
    ix = c - iz * n * n - iy * n
    state = wp.rand_init(seed, tid)
    q = wp.vec3(float(ix) + wp.randf(state), float(iy) + wp.randf(state), float(iz) + wp.randf(state)) / float(n)
    s = size[b]
    p = lo[b] + wp.vec3(q[0] * s[0], q[1] * s[1], q[2] * s[2])
    g, owner = eval_scene(sd, p)
    if g > 0.0 and owner == blobs[b]:
        wp.atomic_add(counts, b, 1)
