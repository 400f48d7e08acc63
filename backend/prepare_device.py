"""The whole per-frame preparation on the renderer's Warp device: a `ValidScene` in, the kernels'
SceneData out, with no per-object work on the host.

`prepare.prepare` builds a host `Frame` (numpy, with its two big steps in `prepare_kernels`);
here every step of it runs as Warp kernels on the device the frame is rendered on, and the host
only uploads the scene's arrays and reads back a handful of counts that size the next arrays:

1. segments: each skeleton's points become segments, their float32 forms (a, b - a, 1 / |b - a|^2)
   and their boxes grown by rho;
2. pair search: the boxes' BVH (`DeviceOps.segment_hits`), one int64 key per colliding segment pair
   (object i * N + object j), a radix sort, and per run of one key the smallest distance D;
3. each pair's overlap and compressions (docs/math.md 3), then its two neighbour entries (owner,
   other), sorted by (owner, other) as `prepare` orders them, with the deformation parameters,
   sup d_ij and the kernels' coefficients of each;
4. each blob's bound rho+ from the sum of its neighbours' sup d_ij (docs/math.md 6);
5. the acceleration grid over the rho+ capsules (`DeviceOps.grid_device`), its cell from the
   median bound (a sort of the bounds) and its box from a two-level reduction.

Every step does the arithmetic of `prepare.prepare` in the same order and precision, so that on
the CPU the frame is bit for bit numpy's (tests/test_prepare_device.py; CUDA contracts
multiply-adds, within the CPU-against-CUDA agreement). Scenes this path does not take (tapered
lines, preserved volume, fewer than two blobs) and frames it hands back (a far list, too many
neighbours, values single precision cannot hold: `prepare` words the error) go through `prepare`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import prepare as _host
from .kernels.data import MODULE_OPTIONS, SceneData
from .parameters import MODEL_ID
from .prepare_kernels import DeviceOps
from .scene import ValidScene
from .upload import grid_scalars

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

@dataclass
class DeviceFrame:
    """A prepared frame whose arrays stay on the device: prepare.Frame's fields as Warp arrays
    (no far list, no tapering), and the SceneData that views them."""

    scene_data: SceneData
    arrays: dict  # prepare.Frame's array fields by name: Warp arrays on the device
    scalars: dict  # and its other fields

    def host(self) -> _host.Frame:
        """The same frame on the host, as prepare.prepare returns it (tests, tools)."""
        a = {k: v.numpy() for k, v in self.arrays.items()}
        f32 = np.float32
        m, p = self.scalars["neighbours"], self.scalars["pairs"]
        return _host.Frame(
            **{k: v for k, v in self.scalars.items() if k not in ("neighbours", "pairs")},
            seg_a=a["seg_a"].astype(f32), seg_b=a["seg_b"].astype(f32), seg_d=a["seg_d"], seg_w=a["seg_w"],
            tapered=False, obj_seg=a["obj_seg"], obj_par=a["obj_par"], obj_bound=a["obj_bound"],
            obj_color=a["obj_color"], obj_holdout=a["obj_holdout"], obj_nbr=a["obj_nbr"],
            nbr_obj=a["nbr_obj"][:m], nbr_par=a["nbr_par"][:m], nbr_coef=a["nbr_coef"][:m],
            pairs=a["pairs"][:p], pair_delta=a["pair_delta"][:p].astype(np.float64),
            cell_start=a["cell_start"], cell_items=a["cell_items"])


class DevicePrepare:
    """prepare.prepare of a scene on one Warp device, into a DeviceFrame (see the module's text).

    ops: the renderer's DeviceOps, whose BVH is refitted from frame to frame and whose grid build
    this shares."""

    def __init__(self, ops: DeviceOps):
        self.ops = ops
        self.device = ops.device

    @staticmethod
    def takes(scene: ValidScene, amplitude=None) -> bool:
        """Whether this path prepares the scene (the others go through prepare.prepare)."""
        return amplitude is None and scene.widths is None and scene.num_objects >= 2

    def _scan(self, values, inclusive=False):
        out = wp.empty(len(values), dtype=values.dtype, device=self.device)
        wp.utils.array_scan(values, out, inclusive=inclusive)
        return out

    def frame(self, scene: ValidScene) -> DeviceFrame | None:
        """The scene's frame on the device; None where prepare.prepare must take it (a far list,
        too many neighbours of a blob, values float32 cannot hold)."""
        dev = self.device
        n = scene.num_objects
        dfm = scene.deformation
        model = MODEL_ID[scene.model]
        iso = float(scene.iso)

        def up(values, dtype, np_dtype):
            return wp.array(np.ascontiguousarray(values, np_dtype), dtype=dtype, device=dev)

        # --- 1. segments ---
        point_counts = up(scene.point_counts, int, np.int32)
        cyclic = up(scene.cyclic, int, np.int32)
        params = up(scene.params, wp.vec4d, np.float64)
        rho = up(scene.params[:, 3], wp.float64, np.float64)
        seg_count = wp.empty(n, dtype=int, device=dev)
        wp.launch(segment_count_kernel, dim=n, inputs=[point_counts, cyclic, seg_count], device=dev)
        seg_start = self._scan(seg_count)
        first_point = self._scan(point_counts)
        last = np.concatenate([seg_start[n - 1:].numpy(), seg_count[n - 1:].numpy()])
        n_seg = int(last.sum())
        seg_a = wp.empty(n_seg, dtype=wp.vec3d, device=dev)
        seg_b = wp.empty(n_seg, dtype=wp.vec3d, device=dev)
        owner = wp.empty(n_seg, dtype=int, device=dev)
        box_lo, box_hi = self.ops.tree_boxes(n_seg)
        seg_a32 = wp.empty(n_seg, dtype=wp.vec3, device=dev)
        seg_d = wp.empty(n_seg, dtype=wp.vec4, device=dev)
        seg_w = wp.empty(n_seg, dtype=wp.vec2, device=dev)
        obj_seg = wp.empty(n, dtype=wp.vec2i, device=dev)
        wp.launch(segments_kernel, dim=n, device=dev,
                  inputs=[up(scene.points, wp.vec3d, np.float64), point_counts, first_point, seg_start, seg_count, rho,
                          obj_seg, seg_a, seg_b, owner, box_lo, box_hi, seg_a32, seg_d, seg_w])

        # --- 2. object pairs with their smallest distance ---
        hits, dist, n_hits = self.ops.segment_hits(self.ops.tree(), box_lo, box_hi, seg_a, seg_b, owner, rho, n_seg)
        n64 = wp.int64(n)
        key_bits = max(1, (n * n - 1).bit_length())  # of the keys i N + j
        n_pairs = 0
        if n_hits:
            keys = wp.empty(2 * n_hits, dtype=wp.int64, device=dev)
            vals = wp.empty(2 * n_hits, dtype=int, device=dev)
            wp.launch(hit_keys_kernel, dim=n_hits, inputs=[hits, owner, n64, keys, vals], device=dev)
            wp.utils.radix_sort_pairs(keys, vals, n_hits, end_bit=key_bits)
            flag = wp.empty(n_hits, dtype=int, device=dev)
            wp.launch(key_starts_kernel, dim=n_hits, inputs=[keys, flag], device=dev)
            run = self._scan(flag, inclusive=True)
            n_pairs = int(run[n_hits - 1:].numpy()[0])
        pair = wp.empty(max(n_pairs, 1), dtype=wp.vec2i, device=dev)
        pair_d = wp.empty(max(n_pairs, 1), dtype=wp.float64, device=dev)
        if n_pairs:
            wp.launch(pair_min_kernel, dim=n_hits, device=dev,
                      inputs=[keys, vals, dist, flag, run, n_hits, n64, pair, pair_d])

        # --- 3. neighbour entries, sorted by (owner, other) ---
        m = 2 * n_pairs
        delta = wp.empty(max(n_pairs, 1), dtype=wp.vec2d, device=dev)
        nbr_count = wp.zeros(n, dtype=int, device=dev)
        ekeys = wp.empty(max(2 * m, 1), dtype=wp.int64, device=dev)
        evals = wp.empty(max(2 * m, 1), dtype=int, device=dev)
        if n_pairs:
            wp.launch(compressions_kernel, dim=n_pairs, device=dev,
                      inputs=[pair, pair_d, params, model, n64, n_pairs, delta, ekeys, evals, nbr_count])
            wp.utils.radix_sort_pairs(ekeys, evals, m, end_bit=key_bits)
        df = Deform()
        df.model = model
        df.iso, df.dfm_iso, df.c, df.m, df.h = iso, float(dfm.iso), float(dfm.c), float(dfm.m), float(dfm.h)
        df.kappa, df.a, df.w_ratio = float(dfm.kappa), float(dfm.a), float(dfm.w_ratio)
        df.w = float(dfm.w) if dfm.w is not None else 0.0
        rows, alloc = max(m, 1), wp.empty if m else wp.zeros  # (one zero row where there are none)
        nbr_obj = alloc(rows, dtype=int, device=dev)
        nbr_par = alloc(rows, dtype=wp.vec2, device=dev)
        nbr_sup = alloc(rows, dtype=wp.float64, device=dev)
        nbr_coef = alloc(rows, dtype=wp.vec4, device=dev)
        nbr_seg = alloc(rows, dtype=wp.vec2i, device=dev)
        nbr_opar = alloc(rows, dtype=wp.vec4, device=dev)
        bad = wp.zeros(1, dtype=int, device=dev)
        if m:
            wp.launch(entries_kernel, dim=m, device=dev,
                      inputs=[evals, pair, delta, params, obj_seg, df, n_pairs,
                              nbr_obj, nbr_par, nbr_sup, nbr_coef, nbr_seg, nbr_opar, bad])

        # --- 4. bounds ---
        nbr_start = self._scan(nbr_count)
        obj_nbr = wp.empty(n, dtype=wp.vec2i, device=dev)
        bound = wp.empty(n, dtype=wp.float64, device=dev)
        bound32 = wp.empty(n, dtype=float, device=dev)
        obj_par = wp.empty(n, dtype=wp.vec4, device=dev)
        wp.launch(bounds_kernel, dim=n, device=dev,
                  inputs=[params, nbr_count, nbr_start, nbr_sup, model, iso, 1.0 + _host.BOUND_GROWTH,
                          _host.BOUND_GROWTH_RHO, obj_nbr, bound, bound32, obj_par, bad])

        # --- 5. the grid: its box, its cell from the median bound, then its runs ---
        blo = wp.empty(n_seg, dtype=wp.vec3d, device=dev)
        bhi = wp.empty(n_seg, dtype=wp.vec3d, device=dev)
        wp.launch(bound_boxes_kernel, dim=n_seg, inputs=[seg_a, seg_b, owner, bound, blo, bhi], device=dev)
        seg_chunk, obj_chunk = reduce_chunk(n_seg), reduce_chunk(n)
        box_parts = -(-n_seg // seg_chunk)
        count_parts = -(-n // obj_chunk)
        part_lo = wp.empty(box_parts, dtype=wp.vec3d, device=dev)
        part_hi = wp.empty(box_parts, dtype=wp.vec3d, device=dev)
        part_count = wp.empty(count_parts, dtype=int, device=dev)
        wp.launch(box_partial_kernel, dim=box_parts, inputs=[blo, bhi, n_seg, seg_chunk, part_lo, part_hi],
                  device=dev)
        wp.launch(count_partial_kernel, dim=count_parts, inputs=[nbr_count, n, obj_chunk, part_count], device=dev)
        sorted_bound = wp.empty(2 * n, dtype=wp.float64, device=dev)
        wp.copy(sorted_bound, bound, count=n)
        wp.utils.radix_sort_pairs(sorted_bound, wp.empty(2 * n, dtype=int, device=dev), n)
        stats = wp.empty(9, dtype=wp.float64, device=dev)
        wp.launch(stats_kernel, dim=1, device=dev,
                  inputs=[part_lo, part_hi, box_parts, part_count, count_parts, sorted_bound, n, bad, stats])
        st = stats.numpy()
        lo_all, hi_all, median = st[0:3], st[3:6], float(st[6])
        if st[7] > _host.MAX_NEIGHBOURS or st[8] != 0:
            return None  # prepare words the error
        cell_hint = _host.CELL_BOUNDS * median
        if not _host._fits(hi_all - lo_all, cell_hint) and self._gaps(blo, bhi, n_seg, cell_hint):
            return None  # a blob far from the rest: prepare._core_box may make a far list
        origin, cell, dims = self._grid_for(lo_all, hi_all, cell_hint, blo, bhi)
        cell_start, items, n_items = self.ops.grid_device(blo, bhi, owner, origin, cell, dims, far_cell=True)

        # --- the frame ---
        f32 = np.float32
        scalars = dict(model=model, iso=iso, c=float(dfm.c), dt=float(scene.marching_step),
                       tol=float(scene.bisection_tol),
                       grid_origin=np.asarray(origin, f32), grid_cell=float(cell), grid_dims=np.asarray(dims, np.int32),
                       bounds_lo=np.asarray(lo_all, np.float64), bounds_hi=np.asarray(hi_all, np.float64),
                       neighbours=m, pairs=n_pairs)
        obj_color = up(scene.color, wp.vec3, f32)
        obj_holdout = up(scene.holdout, int, np.int32)
        if n_items == 0:  # an empty item list marks an empty scene for the kernel
            items = wp.empty((0,), dtype=wp.vec3i, device=dev)
        arrays = dict(seg_a=seg_a, seg_b=seg_b, seg_d=seg_d, seg_w=seg_w, obj_seg=obj_seg, obj_par=obj_par,
                      obj_bound=bound32, obj_color=obj_color, obj_holdout=obj_holdout, obj_nbr=obj_nbr,
                      nbr_obj=nbr_obj, nbr_par=nbr_par, nbr_coef=nbr_coef, pairs=pair, pair_delta=delta,
                      cell_start=cell_start, cell_items=items)
        sd = SceneData()
        sd.model, sd.iso, sd.c, sd.dt, sd.tol = model, iso, scalars["c"], scalars["dt"], scalars["tol"]
        sd.seg_a, sd.seg_d, sd.seg_w, sd.tapered = seg_a32, seg_d, seg_w, 0
        sd.obj_seg, sd.obj_par, sd.obj_bound = obj_seg, obj_par, bound32
        sd.obj_color, sd.obj_holdout = obj_color, obj_holdout
        sd.obj_nbr, sd.nbr_coef, sd.nbr_seg, sd.nbr_opar = obj_nbr, nbr_coef, nbr_seg, nbr_opar
        sd.cell_start, sd.cell_items = cell_start, items
        grid_scalars(sd, scalars["grid_origin"], cell, dims, lo_all, hi_all, has_far=False)
        return DeviceFrame(sd, arrays, scalars)

    def _gaps(self, blo, bhi, n_seg: int, cell_hint: float) -> bool:
        """Whether the boxes' centres have an empty stretch wider than FAR_GAP_CELLS cells along
        some axis, where prepare._core_box looks for a far list (without one it covers them all)."""
        dev = self.device
        keys = wp.empty(2 * n_seg, dtype=wp.float64, device=dev)
        vals = wp.empty(2 * n_seg, dtype=int, device=dev)
        count = wp.zeros(3, dtype=int, device=dev)
        for axis in range(3):
            wp.launch(centre_axis_kernel, dim=n_seg, inputs=[blo, bhi, axis, keys], device=dev)
            wp.utils.radix_sort_pairs(keys, vals, n_seg)
            wp.launch(gap_count_kernel, dim=n_seg - 1, device=dev,
                      inputs=[keys, float(_host.FAR_GAP_CELLS * cell_hint), axis, count])
        return bool(count.numpy().any())

    def _grid_for(self, lo_all, hi_all, cell_hint, blo, bhi):
        """prepare._grid_for's origin, cell and dims, its count of entries taken on the device."""
        extent = np.maximum(hi_all - lo_all, _host.MIN_EXTENT)
        cell = max(float(cell_hint), float(extent.max()) / 1024.0)
        while True:
            dims = np.maximum(np.ceil(extent / cell).astype(np.int64), 1)
            if dims.prod() <= _host.MAX_GRID_CELLS and \
                    self.ops.box_entries(blo, bhi, lo_all, cell) <= _host.MAX_GRID_ENTRIES:
                return lo_all, cell, dims
            cell *= 1.25
