"""Warp kernels of the per-frame preparation: `prepare`'s two big steps on the renderer's device.

`prepare(scene, ops)` takes its pair search and grid build from `ops`; `prepare.NumpyOps` is the
numpy reference, `DeviceOps` runs both here, on the Warp CPU device (native code instead of
numpy's passes over temporary arrays) or on CUDA. Both give the same `Frame`
(tests/test_collision.py checks pairs, distances and grid against the numpy reference).

Pair search (docs/math.md section 3):
1. every segment's box, grown by its object's rho, goes into a `wp.Bvh`;
2. one thread per segment queries the tree with its own box and, for each later segment of
   another object whose box overlaps, computes the exact segment-segment distance in float64;
3. distances below rho_i + rho_j are appended, and the host keeps, per object pair, the
   smallest (D is the minimum over segment pairs).
Segment pairs whose grown boxes miss are farther apart than rho_i + rho_j, so they can neither
collide nor be the minimum of a colliding pair: the pairs and their D are those of the full
search over every segment pair.

Grid build: every segment box writes (cell, segment) for each cell it overlaps, a stable radix
sort orders the entries by cell (segments stay in order within a cell), and runs of
consecutive segments of one object become the cell's items. On the CPU, whose launches run on
one thread, one serial kernel does the same as a counting sort and one pass over the cells.
"""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from ..checks import SceneError
from ..kernels.data import MODULE_OPTIONS

wp.set_module_options(MODULE_OPTIONS)

# colliding pairs of skeleton segments a frame may have (a scene packed tighter is refused)
MAX_SEGMENT_PAIRS = 1 << 23


@wp.func
def segment_distance(p1: wp.vec3d, q1: wp.vec3d, p2: wp.vec3d, q2: wp.vec3d) -> wp.float64:
    """|c1 - c2| for the closest points of segments p1q1 and p2q2, as fields.closest_points_segments."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    c = wp.dot(d1, r)
    b = wp.dot(d1, d2)
    eps = wp.float64(1.0e-18)
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    s = zero
    t = zero
    if a <= eps:
        if e > eps:
            t = wp.clamp(f / e, zero, one)
    elif e <= eps:
        s = wp.clamp(-c / a, zero, one)
    else:
        denom = a * e - b * b
        if denom > wp.float64(1.0e-12) * a * e:
            s = wp.clamp((b * f - c * e) / denom, zero, one)
        t = (b * s + f) / e
        if t < zero:
            s = wp.clamp(-c / a, zero, one)
            t = zero
        elif t > one:
            s = wp.clamp((b - c) / a, zero, one)
            t = one
    return wp.length((p1 + d1 * s) - (p2 + d2 * t))


@wp.kernel
def segment_pairs_kernel(bvh: wp.uint64, lo: wp.array(dtype=wp.vec3), hi: wp.array(dtype=wp.vec3),
                         seg_a: wp.array(dtype=wp.vec3d), seg_b: wp.array(dtype=wp.vec3d),
                         owner: wp.array(dtype=wp.int32), rho: wp.array(dtype=wp.float64),
                         count: wp.array(dtype=wp.int32), out_seg: wp.array(dtype=wp.vec2i),
                         out_dist: wp.array(dtype=wp.float64), limit: int, first: int):
    i = wp.tid() + first  # (a CPU thread's share starts at first, with outputs of its own)
    oi = owner[i]
    query = wp.bvh_query_aabb(bvh, lo[i], hi[i])
    j = int(0)
    while wp.bvh_query_next(query, j):
        if count[0] > limit:  # more than the frame may take: the host refuses it, so stop early
            break
        if j > i:
            oj = owner[j]
            if oj != oi:
                d = segment_distance(seg_a[i], seg_b[i], seg_a[j], seg_b[j])
                if d < rho[oi] + rho[oj]:
                    k = wp.atomic_add(count, 0, 1)
                    if k < out_dist.shape[0]:  # on overflow: counted, and the host retries larger
                        out_seg[k] = wp.vec2i(i, j)
                        out_dist[k] = d


@wp.kernel
def grid_span_kernel(lo: wp.array(dtype=wp.vec3d), hi: wp.array(dtype=wp.vec3d), origin: wp.vec3d,
                     cell: wp.float64, dims: wp.vec3i, i0: wp.array(dtype=wp.vec3i),
                     span: wp.array(dtype=wp.vec3i), count: wp.array(dtype=wp.int32)):
    """The cells a box overlaps, as prepare._bin_boxes: clip(floor((lo - origin) / cell))."""
    s = wp.tid()
    a = wp.vec3i()
    n = wp.vec3i()
    for k in range(3):
        top = dims[k] - 1
        c0 = wp.clamp(int(wp.floor((lo[s][k] - origin[k]) / cell)), 0, top)
        c1 = wp.clamp(int(wp.floor((hi[s][k] - origin[k]) / cell)), 0, top)
        a[k] = c0
        n[k] = c1 - c0 + 1
    i0[s] = a
    span[s] = n
    count[s] = n[0] * n[1] * n[2]


@wp.func
def grid_cell(a: wp.vec3i, x: int, y: int, z: int, dims: wp.vec3i):
    """The index of the cell (x, y, z) cells on from cell a."""
    return (a[0] + x) + dims[0] * ((a[1] + y) + dims[1] * (a[2] + z))


@wp.kernel
def grid_fill_kernel(i0: wp.array(dtype=wp.vec3i), span: wp.array(dtype=wp.vec3i), offset: wp.array(dtype=wp.int32),
                     dims: wp.vec3i, keys: wp.array(dtype=wp.int32), vals: wp.array(dtype=wp.int32)):
    s = wp.tid()
    a = i0[s]
    n = span[s]
    k = offset[s]
    for z in range(n[2]):
        for y in range(n[1]):
            for x in range(n[0]):
                keys[k] = grid_cell(a, x, y, z, dims)
                vals[k] = s
                k += 1


@wp.kernel
def run_start_kernel(keys: wp.array(dtype=wp.int32), vals: wp.array(dtype=wp.int32), owner: wp.array(dtype=wp.int32),
                     new_run: wp.array(dtype=wp.int32)):
    """1 where a run starts: a new cell, a new object, or a gap in the segments."""
    e = wp.tid()
    flag = int(1)
    if e > 0:
        if keys[e] == keys[e - 1] and owner[vals[e]] == owner[vals[e - 1]] and vals[e] == vals[e - 1] + 1:
            flag = 0
    new_run[e] = flag


@wp.kernel
def run_write_kernel(keys: wp.array(dtype=wp.int32), vals: wp.array(dtype=wp.int32), owner: wp.array(dtype=wp.int32),
                     new_run: wp.array(dtype=wp.int32), run_id: wp.array(dtype=wp.int32), total: int,
                     items: wp.array(dtype=wp.vec3i), run_cell: wp.array(dtype=wp.int32)):
    """Each run's first entry writes (object, first segment, length) and the run's cell."""
    e = wp.tid()
    if new_run[e] == 1:
        end = e + 1
        while end < total and new_run[end] == 0:
            end += 1
        r = run_id[e] - 1
        items[r] = wp.vec3i(owner[vals[e]], vals[e], end - e)
        run_cell[r] = keys[e]


@wp.kernel
def grid_serial_kernel(keys: wp.array(dtype=wp.int32), vals: wp.array(dtype=wp.int32), total: int,
                       owner: wp.array(dtype=wp.int32), n_cells: int, slots: int, fill: wp.array(dtype=wp.int32),
                       entry_seg: wp.array(dtype=wp.int32), cell_start: wp.array(dtype=wp.int32),
                       items: wp.array(dtype=wp.vec3i), n_runs: wp.array(dtype=wp.int32)):
    """What the sort and run passes do on a GPU, in one CPU thread (launched with dim 1): the
    entries (cell, segment) of grid_fill_kernel, in segment order, counting-sorted by cell (a
    stable sort), then each cell's runs of consecutive segments of one object. fill: zeros, one
    per cell and one more."""
    for e in range(total):
        fill[keys[e] + 1] += 1
    for c in range(n_cells):  # fill[c]: the cell's first entry
        fill[c + 1] += fill[c]
    for e in range(total):
        c = keys[e]
        entry_seg[fill[c]] = vals[e]
        fill[c] += 1
    # fill[c] is now the cell's end, the next cell's first entry
    r = int(0)
    e = int(0)
    for c in range(n_cells):
        cell_start[c] = r
        prev = int(-2)
        while e < fill[c]:
            s = entry_seg[e]
            if s == prev + 1 and owner[s] == owner[prev]:
                items[r - 1] = wp.vec3i(items[r - 1][0], items[r - 1][1], items[r - 1][2] + 1)
            else:
                items[r] = wp.vec3i(owner[s], s, 1)
                r += 1
            prev = s
            e += 1
    for c in range(n_cells, slots + 1):
        cell_start[c] = r
    n_runs[0] = r


@wp.kernel
def cell_start_kernel(run_cell: wp.array(dtype=wp.int32), n_runs: int, cell_start: wp.array(dtype=wp.int32)):
    """cell_start[c]: the first run of a cell >= c (numpy's searchsorted, side left)."""
    c = wp.tid()
    lo = int(0)
    hi = n_runs
    while lo < hi:
        mid = (lo + hi) // 2
        if run_cell[mid] < c:
            lo = mid + 1
        else:
            hi = mid
    cell_start[c] = lo


@wp.kernel
def box_entries_kernel(lo: wp.array(dtype=wp.vec3d), hi: wp.array(dtype=wp.vec3d), origin: wp.vec3d,
                       cell: wp.float64, out: wp.array(dtype=wp.int64)):
    """The cells a box spans, unclipped, as prepare._grid_for counts them."""
    s = wp.tid()
    n = wp.int64(1)
    for k in range(3):
        n *= wp.int64(wp.floor((hi[s][k] - origin[k]) / cell) - wp.floor((lo[s][k] - origin[k]) / cell)) + wp.int64(1)
    out[s] = n


class DeviceOps:
    """`prepare`'s pair search and grid build on one Warp device (`prepare.NumpyOps` in numpy);
    `device.DevicePrepare` builds on the device-side steps (the methods on Warp arrays)."""

    REFITS = 32  # the tree of the segments' boxes is refitted this many frames, then built afresh
    CPU_PARTS = 2  # the CPU's pair search runs in this many launches at once (each on a core)

    def __init__(self, device):
        self.device = device
        self.capacity = 0  # segment pairs the pair search's output holds; grows when exceeded
        self.last_hits = 0  # segment pairs found by the last pair search (tests, tools)
        self._tree = None  # (segment count, lowers, uppers, wp.Bvh, refits): kept from frame to frame
        self._next = None  # tree_boxes' arrays for tree(): None to refit the kept tree

    # --- the segments' tree ------------------------------------------------------------------------
    def tree_boxes(self, n: int):
        """(lowers, uppers): float32 box arrays on the device for the next tree() to hold, which the
        caller fills: the kept tree's own when it has n boxes (an animation: it is refitted)."""
        tree = self._tree
        if tree is not None and tree[0] == n and tree[4] < self.REFITS:
            self._next = None
            return tree[1], tree[2]
        self._next = (wp.empty(n, dtype=wp.vec3, device=self.device), wp.empty(n, dtype=wp.vec3, device=self.device))
        return self._next

    def tree(self):
        """The wp.Bvh of the boxes tree_boxes gave: the last frame's refitted, or one built; both
        find the same pairs."""
        if self._next is None:
            n, lo_w, hi_w, bvh, refits = self._tree
            bvh.refit()
            self._tree = (n, lo_w, hi_w, bvh, refits + 1)
        else:
            lo_w, hi_w = self._next
            self._tree = (len(lo_w), lo_w, hi_w, wp.Bvh(lo_w, hi_w), 0)
            self._next = None
        return self._tree[3]

    def segment_hits(self, bvh, lo_w, hi_w, seg_a, seg_b, owner, rho, n_seg: int):
        """Segment pairs (i < j, of two objects) closer than rho_i + rho_j, on the device: (pairs
        (H,) vec2i, distances (H,) float64, H). seg_a, seg_b: vec3d; owner: int32; rho: float64."""
        dev = self.device
        inputs = [bvh.id, lo_w, hi_w, seg_a, seg_b, owner, rho]
        # on the CPU, parts of the segments at once, each with its own counter and outputs
        # (Warp's CPU atomics are not shared between launches)
        parts = self.CPU_PARTS if dev == "cpu" and n_seg >= 4096 else 1
        bounds = np.linspace(0, n_seg, parts + 1).astype(int)
        self.capacity = max(self.capacity, 4 * n_seg, 1024)
        while True:
            cap = self.capacity
            count = wp.zeros(parts, dtype=wp.int32, device=dev)
            out_seg = wp.empty(parts * cap, dtype=wp.vec2i, device=dev)
            out_dist = wp.empty(parts * cap, dtype=wp.float64, device=dev)

            def search(k, cap=cap, count=count, out_seg=out_seg, out_dist=out_dist):
                wp.launch(segment_pairs_kernel, dim=int(bounds[k + 1] - bounds[k]), device=dev,
                          inputs=[*inputs, count[k:k + 1], out_seg[k * cap:(k + 1) * cap],
                                  out_dist[k * cap:(k + 1) * cap], MAX_SEGMENT_PAIRS, int(bounds[k])])

            if parts > 1:
                with ThreadPoolExecutor(parts) as pool:
                    list(pool.map(search, range(parts)))
            else:
                search(0)
            counts = [int(c) for c in count.numpy()]
            hits = sum(counts)
            if hits > MAX_SEGMENT_PAIRS:
                raise SceneError(f"the blobs overlap too much: more than {MAX_SEGMENT_PAIRS} pairs of skeleton "
                                 "segments collide; spread them out or make them smaller")
            if max(counts) <= cap:
                break
            self.capacity = min(2 * max(counts), MAX_SEGMENT_PAIRS + 1)
        self.last_hits = hits
        if parts > 1:  # the parts' hits, one after another
            seg = wp.empty(max(hits, 1), dtype=wp.vec2i, device=dev)
            dist = wp.empty(max(hits, 1), dtype=wp.float64, device=dev)
            at = 0
            for k, c in enumerate(counts):
                if c:
                    wp.copy(seg, out_seg, at, k * cap, c)
                    wp.copy(dist, out_dist, at, k * cap, c)
                at += c
            return seg, dist, hits
        return out_seg, out_dist, hits

    def pairs(self, seg_a, seg_b, seg_owner, rho):
        """Object pairs (i < j, sorted) with D < rho_i + rho_j among them, and D of each.

        seg_a, seg_b: (S, 3) float64 segment ends; seg_owner: (S,) object of each segment;
        rho: (N,) float64 radius of each object. May return extra pairs with D >= rho_i + rho_j.
        """
        n_seg = len(seg_a)
        if n_seg < 2:
            return np.zeros((0, 2), np.int64), np.zeros(0)
        dev = self.device
        grow = rho[seg_owner][:, None]
        lo = np.minimum(seg_a, seg_b) - grow
        hi = np.maximum(seg_a, seg_b) + grow
        # float32 boxes for the tree, rounded outwards by far more than float32's spacing
        pad = 1e-6 * max(float(np.abs(lo).max()), float(np.abs(hi).max())) + 1e-30
        lo_w, hi_w = self.tree_boxes(n_seg)
        lo_w.assign((lo - pad).astype(np.float32))
        hi_w.assign((hi + pad).astype(np.float32))
        seg, dist, hits = self.segment_hits(
            self.tree(), lo_w, hi_w, wp.array(seg_a, dtype=wp.vec3d, device=dev),
            wp.array(seg_b, dtype=wp.vec3d, device=dev),
            wp.array(seg_owner.astype(np.int32), dtype=wp.int32, device=dev),
            wp.array(rho, dtype=wp.float64, device=dev), n_seg)
        if hits == 0:
            return np.zeros((0, 2), np.int64), np.zeros(0)
        seg, dist = seg.numpy()[:hits], dist.numpy()[:hits]
        return _min_per_pair(seg_owner[seg[:, 0]], seg_owner[seg[:, 1]], dist, len(rho))

    # --- the grid ----------------------------------------------------------------------------------
    def box_entries(self, lo, hi, origin, cell: float) -> int:
        """How many (cell, box) entries boxes lo, hi (vec3d arrays) make in a grid of cells `cell`
        wide from `origin`, unclipped (prepare._grid_for's count)."""
        dev = self.device
        n = len(lo)
        per = wp.empty(n, dtype=wp.int64, device=dev)
        wp.launch(box_entries_kernel, dim=n, device=dev,
                  inputs=[lo, hi, wp.vec3d(*(float(o) for o in origin)), wp.float64(cell), per])
        total = wp.empty(n, dtype=wp.int64, device=dev)
        wp.utils.array_scan(per, total, inclusive=True)
        return int(total[n - 1:].numpy()[0])

    def grid_device(self, lo, hi, owner, origin, cell: float, dims, far_cell: bool = False):
        """The grid of boxes lo, hi (vec3d arrays; owner int32) on the device: cell_start (C + 1
        ints, C + 2 with far_cell: an empty far list after the cells), items (K vec3i) and K."""
        dev = self.device
        n_seg = len(lo)
        n_cells = int(np.prod(dims))
        dims_v = wp.vec3i(*(int(d) for d in dims))
        origin_v = wp.vec3d(*(float(o) for o in origin))
        i0 = wp.empty(n_seg, dtype=wp.vec3i, device=dev)
        span = wp.empty(n_seg, dtype=wp.vec3i, device=dev)
        count = wp.empty(n_seg, dtype=wp.int32, device=dev)
        wp.launch(grid_span_kernel, dim=n_seg, device=dev,
                  inputs=[lo, hi, origin_v, wp.float64(cell), dims_v, i0, span, count])
        offset = wp.empty(n_seg, dtype=wp.int32, device=dev)
        wp.utils.array_scan(count, offset, inclusive=False)
        last = np.concatenate([offset[n_seg - 1:].numpy(), count[n_seg - 1:].numpy()])
        total = int(last.sum())  # entries: at most prepare.MAX_GRID_ENTRIES (see _grid_for)
        slots = n_cells + int(far_cell)  # cells whose start is written, the far list's included
        cpu = dev == "cpu"  # one serial pass for the sort and the runs: a CPU launch runs on one thread anyway
        keys = wp.empty(total if cpu else 2 * total, dtype=wp.int32, device=dev)  # radix sort's room: twice
        vals = wp.empty(total if cpu else 2 * total, dtype=wp.int32, device=dev)
        wp.launch(grid_fill_kernel, dim=n_seg, inputs=[i0, span, offset, dims_v, keys, vals], device=dev)
        if cpu:
            cell_start = wp.empty(slots + 1, dtype=wp.int32, device=dev)
            items = wp.empty(max(total, 1), dtype=wp.vec3i, device=dev)
            n_runs = wp.zeros(1, dtype=wp.int32, device=dev)
            wp.launch(grid_serial_kernel, dim=1, device=dev,
                      inputs=[keys, vals, total, owner, n_cells, slots,
                              wp.zeros(n_cells + 1, dtype=wp.int32, device=dev),
                              wp.empty(max(total, 1), dtype=wp.int32, device=dev), cell_start, items, n_runs])
            n_runs = int(n_runs.numpy()[0])
            return cell_start, items[:max(n_runs, 1)], n_runs
        wp.utils.radix_sort_pairs(keys, vals, total, end_bit=max(1, int(n_cells - 1).bit_length()))
        new_run = wp.empty(total, dtype=wp.int32, device=dev)
        wp.launch(run_start_kernel, dim=total, inputs=[keys, vals, owner, new_run], device=dev)
        run_id = wp.empty(total, dtype=wp.int32, device=dev)
        wp.utils.array_scan(new_run, run_id, inclusive=True)
        n_runs = int(run_id[total - 1:].numpy()[0])
        items = wp.empty(max(n_runs, 1), dtype=wp.vec3i, device=dev)
        run_cell = wp.empty(max(n_runs, 1), dtype=wp.int32, device=dev)
        wp.launch(run_write_kernel, dim=total, inputs=[keys, vals, owner, new_run, run_id, total, items, run_cell],
                  device=dev)
        cell_start = wp.empty(slots + 1, dtype=wp.int32, device=dev)
        wp.launch(cell_start_kernel, dim=slots + 1, inputs=[run_cell, n_runs, cell_start], device=dev)
        return cell_start, items, n_runs

    def grid(self, lo, hi, seg_owner, origin, cell, dims):
        """cell_start (C + 1,) int32 and items (K, 3) int32 exactly as `prepare.grid_runs_numpy`."""
        dev = self.device
        cell_start, items, n_runs = self.grid_device(
            wp.array(lo, dtype=wp.vec3d, device=dev), wp.array(hi, dtype=wp.vec3d, device=dev),
            wp.array(np.asarray(seg_owner, np.int32), dtype=wp.int32, device=dev), origin, cell, dims)
        return cell_start.numpy(), items.numpy()[:n_runs].reshape(-1, 3)


def _min_per_pair(a, b, dist, n):
    """Unique object pairs (min, max), sorted, and the smallest distance of each."""
    key = np.minimum(a, b).astype(np.int64) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    key, dist = key[order], dist[order]
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    key = key[first]
    return np.stack([key // n, key % n], axis=1), np.minimum.reduceat(dist, first)
