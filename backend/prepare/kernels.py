"""The Warp kernels of the whole preparation on the device (device.py launches them): segments,
pair keys and their smallest distances, compressions, neighbour entries, bounds, boxes and the
reductions that size the grid. Each does prepare.host's arithmetic in its order and precision."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernels.data import MODULE_OPTIONS
from ..parameters import MODEL_ID

wp.set_module_options(MODULE_OPTIONS)

DUAL = wp.constant(MODEL_ID["dual_layer"])
SCALED = wp.constant(MODEL_ID["single_layer_scaled"])

def reduce_chunk(n: int) -> int:
    """Elements per thread of a reduction's first level: about sqrt(n), so that neither level's
    serial loop is long (a GPU thread's loop is slow), and at least 256."""
    return max(256, int(np.sqrt(n)) + 1)

BIG = wp.constant(1.0e300)


# --- 1. segments ----------------------------------------------------------------------------

@wp.kernel
def segment_count_kernel(point_counts: wp.array(dtype=int), cyclic: wp.array(dtype=int),
                         count: wp.array(dtype=int)):
    """prepare._segment_point_indices' counts: one segment for a point, n - 1 for a line, n when
    it is closed (n > 2)."""
    i = wp.tid()
    n = point_counts[i]
    c = n - 1
    if n == 1:
        c = 1
    elif cyclic[i] != 0 and n > 2:
        c = n
    count[i] = c


@wp.kernel
def segments_kernel(points: wp.array(dtype=wp.vec3d), point_counts: wp.array(dtype=int),
                    first_point: wp.array(dtype=int), seg_start: wp.array(dtype=int),
                    seg_count: wp.array(dtype=int), rho: wp.array(dtype=wp.float64), obj_seg: wp.array(dtype=wp.vec2i),
                    seg_a: wp.array(dtype=wp.vec3d), seg_b: wp.array(dtype=wp.vec3d), owner: wp.array(dtype=int),
                    box_lo: wp.array(dtype=wp.vec3), box_hi: wp.array(dtype=wp.vec3),
                    seg_a32: wp.array(dtype=wp.vec3), seg_d: wp.array(dtype=wp.vec4), seg_w: wp.array(dtype=wp.vec2)):
    """Object i's segments (a to the next point, the last of a closed line back to the first, a
    point to itself), their float32 forms (prepare.segment_directions) and their boxes grown by
    rho_i, in float32 rounded outwards for the BVH; its first segment and their count."""
    i = wp.tid()
    n = point_counts[i]
    p0 = first_point[i]
    s0 = seg_start[i]
    obj_seg[i] = wp.vec2i(s0, seg_count[i])
    r = rho[i]
    grow = wp.vec3d(r, r, r)
    for k in range(seg_count[i]):
        nb = k + 1
        if n == 1 or nb >= n:
            nb = 0
        a = points[p0 + k]
        b = points[p0 + nb]
        s = s0 + k
        seg_a[s] = a
        seg_b[s] = b
        owner[s] = i
        lo = wp.min(a, b) - grow
        hi = wp.max(a, b) + grow
        m = wp.max(wp.max(wp.abs(lo)), wp.max(wp.abs(hi)))
        pad = wp.float64(1.0e-6) * m + wp.float64(1.0e-30)
        padv = wp.vec3d(pad, pad, pad)
        box_lo[s] = wp.vec3(lo - padv)
        box_hi[s] = wp.vec3(hi + padv)
        a32 = wp.vec3(a)
        ab = wp.vec3(b) - a32
        den = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
        inv = float(0.0)
        if den > 0.0:
            inv = 1.0 / den
        seg_a32[s] = a32
        seg_d[s] = wp.vec4(ab[0], ab[1], ab[2], inv)
        seg_w[s] = wp.vec2(1.0, 0.0)


# --- 2. object pairs --------------------------------------------------------------------------

@wp.kernel
def hit_keys_kernel(hits: wp.array(dtype=wp.vec2i), owner: wp.array(dtype=int), n: wp.int64,
                    keys: wp.array(dtype=wp.int64), vals: wp.array(dtype=int)):
    """Each segment pair's object pair as one key, i * N + j (segments are in object order, so the
    first segment's object is the smaller)."""
    h = wp.tid()
    s = hits[h]
    keys[h] = wp.int64(owner[s[0]]) * n + wp.int64(owner[s[1]])
    vals[h] = h


@wp.kernel
def key_starts_kernel(keys: wp.array(dtype=wp.int64), flag: wp.array(dtype=int)):
    e = wp.tid()
    f = int(1)
    if e > 0:
        if keys[e] == keys[e - 1]:
            f = 0
    flag[e] = f


@wp.kernel
def pair_min_kernel(keys: wp.array(dtype=wp.int64), vals: wp.array(dtype=int), dist: wp.array(dtype=wp.float64),
                    flag: wp.array(dtype=int), run: wp.array(dtype=int), total: int, n: wp.int64,
                    pair: wp.array(dtype=wp.vec2i), pair_d: wp.array(dtype=wp.float64)):
    """Each run of one key: the object pair and its smallest segment distance D."""
    e = wp.tid()
    if flag[e] == 1:
        d = dist[vals[e]]
        end = e + 1
        while end < total and flag[end] == 0:
            d = wp.min(d, dist[vals[end]])
            end += 1
        k = keys[e]
        p = run[e] - 1
        pair[p] = wp.vec2i(int(k / n), int(k % n))
        pair_d[p] = d


@wp.kernel
def compressions_kernel(pair: wp.array(dtype=wp.vec2i), pair_d: wp.array(dtype=wp.float64),
                        params: wp.array(dtype=wp.vec4d), model: int, n: wp.int64, n_pairs: int,
                        delta: wp.array(dtype=wp.vec2d), keys: wp.array(dtype=wp.int64), vals: wp.array(dtype=int),
                        nbr_count: wp.array(dtype=int)):
    """The overlap e = rho_i + rho_j - D and compressions delta_i, delta_j (fields.compressions);
    the pair's two neighbour entries, keyed owner * N + other."""
    p = wp.tid()
    ij = pair[p]
    pi = params[ij[0]]
    pj = params[ij[1]]
    ri = pi[3]
    rj = pj[3]
    e = ri + rj - pair_d[p]
    di = wp.float64(0.0)
    dj = wp.float64(0.0)
    if model == DUAL:
        di = e * pj[0] / (pi[0] + pj[0])
        dj = e * pi[0] / (pi[0] + pj[0])
    else:
        di = ri * e / (ri + rj)
        dj = rj * e / (ri + rj)
    delta[p] = wp.vec2d(wp.clamp(di, wp.float64(0.0), ri), wp.clamp(dj, wp.float64(0.0), rj))
    keys[p] = wp.int64(ij[0]) * n + wp.int64(ij[1])
    vals[p] = p
    keys[n_pairs + p] = wp.int64(ij[1]) * n + wp.int64(ij[0])
    vals[n_pairs + p] = n_pairs + p
    wp.atomic_add(nbr_count, ij[0], 1)
    wp.atomic_add(nbr_count, ij[1], 1)


@wp.struct
class Deform:
    """The deformation's constants as prepare reads them (scene.Deformation)."""

    model: int
    iso: wp.float64  # the scene's iso (1 for the dual layer)
    dfm_iso: wp.float64  # deformation.iso, which the scaled single layer's m' uses
    c: wp.float64
    m: wp.float64
    h: wp.float64
    kappa: wp.float64
    a: wp.float64
    w: wp.float64  # the dual layer's fixed bulge width, or 0: w_ratio r0
    w_ratio: wp.float64


@wp.kernel
def entries_kernel(vals: wp.array(dtype=int), pair: wp.array(dtype=wp.vec2i), delta: wp.array(dtype=wp.vec2d),
                   params: wp.array(dtype=wp.vec4d), obj_seg: wp.array(dtype=wp.vec2i), df: Deform, n_pairs: int,
                   nbr_obj: wp.array(dtype=int), nbr_par: wp.array(dtype=wp.vec2), nbr_sup: wp.array(dtype=wp.float64),
                   nbr_coef: wp.array(dtype=wp.vec4), nbr_seg: wp.array(dtype=wp.vec2i),
                   nbr_opar: wp.array(dtype=wp.vec4),
                   bad: wp.array(dtype=int)):
    """Entry e of the sorted neighbour list: the other object, the deformation parameters of the
    owner's bulge (dual a0, w; single layers h', m'), sup d_ij, the kernels' coefficients
    (prepare.term_coefficients, from the float32 parameters) and the other's obj_seg and obj_par."""
    e = wp.tid()
    v = vals[e]
    p = v
    if v >= n_pairs:
        p = v - n_pairs
    ij = pair[p]
    own = ij[0]
    oth = ij[1]
    dlt = delta[p][0]
    if v >= n_pairs:
        own = ij[1]
        oth = ij[0]
        dlt = delta[p][1]
    po = params[own]
    pt = params[oth]
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    par_a = df.h
    par_b = df.m
    if df.model == DUAL:
        par_a = df.a * po[0] * dlt
        par_b = df.w
        if df.w == zero:
            par_b = df.w_ratio * po[1]
    elif df.model == SCALED:
        sig = wp.clamp(dlt / (df.kappa * po[3]), zero, one)
        par_a = sig * df.h
        par_b = df.dfm_iso - sig * (df.dfm_iso - df.m)
    sup = zero
    if df.model == DUAL:
        sup = par_a + wp.float64(2.0) * pt[0] * par_b / wp.float64(27.0)
    else:
        sup = par_a + wp.float64(4.0) * (df.iso - par_b) / wp.float64(27.0)
    # the coefficients, from the parameters as float32 holds them
    a32 = wp.float32(par_a)
    b32 = wp.float32(par_b)
    a = wp.float64(a32)
    b = wp.float64(b32)
    coef = wp.vec4()
    if df.model == DUAL:
        k = pt[0]
        b3 = wp.pow(b, wp.float64(3.0))
        coef = wp.vec4(wp.float32(wp.float64(4.0) * (b * k - wp.float64(4.0) * a) / b3),
                       wp.float32(wp.float64(4.0) * (wp.float64(3.0) * a - b * k) / (b * b)),
                       wp.float32(wp.float64(4.0) * a / b3), b32)
    else:
        big_l = df.iso - b
        inv_l = zero
        if big_l > zero:
            inv_l = one / big_l
        coef = wp.vec4(a32, b32, wp.float32(one / (b - df.c)), wp.float32(inv_l))
    for q in range(4):
        if not wp.isfinite(coef[q]):
            bad[0] = 1
    nbr_obj[e] = oth
    nbr_par[e] = wp.vec2(a32, b32)
    nbr_sup[e] = sup
    nbr_coef[e] = coef
    nbr_seg[e] = obj_seg[oth]
    nbr_opar[e] = wp.vec4(wp.float32(pt[0]), wp.float32(pt[1]), wp.float32(pt[2]), wp.float32(pt[3]))


# --- 4. bounds -------------------------------------------------------------------------------

@wp.func
def dual_field(r: wp.float64, k: wp.float64, r0: wp.float64, big_r: wp.float64):
    """fields.dual_layer_field."""
    a = -k * (r0 - big_r) - wp.float64(2.0)
    b = k * r0 * (r0 - big_r) - big_r + wp.float64(3.0) * r0
    if r <= r0:
        return k * (r0 - r) + wp.float64(1.0)
    if r <= big_r:
        return (r - big_r) * (r - big_r) * (a * r + b) / wp.pow(r0 - big_r, wp.float64(3.0))
    return wp.float64(0.0)


@wp.kernel
def bounds_kernel(params: wp.array(dtype=wp.vec4d), obj_nbr_count: wp.array(dtype=int),
                  nbr_start: wp.array(dtype=int), nbr_sup: wp.array(dtype=wp.float64), model: int,
                  iso: wp.float64, growth: wp.float64, growth_rho: wp.float64,
                  obj_nbr: wp.array(dtype=wp.vec2i), bound: wp.array(dtype=wp.float64),
                  bound32: wp.array(dtype=float), obj_par: wp.array(dtype=wp.vec4), bad: wp.array(dtype=int)):
    """rho_i+ = f_i^-1(iso - sum of sup d_ij), grown against rounding (prepare.prepare, docs/math.md 6)."""
    i = wp.tid()
    first = nbr_start[i]
    count = obj_nbr_count[i]
    obj_nbr[i] = wp.vec2i(first, count)
    s = wp.float64(0.0)
    for e in range(first, first + count):
        s += nbr_sup[e]
    pr = params[i]
    k = pr[0]
    r0 = pr[1]
    support = pr[2]
    y = iso - s
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    b = zero
    if model == DUAL:
        if y <= zero:
            b = support
        elif y >= one:
            b = r0
        else:
            lo = r0
            hi = support
            for _ in range(80):  # fields.dual_layer_inverse's bisection
                mid = wp.float64(0.5) * (lo + hi)
                if dual_field(mid, k, r0, support) > y:
                    lo = mid
                else:
                    hi = mid
            b = hi
    else:
        b = k
        if y > zero:
            b = k / (y + one)
    b = wp.min(b * growth + growth_rho * pr[3], support)
    bound[i] = b
    bound32[i] = wp.float32(b)
    par = wp.vec4(wp.float32(k), wp.float32(r0), wp.float32(support), wp.float32(pr[3]))
    obj_par[i] = par
    for q in range(4):
        if not wp.isfinite(par[q]):
            bad[0] = 1
    if not wp.isfinite(wp.float32(b)):
        bad[0] = 1


# --- 5. the grid's boxes --------------------------------------------------------------------

@wp.kernel
def bound_boxes_kernel(seg_a: wp.array(dtype=wp.vec3d), seg_b: wp.array(dtype=wp.vec3d), owner: wp.array(dtype=int),
                       bound: wp.array(dtype=wp.float64), lo: wp.array(dtype=wp.vec3d), hi: wp.array(dtype=wp.vec3d)):
    """Each segment's box grown by its object's bound rho+ (the grid's capsules)."""
    s = wp.tid()
    g = bound[owner[s]]
    gv = wp.vec3d(g, g, g)
    lo[s] = wp.min(seg_a[s], seg_b[s]) - gv
    hi[s] = wp.max(seg_a[s], seg_b[s]) + gv


@wp.kernel
def box_partial_kernel(lo: wp.array(dtype=wp.vec3d), hi: wp.array(dtype=wp.vec3d), n: int, chunk: int,
                       out_lo: wp.array(dtype=wp.vec3d), out_hi: wp.array(dtype=wp.vec3d)):
    """The box of the boxes chunk * t .. chunk * (t + 1) - 1 (the first level of a reduction)."""
    t = wp.tid()
    big = wp.float64(BIG)
    a = wp.vec3d(big, big, big)
    b = wp.vec3d(-big, -big, -big)
    for s in range(t * chunk, wp.min(t * chunk + chunk, n)):
        a = wp.min(a, lo[s])
        b = wp.max(b, hi[s])
    out_lo[t] = a
    out_hi[t] = b


@wp.kernel
def count_partial_kernel(count: wp.array(dtype=int), n: int, chunk: int, out: wp.array(dtype=int)):
    t = wp.tid()
    m = int(0)
    for i in range(t * chunk, wp.min(t * chunk + chunk, n)):
        m = wp.max(m, count[i])
    out[t] = m


@wp.kernel
def stats_kernel(part_lo: wp.array(dtype=wp.vec3d), part_hi: wp.array(dtype=wp.vec3d), n_box_parts: int,
                 part_count: wp.array(dtype=int), n_count_parts: int, sorted_bound: wp.array(dtype=wp.float64),
                 n: int, bad: wp.array(dtype=int), stats: wp.array(dtype=wp.float64)):
    """One thread: the box of all grid boxes, the median bound (np.median's), the most neighbours
    of one blob and whether any value single precision cannot hold, for the host."""
    big = wp.float64(BIG)
    a = wp.vec3d(big, big, big)
    b = wp.vec3d(-big, -big, -big)
    for t in range(n_box_parts):
        a = wp.min(a, part_lo[t])
        b = wp.max(b, part_hi[t])
    m = int(0)
    for t in range(n_count_parts):
        m = wp.max(m, part_count[t])
    med = sorted_bound[n / 2]
    if n % 2 == 0:
        med = (sorted_bound[n / 2 - 1] + sorted_bound[n / 2]) / wp.float64(2.0)
    for q in range(3):
        stats[q] = a[q]
        stats[3 + q] = b[q]
    stats[6] = med
    stats[7] = wp.float64(m)
    stats[8] = wp.float64(bad[0])


@wp.kernel
def centre_axis_kernel(lo: wp.array(dtype=wp.vec3d), hi: wp.array(dtype=wp.vec3d), axis: int,
                       keys: wp.array(dtype=wp.float64)):
    s = wp.tid()
    keys[s] = wp.float64(0.5) * (lo[s][axis] + hi[s][axis])


@wp.kernel
def gap_count_kernel(keys: wp.array(dtype=wp.float64), gap: wp.float64, axis: int, count: wp.array(dtype=int)):
    """Gaps wider than `gap` between consecutive sorted box centres (prepare._core_box's cuts)."""
    s = wp.tid()
    if keys[s + 1] - keys[s] > gap:
        wp.atomic_add(count, axis, 1)


# --- the frame --------------------------------------------------------------------------------
