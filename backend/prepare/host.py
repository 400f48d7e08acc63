"""Per-frame preparation: a `ValidScene` -> flat arrays the kernels read (`Frame`).

- skeletons as flat segment arrays (a point is one zero-length segment);
- collision detection (docs/math.md section 3): a broad phase on the segments' boxes grown by rho, then exact
  closest points between segment pairs (`collide_numpy` here, `ops.DeviceOps` on the
  renderer's Warp device);
- per-object neighbour lists of colliding objects with the deformation parameters of the
  pair (dual: a0 and w; single layers: h' and m');
- the bound radius rho_i+ = f_i^-1(iso - B_i) of every object (docs/math.md section 6);
- an acceleration grid: for each cell, the objects whose rho+ capsules overlap it. Every
  point outside all listed objects' bounds is provably outside the scene, which lets the
  marcher skip lattice samples without changing the first hit. Blobs far away from the rest
  go to a far list, the grid's last "cell", which stands for all space outside the grid.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .. import fields
from ..checks import SceneError, printable
from ..parameters import MODEL_ID
from ..scene import ValidScene
from .policy import (
    AMPLITUDE_MIN,
    BOUND_GROWTH,
    BOUND_GROWTH_RHO,
    FAR_GAP_CELLS,
    MAX_NEIGHBOURS,
    MIN_EXTENT,
    first_cell,
    grid_fits,
    grid_for,
)


@dataclass
class Frame:
    model: int  # scene.MODEL_ID
    iso: float
    c: float
    dt: float
    tol: float
    seg_a: np.ndarray  # (S, 3) float32
    seg_b: np.ndarray
    seg_d: np.ndarray  # (S, 4) float32: b - a, 1 / |b - a|^2 (segment_directions)
    seg_w: np.ndarray  # (S, 2) float32: the width factor at a, and its change to b (1, 0: not tapered)
    tapered: bool  # whether any seg_w is not (1, 0)
    obj_seg: np.ndarray  # (N, 2) int32: first segment, count
    obj_par: np.ndarray  # (N, 4) float32: k, r0, support radius, rho
    obj_bound: np.ndarray  # (N,) float32: rho+
    obj_color: np.ndarray  # (N, 3) float32
    obj_flags: np.ndarray  # (N,) int32: kernels.data's FLAG_* bits (object_flags)
    obj_nbr: np.ndarray  # (N, 2) int32: first neighbour entry, count
    nbr_obj: np.ndarray  # (M,) int32
    nbr_par: np.ndarray  # (M, 2) float32
    nbr_coef: np.ndarray  # (M, 4) float32: the same terms as the kernels' coefficients (term_coefficients)
    pairs: np.ndarray  # (P, 2) int32 colliding pairs i < j
    pair_delta: np.ndarray  # (P, 2) compressions delta_i, delta_j
    grid_origin: np.ndarray  # (3,)
    grid_cell: float
    grid_dims: np.ndarray  # (3,) int32
    cell_start: np.ndarray  # (C + 2,) int32: C grid cells, then the far list (see _core_box)
    cell_items: np.ndarray  # (K, 3) int32: object, first segment, segment count
    bounds_lo: np.ndarray  # (3,) the box of every bound rho+, far list included
    bounds_hi: np.ndarray

    @property
    def num_objects(self) -> int:
        return len(self.obj_seg)


def segment_directions(seg_a: np.ndarray, seg_b: np.ndarray) -> np.ndarray:
    """(S, 4) float32: each segment's b - a and 1 / |b - a|^2 (0 for a zero-length segment), from
    the float32 ends the kernels hold, so that a distance takes no division (kernels.segment_closest)."""
    a = np.asarray(seg_a, np.float32).reshape(-1, 3)
    ab = np.asarray(seg_b, np.float32).reshape(-1, 3) - a
    den = np.einsum("ij,ij->i", ab, ab)
    inv = np.divide(np.float32(1.0), den, out=np.zeros_like(den), where=den > 0)
    return np.concatenate([ab, inv[:, None]], axis=1).astype(np.float32)


def term_coefficients(model: int, iso: float, c: float, nbr_par: np.ndarray, k_j: np.ndarray) -> np.ndarray:
    """(M, 4) float32 coefficients of each neighbour entry's deformation term, as
    kernels.deformation_term reads them, from its parameters (a0, w: dual layer; h', m': single
    layers) and the neighbour's k: dual A = 4 (w k - 4 a0) / w^3, B = 4 (3 a0 - w k) / w^2,
    C = 4 a0 / w^3, w (docs/math.md 4.2 and 4.5: ((A s + B) s + k) s and C (s - w)^2 (4 s - w)); single layers
    h', m', 1 / (m' - c), 1 / L' with L' = iso - m' (0 when L' = 0: that branch is empty)."""
    par = np.asarray(nbr_par, np.float64).reshape(-1, 2)
    a, b = par[:, 0], par[:, 1]
    if model == MODEL_ID["dual_layer"]:
        k = np.asarray(k_j, np.float64)
        cols = [4.0 * (b * k - 4.0 * a) / b**3, 4.0 * (3.0 * a - b * k) / b**2, 4.0 * a / b**3, b]
    else:
        big_l = iso - b
        cols = [a, b, 1.0 / (b - c), np.divide(1.0, big_l, out=np.zeros_like(big_l), where=big_l > 0)]
    if not len(par):
        return np.zeros((0, 4), np.float32)
    with np.errstate(over="ignore", invalid="ignore"):  # what float32 cannot hold: _check_single_precision words it
        return np.stack(cols, axis=1).astype(np.float32)


BRUTE_FORCE_BOXES = 96  # up to this many boxes, candidate_pairs tests every pair (2 cores: 24 against 122 us at 10)


def _bin_boxes(lo, hi, origin, cell, dims):
    """(cell index, box index) for every grid cell each box overlaps."""
    i0 = np.clip(np.floor((lo - origin) / cell).astype(np.int64), 0, dims - 1)
    i1 = np.clip(np.floor((hi - origin) / cell).astype(np.int64), 0, dims - 1)
    span = i1 - i0 + 1
    counts = span.prod(axis=1)
    total = int(counts.sum())
    box = np.repeat(np.arange(len(lo)), counts)
    local = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    sx, sy = span[box, 0], span[box, 1]
    ix = i0[box, 0] + local % sx
    iy = i0[box, 1] + (local // sx) % sy
    iz = i0[box, 2] + local // (sx * sy)
    return ix + dims[0] * (iy + dims[1] * iz), box


def _core_box(lo, hi, cell_hint):
    """The box the acceleration grid covers (lo, hi (3,)), and the mask of the boxes that stick
    out of it: those go to the far list, which the marcher searches outside the grid.

    Normally the box of all boxes, with an empty far list. When cells `cell_hint` wide cannot
    span it (a blob parked far away would make every cell huge, and every sample evaluate the
    whole scene), the grid covers the largest group of box centres along each axis instead,
    cut at empty stretches wider than FAR_GAP_CELLS cells, unless that leaves more than
    max(16, S / 16) boxes outside: then the grid covers everything, with coarser cells.
    """
    glo, ghi = lo.min(axis=0), hi.max(axis=0)
    none_out = np.zeros(len(lo), bool)
    if grid_fits(ghi - glo, cell_hint):
        return glo, ghi, none_out
    centre = 0.5 * (lo + hi)
    keep = np.ones(len(lo), bool)
    for a in range(3):
        order = np.argsort(centre[:, a], kind="stable")
        cuts = np.flatnonzero(np.diff(centre[order, a]) > FAR_GAP_CELLS * cell_hint) + 1
        if len(cuts):
            edges = np.r_[0, cuts, len(lo)]
            big = int(np.argmax(np.diff(edges)))
            group = np.zeros(len(lo), bool)
            group[order[edges[big]:edges[big + 1]]] = True
            keep &= group
    if keep.all() or (~keep).sum() > max(16, len(lo) // 16):
        return glo, ghi, none_out
    core_lo, core_hi = lo[keep].min(axis=0), hi[keep].max(axis=0)
    return core_lo, core_hi, ~np.all((lo >= core_lo) & (hi <= core_hi), axis=1)


def _segment_runs(seg, seg_owner, cells=None):
    """Runs of consecutive segments of one object (and one cell) in a segment list sorted so that
    they are adjacent: (index of each run's first entry, items (object, first segment, count))."""
    own = seg_owner[seg]
    new_run = np.ones(len(seg), bool)
    new_run[1:] = (own[1:] != own[:-1]) | (seg[1:] != seg[:-1] + 1)
    if cells is not None:
        new_run[1:] |= cells[1:] != cells[:-1]
    starts = np.flatnonzero(new_run)
    return starts, np.stack([own[starts], seg[starts], np.diff(np.r_[starts, len(seg)])], axis=1)


def _far_runs(out, seg_owner):
    """Items (object, first segment, count) of the segments flagged in `out`, in runs."""
    return _segment_runs(np.flatnonzero(out), seg_owner)[1]


def grid_over(lo, hi, hint):
    """Origin, cell size and dims covering [min lo, max hi] of the boxes (policy.grid_for), the
    boxes' entries counted here."""
    def entries(origin, cell):
        spans = np.floor((hi - origin) / cell) - np.floor((lo - origin) / cell) + 1
        return spans.prod(axis=1).sum()

    return grid_for(lo.min(axis=0), hi.max(axis=0), hint, entries)


def candidate_pairs(lo, hi, owner):
    """Pairs (i < j) of owners whose boxes overlap, from boxes lo/hi (n, 3) owned by `owner` (any
    non-negative numbers): up to BRUTE_FORCE_BOXES boxes each against every other, else through a
    grid of cells (the same pairs: overlapping boxes share a cell)."""
    n = len(lo)
    if n < 2:
        return np.zeros((0, 2), np.int64)
    if n <= BRUTE_FORCE_BOXES:
        touch = np.all((lo[:, None, :] <= hi[None, :, :]) & (lo[None, :, :] <= hi[:, None, :]), axis=2)
        a, b = np.nonzero(np.triu(touch, 1))
        return _owner_pairs(owner[a], owner[b])
    size = np.median((hi - lo).max(axis=1))
    origin, cell, dims = grid_over(lo, hi, max(size, MIN_EXTENT))
    cells, box = _bin_boxes(lo, hi, origin, cell, dims)
    order = np.lexsort((box, cells))
    cells, box = cells[order], box[order]
    found = []
    # pair entry k with k + d inside its cell's run, for d = 1, 2, ...; each round keeps only the
    # entries that still have a partner d places on, so the work is the number of pairs
    first = np.flatnonzero(np.r_[True, cells[1:] != cells[:-1]])
    sizes = np.diff(np.r_[first, len(cells)])
    after = np.repeat(sizes, sizes) - (np.arange(len(cells)) - np.repeat(first, sizes)) - 1
    idx = np.flatnonzero(after > 0)
    d = 1
    while len(idx):
        a, b = box[idx], box[idx + d]
        idx = idx[after[idx] > d]
        d += 1
        a, b = a[owner[a] != owner[b]], b[owner[a] != owner[b]]
        overlap = np.all((lo[a] <= hi[b]) & (lo[b] <= hi[a]), axis=1)  # the boxes themselves touch
        found.append(np.stack([a[overlap], b[overlap]], axis=1))
    if not found:
        return np.zeros((0, 2), np.int64)
    bp = np.concatenate(found)
    return _owner_pairs(owner[bp[:, 0]], owner[bp[:, 1]])


def _owner_pairs(a, b):
    """The distinct pairs (i < j), sorted, of owners a[k] != b[k] (any non-negative numbers: a
    caller's own indices)."""
    keep = a != b
    a, b = np.minimum(a[keep], b[keep]).astype(np.int64), np.maximum(a[keep], b[keep]).astype(np.int64)
    if not len(a):
        return np.zeros((0, 2), np.int64)
    base = int(b.max()) + 1
    key = np.unique(a * base + b)
    return np.stack([key // base, key % base], axis=1)


def _segment_pairs(pairs, obj_seg):
    """Every segment pair of each object pair: (pair index, segment of i, segment of j) per row,
    and each pair's first row and row count."""
    ni, nj = obj_seg[pairs[:, 0], 1], obj_seg[pairs[:, 1], 1]
    counts = ni * nj
    starts = np.cumsum(counts) - counts
    pidx = np.repeat(np.arange(len(pairs)), counts)
    local = np.arange(counts.sum()) - np.repeat(starts, counts)
    si = obj_seg[pairs[pidx, 0], 0] + local // nj[pidx]
    sj = obj_seg[pairs[pidx, 1], 0] + local % nj[pidx]
    return pidx, si, sj, starts, counts


def _narrow_phase(pairs, seg_a, seg_b, obj_seg):
    """Distance D between the skeletons of each candidate pair (min over segment pairs)."""
    if len(pairs) == 0:
        return np.zeros(0)
    _, si, sj, starts, _ = _segment_pairs(pairs, obj_seg)
    c1, c2, _, _ = fields.closest_points_segments(seg_a[si], seg_b[si], seg_a[sj], seg_b[sj])
    d = np.linalg.norm(c2 - c1, axis=-1)
    return np.minimum.reduceat(d, starts)


def collide_numpy(seg_a, seg_b, seg_owner, rho):
    """Object pairs (i < j, sorted) that may collide, and the distance D of each (docs/math.md 3).

    The reference `pairs` of `prepare`, in numpy: a uniform-grid broad phase on the segments'
    boxes grown by rho, then every segment pair of each candidate pair.
    `ops.DeviceOps.pairs` does the same on a Warp device. Pairs with D >= rho_i + rho_j may be among them.
    """
    if len(seg_a) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    grow = rho[seg_owner][:, None]
    cand = candidate_pairs(np.minimum(seg_a, seg_b) - grow, np.maximum(seg_a, seg_b) + grow, seg_owner)
    counts = np.bincount(seg_owner, minlength=len(rho))
    obj_seg = np.stack([np.cumsum(counts) - counts, counts], axis=1)
    return cand, _narrow_phase(cand, seg_a, seg_b, obj_seg)


def grid_runs_numpy(lo, hi, seg_owner, origin, cell, dims):
    """The acceleration grid of segment boxes lo/hi (S, 3): per cell, runs of consecutive segments
    of one object whose boxes overlap it.

    Returns cell_start (C + 1,) int32 and items (K, 3): object, first segment, segment count, the
    items of cell c being items[cell_start[c]:cell_start[c + 1]], in segment order. The reference
    `grid` of `prepare`; `ops.DeviceOps.grid` builds the same on a Warp device.
    """
    cells, seg = _bin_boxes(lo, hi, origin, cell, dims)
    order = np.argsort(cells, kind="stable")  # by cell, then segment (segments of one object are contiguous)
    cells, seg = cells[order], seg[order]
    starts, items = _segment_runs(seg, seg_owner, cells)
    return np.searchsorted(cells[starts], np.arange(int(np.prod(dims)) + 1)).astype(np.int32), items


class NumpyOps:
    """`prepare`'s pair search and grid build in numpy (`ops.DeviceOps`: on a Warp device)."""

    pairs = staticmethod(collide_numpy)
    grid = staticmethod(grid_runs_numpy)


def skeleton_segment_arrays(points, point_counts, cyclic):
    """Flat segment arrays of all skeletons, as fields.skeleton_segments gives them one by one.

    points (P, 3): every skeleton's points, object after object, point_counts (N,) of them and
    cyclic (N,), as a ValidScene holds them. Returns seg_a, seg_b (S, 3) and obj_seg (N, 2): first
    segment and count of each object.
    """
    npts = np.asarray(point_counts, np.int64)
    if len(npts) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 2), np.int64)
    a_idx, b_idx, starts, counts = _segment_point_indices(point_counts, cyclic, with_counts=True)
    allp = np.asarray(points, np.float64)
    return allp[a_idx], allp[b_idx], np.stack([starts, counts], axis=1)


def _segment_point_indices(point_counts, cyclic, with_counts=False):
    """Each segment's start and end point (indices into the scene's points), and per object the
    first segment and their count."""
    npts = np.asarray(point_counts, np.int64)
    n = len(npts)
    cyclic = np.asarray(cyclic, bool) & (npts > 2)
    first_pt = np.cumsum(npts) - npts
    counts = np.where(npts == 1, 1, npts - 1 + cyclic)
    starts = np.cumsum(counts) - counts
    owner = np.repeat(np.arange(n), counts)
    local = np.arange(counts.sum()) - starts[owner]
    a_idx = first_pt[owner] + local
    # the end point: the next point, the first point for a closing segment, itself for a point skeleton
    nxt = local + 1
    b_local = np.where(npts[owner] == 1, 0, np.where(nxt >= npts[owner], 0, nxt))
    b_idx = first_pt[owner] + b_local
    return (a_idx, b_idx, starts, counts) if with_counts else (a_idx, b_idx)


def segment_widths(widths, point_counts, cyclic) -> np.ndarray:
    """(S, 2) each segment's width factor at its start and end, in skeleton_segment_arrays'
    order (ones without widths)."""
    a_idx, b_idx = _segment_point_indices(point_counts, cyclic)
    if widths is None:
        return np.ones((len(a_idx), 2))
    w = np.asarray(widths, np.float64)
    return np.stack([w[a_idx], w[b_idx]], axis=1)


def tapered_pairs(cand, seg_a, seg_b, seg_w, obj_seg, rho):
    """For candidate object pairs of a scene with tapered lines: the overlap e (world units) of
    each pair's undeformed blobs, the largest over their segment pairs (fields.tapered_overlap),
    and both blobs' width factors where it is largest (docs/math.md 3)."""
    if len(cand) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    pidx, si, sj, starts, counts = _segment_pairs(cand, obj_seg)
    e, wi, wj = fields.tapered_overlap(seg_a[si], seg_b[si], seg_w[si], seg_a[sj], seg_b[sj], seg_w[sj],
                                       rho[cand[pidx, 0]], rho[cand[pidx, 1]])
    best = np.maximum.reduceat(e, starts)
    # the first segment pair reaching each pair's largest overlap
    hit = np.flatnonzero(e == np.repeat(best, counts))
    first = hit[np.searchsorted(pidx[hit], np.arange(len(cand)))]
    return best, wi[first], wj[first]


def object_flags(scene: ValidScene) -> np.ndarray:
    """(N,) int32: each object's kernels.data FLAG_* bits, its holdout and its ray visibility."""
    flags = scene.holdout.astype(np.int32)
    if scene.hidden is not None:
        flags |= scene.hidden.astype(np.int32) << 1
    return flags


def scene_fingerprint(scene: ValidScene) -> bytes:
    """A digest of everything prepare() reads (not the camera nor the image settings)."""
    h = hashlib.blake2b(digest_size=20)
    d = scene.deformation
    h.update(repr((scene.model, d.c, d.m, d.h, d.iso, d.kappa, d.w, d.a, d.w_ratio, d.preserve_volume,
                   scene.marching_step, scene.bisection_tol, scene.num_objects)).encode())
    for a in (scene.points, scene.point_counts, scene.cyclic, scene.color, object_flags(scene), scene.params):
        h.update(a.tobytes())
    if scene.widths is not None:
        h.update(b"widths" + scene.widths.tobytes())
    return h.digest()


def _check_single_precision(scene: ValidScene, *tables) -> None:
    """Every (values, owning object) table must be finite in float32, the kernels' precision:
    parameters that validation passed can still combine into something float32 cannot hold."""
    for values, owner in tables:
        with np.errstate(over="ignore", invalid="ignore"):
            bad = ~np.all(np.isfinite(np.asarray(values, np.float64).astype(np.float32)), axis=1) if len(values) else []
        if np.any(bad):
            i = int(owner[np.argmax(bad)])
            name = f"objects[{i}]" + (f" ({printable(scene.names[i])})" if scene.names[i] else "")
            raise SceneError(f"{name}: its parameters give a field or deformation that single precision cannot "
                             "hold; bring its size and the deformation parameters closer to the other blobs'")


def prepare(scene: ValidScene, ops=NumpyOps, amplitude=None) -> Frame:
    """Build the kernel inputs for one frame of a validated scene.

    ops: where the two big steps run, the pair search `ops.pairs` (as `collide_numpy`) and the
    grid build `ops.grid` (as `grid_runs_numpy`): `NumpyOps`, or the renderer's
    `ops.DeviceOps` on its Warp device. Both give the same frame.
    amplitude: (N,) a factor on each blob's bulges (docs/math.md 4.6, preserved volume): the
    single layers' sigma (h' = s sigma h, L' = s sigma L), the dual layer's a0 and w.
    """
    model = scene.model
    dfm = scene.deformation
    iso = scene.iso
    n = scene.num_objects

    seg_a, seg_b, obj_seg = skeleton_segment_arrays(scene.points, scene.point_counts, scene.cyclic)
    counts = obj_seg[:, 1]
    seg_owner = np.repeat(np.arange(n), counts)

    k, r0, support, rho = scene.params.T
    seg_w = segment_widths(scene.widths, scene.point_counts, scene.cyclic)
    tapered = scene.widths is not None
    seg_wmax = seg_w.max(axis=1)

    # --- collision detection (docs/math.md section 3) ---
    seg_lo, seg_hi = np.minimum(seg_a, seg_b), np.maximum(seg_a, seg_b)
    if n > 1 and not tapered:
        cand, dist = ops.pairs(seg_a, seg_b, seg_owner, rho)
        e = rho[cand[:, 0]] + rho[cand[:, 1]] - dist if len(cand) else np.zeros(0)
        wi = wj = np.ones(len(cand))
    elif n > 1:  # tapered lines: the boxes grown by each segment's widest tube, the overlap of tubes
        grow = (rho[seg_owner] * seg_wmax)[:, None]
        cand = candidate_pairs(seg_lo - grow, seg_hi + grow, seg_owner)
        e, wi, wj = tapered_pairs(cand, seg_a, seg_b, seg_w, obj_seg, rho)
    else:  # one skeleton collides with nothing, however many segments it has
        cand, e, wi, wj = np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(0), np.zeros(0)
    hit = e > 0
    pairs, e, wi, wj = cand[hit], e[hit], wi[hit], wj[hit]
    i, j = pairs[:, 0], pairs[:, 1]
    # compressions of the tubes where they overlap most (radii rho w), then in each blob's own
    # units (divided by its width there): with no tapering, section 3 as it stands
    di, dj = fields.compressions(model, e, rho[i] * wi, rho[j] * wj, k[i], k[j])
    if tapered:
        di, dj = di / wi, dj / wj

    # --- neighbour entries: (owner, other, compression of owner) in both directions ---
    own = np.concatenate([i, j])
    oth = np.concatenate([j, i])
    dlt = np.concatenate([di, dj])
    s = None if amplitude is None else np.asarray(amplitude, np.float64)[own]
    if model == "dual_layer":
        w = np.full(len(own), dfm.w) if dfm.w is not None else dfm.w_ratio * r0[own]
        par_a, par_b = dfm.a * k[own] * dlt, w
        if s is not None:
            par_a, par_b = par_a * s, par_b * np.maximum(s, AMPLITUDE_MIN)
    elif model == "single_layer" and s is None:
        par_a, par_b = np.full(len(own), dfm.h), np.full(len(own), dfm.m)
    else:
        sig = np.ones(len(own)) if model == "single_layer" else fields.sigma(dlt, rho[own], dfm.kappa)
        if s is not None:
            sig = np.clip(sig * s, 0.0, (dfm.iso - dfm.c) / (dfm.iso - dfm.m) * (1.0 - 1e-6))  # m' stays above c
        par_a, par_b = fields.scaled_parameters(sig, dfm.m, dfm.h, dfm.iso)
    sup = fields.propagation_sup(model, par_a, par_b, k[oth], iso, par_b)
    order = np.lexsort((oth, own))
    own, oth, par_a, par_b, sup = own[order], oth[order], par_a[order], par_b[order], sup[order]
    nbr_count = np.bincount(own, minlength=n)
    if n and nbr_count.max() > MAX_NEIGHBOURS:
        worst = int(np.argmax(nbr_count))
        name = f"objects[{worst}]" + (f" ({printable(scene.names[worst])})" if scene.names[worst] else "")
        raise SceneError(f"{name} collides with {int(nbr_count[worst])} other blobs, more than the "
                         f"{MAX_NEIGHBOURS} allowed: the blobs overlap too much; spread them out or make them smaller")
    obj_nbr = np.stack([np.cumsum(nbr_count) - nbr_count, nbr_count], axis=1) if n else np.zeros((0, 2))
    bsum = np.bincount(own, weights=sup, minlength=n)

    # --- bound radius rho_i+ (docs/math.md section 6) ---
    if model == "dual_layer":
        bound = fields.dual_layer_inverse(iso - bsum, k, r0, support) if n else np.zeros(0)
    else:
        bound = fields.single_layer_inverse(iso - bsum, k)
    bound = np.minimum(bound * (1.0 + BOUND_GROWTH) + BOUND_GROWTH_RHO * rho, support) if n else bound

    # --- marching step and tolerance (docs/math.md section 6) ---
    dt, tol = scene.marching_step, scene.bisection_tol

    # --- acceleration grid over rho+ capsules: per cell, runs of nearby segments per object ---
    if n:
        gb = (bound[seg_owner] * seg_wmax)[:, None]  # each segment's widest bound tube
        blo, bhi = seg_lo - gb, seg_hi + gb
        cell_hint = first_cell(float(np.median(bound)))
        core_lo, core_hi, out = _core_box(blo, bhi, cell_hint)
        clo, chi = np.clip(blo, core_lo, core_hi), np.clip(bhi, core_lo, core_hi)
        origin, cell, dims = grid_over(clo, chi, cell_hint)
        cell_start, items = ops.grid(clo, chi, seg_owner, origin, cell, dims)
        far = _far_runs(out, seg_owner)  # the last "cell": boxes that stick out of the grid
        cell_start = np.append(cell_start, cell_start[-1] + len(far)).astype(np.int32)
        items = np.concatenate([items, far]) if len(far) else items
        lo_all, hi_all = blo.min(axis=0), bhi.max(axis=0)
    else:
        origin, cell, dims = np.zeros(3), 1.0, np.ones(3, np.int64)
        items, cell_start = np.zeros((0, 3), np.int64), np.zeros(3, np.int32)
        lo_all, hi_all = np.zeros(3), np.zeros(3)

    f32 = np.float32
    nbr_par = np.stack([par_a, par_b], axis=1).astype(f32) if len(own) else np.zeros((0, 2), f32)
    nbr_coef = term_coefficients(MODEL_ID[model], iso, dfm.c, nbr_par, k[oth])
    _check_single_precision(scene, (np.c_[k, r0, support, rho, bound], np.arange(n)), (nbr_coef, own))
    return Frame(
        model=MODEL_ID[model], iso=float(iso), c=float(dfm.c), dt=float(dt), tol=float(tol),
        seg_a=seg_a.astype(f32), seg_b=seg_b.astype(f32), seg_d=segment_directions(seg_a, seg_b),
        seg_w=(np.stack([seg_w[:, 0], seg_w[:, 1] - seg_w[:, 0]], axis=1).astype(f32) if len(seg_w)
               else np.zeros((0, 2), f32)),
        tapered=bool(tapered),
        obj_seg=obj_seg.astype(np.int32),
        obj_par=np.stack([k, r0, support, rho], axis=1).astype(f32) if n else np.zeros((0, 4), f32),
        obj_bound=bound.astype(f32),
        obj_color=scene.color.astype(f32), obj_flags=object_flags(scene),
        obj_nbr=obj_nbr.astype(np.int32), nbr_obj=oth.astype(np.int32),
        nbr_par=nbr_par, nbr_coef=nbr_coef,
        pairs=pairs.astype(np.int32), pair_delta=np.stack([di, dj], axis=1) if len(pairs) else np.zeros((0, 2)),
        grid_origin=np.asarray(origin, f32), grid_cell=float(cell), grid_dims=np.asarray(dims, np.int32),
        cell_start=cell_start, cell_items=items.astype(np.int32),
        bounds_lo=np.asarray(lo_all, np.float64), bounds_hi=np.asarray(hi_all, np.float64),
    )
