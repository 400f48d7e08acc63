"""The fused frame kernel, its CUDA builds and the tile layout of its threads."""

import warp as wp

from .data import (
    FAR,
    FLAG_HOLDOUT,
    MESH_HOLDOUT,
    MESH_NO_CAMERA,
    MODULE_OPTIONS,
    CameraData,
    MeshData,
    SceneData,
    ShadeData,
)
from .march import trace, trace_exact, trace_lattice
from .shade import lens_jitter, pixel_jitter, sample_ray, sample_window, shade, surface_normal

wp.set_module_options(MODULE_OPTIONS)


MAX_TRANSPARENT = wp.constant(8)  # surfaces a camera ray passes through, as Cycles' Transparent bounces default
MESH_SKIP = wp.constant(1.0e-5)  # past a partly transparent triangle, relative to its distance (at least 1)
TILE_W = 8  # a warp of 32 threads takes an 8x4 tile of pixels: neighbouring rays march together
TILE_H = 4


@wp.func
def tile_pixel(t: int, width: int, dx: int, dy: int):
    """Pixel (x, y) of thread t (x or y may pass the image). Threads go in blocks of
    (TILE_W dx) x (TILE_H dy) pixels, blocks row by row, dx x dy the tile dilation: warp (wx, wy)
    of a block takes the block's pixels whose offsets are wx mod dx and wy mod dy, its lanes dx
    and dy pixels apart. With 1 x 1 that is a plain 8x4 tile; a dilated tile spreads a cluster
    of slow rays (a contact seam) over dx dy warps instead of keeping it in one."""
    per_block = TILE_W * TILE_H * dx * dy
    blocks_x = (width + TILE_W * dx - 1) / (TILE_W * dx)
    block = t / per_block
    r = t - block * per_block
    warp = r / (TILE_W * TILE_H)
    lane = r - warp * (TILE_W * TILE_H)
    x = (block % blocks_x) * (TILE_W * dx) + (lane % TILE_W) * dx + warp % dx
    y = (block / blocks_x) * (TILE_H * dy) + (lane / TILE_W) * dy + warp / dx
    return x, y


# --- the fused frame kernel -----------------------------------------------------------------

# CUDA register cap of the render kernel: measured on an H200 and an H100 (BENCHMARKS.md); a cap
# lets more warps stay resident, which these latency-bound rays need more than registers
RENDER_MAX_REGISTERS = 128
# The build of the frame kernels the Renderer launches on CUDA (render_kernel_build): the cap above
# and fast math (approximate division and square root, denormals flushed), 1.4-2.1x faster on the
# H100; it moves a few grazing pixels in a million, within the CPU-against-CUDA agreement. "128"
# is the same cap with IEEE arithmetic. The CPU ignores both (it runs render_kernel() as is).
CUDA_RENDER_BUILD = "128f"


def build_options(spec: str) -> dict:
    """wp.kernel's options for a build spec of the frame kernel: a CUDA register cap (255: none)
    with optional suffixes, s for spilling to shared memory and f for fast math ("255", "96s",
    "128f"). Each build is a module of its own, so that loading this module compiles none of
    them, and builds the renderer does not launch are never compiled."""
    return {"cuda_max_registers": int(spec.rstrip("sf")), "enable_backward": False, "module": "unique",
            "enable_cuda_smem_spilling": ("s" in spec) or None,
            "module_options": {**MODULE_OPTIONS, "fast_math": True} if "f" in spec else dict(MODULE_OPTIONS)}



@wp.func
def trace_before(sd: SceneData, o: wp.vec3, d: wp.vec3, t0: float, t1: float, tm: float, inst: int):
    """The blobs' first hit (t, owner) on [t0, t1] in front of a mesh hit at tm (instance inst;
    -1 for none): marched one step past tm, so that a blob surface between the last lattice point
    before the triangle and the triangle is still found (owner -1 where the mesh is nearer)."""
    if inst < 0:
        return trace(sd, o, d, t0, t1)
    t, owner = trace(sd, o, d, t0, wp.min(t1, tm + sd.dt))
    if owner >= 0 and t > tm:
        owner = -1
    return t, owner


def _frame_function(lit: bool, full: bool, exact: bool | None = None):
    """The frame kernel's function: lit by the scene's lights and world (`lit`, shade_lit) or by
    the studio key and fill (shade); `full`, with the scene's meshes, the materials' programs and
    the surfaces they make transparent, or without (plain: opaque blobs, one surface a ray); and
    its camera and shadow rays marched as the scene says (SceneData.exact, `exact` None) or by one
    marcher, the paper's lattice (False) or exact marching (True). Each is its own code (wp.static): a
    plain frame carries none of the programs' and meshes' code, nor the other marcher's, which on
    a GPU cost registers (spilled to local memory) and time where no scene uses them. A plain
    frame's arithmetic is the full one's where there are no meshes or programs, so both draw the
    same picture. The lights' functions are imported (and defined) only for the lit one, the
    meshes' and the programs' only for the full one."""
    camera_trace = trace if exact is None else (trace_exact if exact else trace_lattice)
    shade_lit = mesh_eps = None
    trace_meshes = mesh_hit = mesh_look = trace_exit = None
    blob_program = mesh_program = program_footprint = run_blob_program = run_mesh_program = None
    if lit:
        from .light import mesh_eps, shade_lit_for

        shade_lit = shade_lit_for(exact)  # shadow rays: as the camera's
    if full:
        from .meshes import mesh_hit, mesh_look, trace_meshes
        from .shaders import blob_program, mesh_program, program_footprint, run_blob_program, run_mesh_program
        from .trace import trace_exit

    def render_kernel(
        sd: SceneData,
        cam: CameraData,
        sh: ShadeData,
        ms: MeshData,
        samples: int,
        first_sample: int,
        seed: int,
        bottom_up: int,
        first_thread: int,
        rgba: wp.array(dtype=wp.vec4),
        depth: wp.array(dtype=float),
        normal: wp.array(dtype=wp.vec3),
        object_id: wp.array(dtype=int),
    ):
        """The frame (or the window of it that cam names): every pixel's samples first_sample ..
        first_sample + samples - 1 traced and shaded, into the four outputs (the colour their mean;
        the data passes are sample 0's, or with a lens the pinhole's, written by the launch that has
        sample 0). A pixel's rays and jitter are those of the whole image's pixel."""
        wx, wy = tile_pixel(first_thread + wp.tid(), cam.width, cam.tile_dx, cam.tile_dy)
        if wx >= cam.width or wy >= cam.height:
            return
        px = wx + cam.x0
        py = wy + cam.y0
        rx, ry = pixel_jitter(seed, py * cam.image_width + px)
        lx = float(0.0)
        ly = float(0.0)
        if cam.aperture > 0.0:
            lx, ly = lens_jitter(seed, py * cam.image_width + px)
        out = wy * cam.width + wx
        if bottom_up != 0:  # Blender's row order: the output row of window row wy
            out = (cam.height - 1 - wy) * cam.width + wx
        color = wp.vec3(0.0, 0.0, 0.0)
        cover = float(0.0)
        depth[out] = FAR
        normal[out] = wp.vec3(0.0, 0.0, 0.0)
        object_id[out] = 0
        # through a lens the data passes are the pinhole's: one more ray first (k = -1), for them only
        pinhole = int(0)
        if cam.aperture > 0.0 and first_sample == 0:
            pinhole = 1
        for k in range(first_sample - pinhole, first_sample + samples):
            s = wp.max(k, 0)
            o, d, t0, t1, cosv = sample_ray(cam, px, py, s, rx, ry, lx, ly, wp.where(k >= 0, 1, 0))
            if t0 > t1:  # no ray leaves there (a fisheye's corner): opaque black, as in Cycles
                if k >= 0:
                    cover += 1.0
                continue
            # surface after surface while they let light through (docs/math.md 15: transparency)
            through = float(1.0)  # of the light from behind the surfaces so far
            ta = t0
            inside = int(-1)  # the partly transparent blob the ray is in
            entering = int(-1)  # the blob it enters where it left the last one (their contact)
            passes = int(0)  # the data passes written (by the first surface at least half opaque)
            layer = int(0)
            while layer <= MAX_TRANSPARENT:
                layer += 1
                tm = t1
                inst = int(-1)
                face = int(0)
                fu = float(0.0)
                fv = float(0.0)
                t = t1
                owner = int(-1)
                leaving = int(0)
                if wp.static(full):
                    # the scene's meshes first: the blobs are marched only up to the nearest triangle
                    tm, inst, face, fu, fv = trace_meshes(ms, o, d, ta, t1, MESH_NO_CAMERA)
                    t = tm
                    if entering >= 0:
                        t = ta
                        owner = entering
                        inst = -1
                        entering = -1
                    elif inside >= 0:
                        te, after = trace_exit(sd, o, d, ta, wp.where(inst >= 0, tm, t1), inside)
                        if after != -2:  # it leaves the blob before the mesh
                            t = te
                            owner = inside
                            leaving = 1
                            entering = after
                            inside = -1
                            inst = -1
                    else:
                        t, owner = trace_before(sd, o, d, ta, t1, tm, inst)
                else:
                    t, owner = wp.static(camera_trace)(sd, o, d, ta, t1)
                if owner < 0 and inst < 0:  # the background, through the surfaces before it
                    if k >= 0:
                        color += wp.vec3(cam.background[0], cam.background[1], cam.background[2]) * through
                        cover += cam.background[3] * through
                    break
                # the hit, a blob's or a mesh's: where, its normals, its look and texture coordinates
                p = wp.vec3(0.0, 0.0, 0.0)
                n = wp.vec3(0.0, 0.0, 0.0)
                origin = wp.vec3(0.0, 0.0, 0.0)
                base = wp.vec3(0.0, 0.0, 0.0)
                surface = wp.vec3(0.0, 0.0, 0.0)
                held = int(0)
                hit_t = tm
                hit_id = int(0)
                prog = int(-1)
                ng = wp.vec3(0.0, 0.0, 0.0)
                if owner >= 0:
                    p = o + d * t
                    n = surface_normal(sd, owner, p)
                    if leaving != 0:  # the blob's far side, seen from within
                        n = -n
                    held = sd.obj_flags[owner] & FLAG_HOLDOUT
                    base = sd.obj_color[owner]
                    if wp.static(lit):
                        surface = sh.obj_mat[owner]
                        origin = p + n * sh.shadow_eps
                    if wp.static(full):
                        prog = blob_program(sh, owner)
                    hit_t = t
                    hit_id = owner + 1
                else:
                    if wp.static(full):
                        p = o + d * tm
                        n, ng = mesh_hit(ms, inst, face, fu, fv, d)
                        held = ms.inst_flags[inst] & MESH_HOLDOUT
                        look = mesh_look(ms, inst, face)
                        base = ms.look_color[look]
                        surface = ms.look_mat[look]
                        if wp.static(lit):
                            origin = p + ng * mesh_eps(sh, p)
                        prog = mesh_program(sh, ms, look)
                        hit_id = -(ms.inst_index[inst] + 1)
                weight = float(1.0)
                passed = float(0.0)  # of the light from behind, let through
                if held == 0:
                    emit = wp.vec3(0.0, 0.0, 0.0)
                    if wp.static(full):
                        if prog >= 0:  # the material's program: its colours, its normal (a Bump's), its opacity
                            window = sample_window(cam, px, py, s, rx, ry)
                            if owner >= 0:
                                base, surface, emit, n, weight, passed = run_blob_program(
                                    sd, sh, cam, prog, owner, p, n, -d, program_footprint(sh, cam, prog, px, py, t),
                                    window, base, surface)
                            else:
                                base, surface, emit, n, weight, passed = run_mesh_program(
                                    ms, sh, cam, prog, inst, face, fu, fv, p, n, ng, -d,
                                    program_footprint(sh, cam, prog, px, py, tm), window, base, surface)
                    if k >= 0:
                        if wp.static(lit):
                            color += shade_lit(sd, ms, sh, base, surface, p, n, origin, -d, s, seed,
                                               py * cam.image_width + px) * (weight * through)
                        else:
                            color += shade(n, -d, base, cam.inv_view) * (weight * through)
                        color += emit * (weight * through)
                if (k < 0 or (k == 0 and cam.aperture == 0.0)) and passes == 0 and passed <= 0.5:
                    depth[out] = hit_t * cosv
                    normal[out] = n
                    object_id[out] = hit_id
                    passes = 1
                if held != 0:  # a holdout: nothing from behind it, and transparent in the film
                    break
                through = through * passed
                if wp.static(not full):  # a plain frame's surfaces are opaque
                    break
                if through <= 0.0:
                    break
                # on past this surface: into the blob, out of it, or past the triangle
                if owner >= 0:
                    ta = t
                    if leaving == 0:
                        inside = owner
                else:
                    ta = tm + MESH_SKIP * wp.max(1.0, tm)
            # the surfaces' opacity (past the last surface allowed the light is lost, as a holdout's)
            if k >= 0:
                cover += 1.0 - through
        inv = 1.0 / float(samples)
        rgba[out] = wp.vec4(color[0] * inv, color[1] * inv, color[2] * inv, cover * inv)

    return render_kernel


_defined = {}  # (lit, full, marcher): the frame kernel, defined at its first use (render_kernel)


def _frame_key(lit, full, exact):
    """(lit, full, marcher) of a frame kernel: a full one always takes the scene's marcher (None)."""
    return bool(lit), bool(full), None if full or exact is None else bool(exact)


def render_kernel(lit: bool = False, full: bool = False, exact: bool | None = None):
    """The frame kernel, lit or studio, full or plain, with the scene's marcher or one
    (_frame_function; a full one always the scene's), as built for the CPU (and the IEEE build with
    the default cap on CUDA), defined at its first use: a studio frame never imports the lights'
    code, and a plain one never parses the programs' into a kernel."""
    key = _frame_key(lit, full, exact)
    if key not in _defined:
        _defined[key] = wp.kernel(_frame_function(*key), **build_options(str(RENDER_MAX_REGISTERS)))
    return _defined[key]


@wp.kernel
def accumulate_kernel(acc: wp.array(dtype=wp.vec4), add: wp.array(dtype=wp.vec4), weight: float, first: int):
    """acc = (acc if not first) + weight add: a motion blurred frame's steps summed on the device."""
    i = wp.tid()
    if first != 0:
        acc[i] = add[i] * weight
    else:
        acc[i] = acc[i] + add[i] * weight


_builds = {}


def render_kernel_build(spec: str, lit: bool = False, full: bool = False, exact: bool | None = None):
    """The frame kernel a build spec names (build_options), studio or lit, plain or full, paper or
    exact (render_kernel): "built" for render_kernel(lit, full, exact) as built here (the CPU's,
    and the IEEE build with the default cap), else a build of the same function. One kernel (and
    module) per spec and process."""
    built = render_kernel(lit, full, exact)
    if spec in ("", "built", "none"):
        return built
    key = (spec, *_frame_key(lit, full, exact))
    if key not in _builds:
        _builds[key] = wp.kernel(built.func, **build_options(spec))
    return _builds[key]
