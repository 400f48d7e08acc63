"""The naive reference: the paper's algorithm ported literally (benchmark and tests).

Fixed-step marching from clip_start to clip_end with the dt and tol of docs/math.md section 6; at every sample
every object is evaluated and, for each, every other object through a dense pair table
(collision flag and pair parameters). No bounds, no grid, no skipping. Outputs depth and
owner only: the benchmark compares coverage, ownership and depth.
"""

import numpy as np
import warp as wp

from .kernels import (
    FAR,
    NO_HIT,
    CameraData,
    bisection_done,
    bulge_envelope,
    camera_ray,
    field_sq,
    lattice_index,
    scene_value,
    segment_dist2,
    segment_ndist2,
    term_sq,
    tile_pixel,
)
from .kernels.data import FAR_DIST2, MODULE_OPTIONS

wp.set_module_options(MODULE_OPTIONS)


@wp.struct
class NaiveData:
    n: int
    model: int
    iso: float
    c: float
    dt: float
    tol: float
    seg_a: wp.array(dtype=wp.vec3)
    seg_d: wp.array(dtype=wp.vec4)  # as SceneData's
    seg_w: wp.array(dtype=wp.vec2)
    tapered: int
    obj_seg: wp.array(dtype=wp.vec2i)
    obj_par: wp.array(dtype=wp.vec4)
    collides: wp.array(dtype=int)  # [i * n + j]: 1 if i and j collide
    pair: wp.array(dtype=wp.vec4)  # [i * n + j]: the pair's term coefficients (prepare.term_coefficients)


@wp.func
def naive_dist2(nd: NaiveData, i: int, p: wp.vec3):
    rng = nd.obj_seg[i]
    d2 = float(FAR_DIST2)
    for s in range(rng[0], rng[0] + rng[1]):
        if nd.tapered != 0:
            d2 = wp.min(d2, segment_ndist2(p, nd.seg_a[s], nd.seg_d[s], nd.seg_w[s]))
        else:
            d2 = wp.min(d2, segment_dist2(p, nd.seg_a[s], nd.seg_d[s]))
    return d2


@wp.func
def naive_eval(nd: NaiveData, p: wp.vec3):
    best = float(NO_HIT)
    owner = int(-1)
    for i in range(nd.n):
        di2 = naive_dist2(nd, i, p)
        fi = field_sq(nd.model, di2, nd.obj_par[i])
        gi = float(0.0)
        if fi > 0.0:
            gi = fi
            env = bulge_envelope(nd.iso, fi)
            for j in range(nd.n):
                if j != i and nd.collides[i * nd.n + j] != 0:
                    gi += term_sq(nd.model, nd.iso, nd.c, naive_dist2(nd, j, p), nd.obj_par[j], nd.pair[i * nd.n + j],
                                  env)
        vi = scene_value(gi, nd.iso, di2, nd.obj_par[i][3])
        if vi > best:
            best = vi
            owner = i
    return best, owner


@wp.kernel
def naive_kernel(nd: NaiveData, cam: CameraData, first_thread: int, depth: wp.array(dtype=float),
                 object_id: wp.array(dtype=int)):
    px, py = tile_pixel(first_thread + wp.tid(), cam.width, cam.tile_dx,
                        cam.tile_dy)  # the fast path's layout (a whole image)
    if px >= cam.width or py >= cam.height:
        return
    idx = py * cam.width + px
    o, d, t0, t1, cosv = camera_ray(cam, float(px) + 0.5, float(py) + 0.5)
    depth[idx] = FAR
    object_id[idx] = 0
    k_end = lattice_index(wp.floor((t1 - t0) / nd.dt))
    for k in range(k_end + 1):
        t = t0 + float(k) * nd.dt
        g, owner = naive_eval(nd, o + d * t)
        if g > 0.0:
            th = t
            if k > 0:
                lo = t - nd.dt
                hi = t
                while not bisection_done(lo, hi, nd.tol):
                    mid = 0.5 * (lo + hi)
                    gm, om = naive_eval(nd, o + d * mid)
                    if gm > 0.0:
                        hi = mid
                        owner = om
                    else:
                        lo = mid
                th = 0.5 * (lo + hi)
            depth[idx] = th * cosv
            object_id[idx] = owner + 1
            return


def naive_data(frame, device):
    """NaiveData from a prepared Frame: the same objects and pair parameters, densely."""
    n = frame.num_objects
    nd = NaiveData()
    nd.n = n
    nd.model, nd.iso, nd.c, nd.dt, nd.tol = frame.model, frame.iso, frame.c, frame.dt, frame.tol
    collides = np.zeros(max(n, 1) * max(n, 1), np.int32)
    table = np.zeros((max(n, 1) * max(n, 1), 4), np.float32)
    for i in range(n):
        first, count = frame.obj_nbr[i]
        for e in range(first, first + count):
            j = frame.nbr_obj[e]
            collides[i * n + j] = 1
            table[i * n + j] = frame.nbr_coef[e]
    pad = lambda a, w: a if len(a) else np.zeros((1, w), a.dtype)  # noqa: E731
    nd.seg_a = wp.array(pad(frame.seg_a, 3), dtype=wp.vec3, device=device)
    nd.seg_d = wp.array(pad(frame.seg_d, 4), dtype=wp.vec4, device=device)
    nd.seg_w = wp.array(pad(frame.seg_w, 2), dtype=wp.vec2, device=device)
    nd.tapered = int(bool(frame.tapered))
    nd.obj_seg = wp.array(pad(frame.obj_seg, 2), dtype=wp.vec2i, device=device)
    nd.obj_par = wp.array(pad(frame.obj_par, 4), dtype=wp.vec4, device=device)
    nd.collides = wp.array(collides, dtype=int, device=device)
    nd.pair = wp.array(table, dtype=wp.vec4, device=device)
    return nd
