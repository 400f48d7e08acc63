"""The whole per-frame preparation on the renderer's Warp device: a `ValidScene` in, the kernels'
SceneData out, with no per-object work on the host.

`host.prepare` builds a host `Frame` (numpy, with its two big steps in `ops`);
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

from ..kernels.data import SceneData
from ..parameters import MODEL_ID
from ..scene import ValidScene
from ..upload import grid_scalars
from .host import Frame, object_flags
from .kernels import (
    Deform,
    bound_boxes_kernel,
    bounds_kernel,
    box_partial_kernel,
    centre_axis_kernel,
    compressions_kernel,
    count_partial_kernel,
    entries_kernel,
    gap_count_kernel,
    hit_keys_kernel,
    key_starts_kernel,
    pair_min_kernel,
    reduce_chunk,
    segment_count_kernel,
    segments_kernel,
    stats_kernel,
)
from .ops import DeviceOps
from .policy import BOUND_GROWTH, BOUND_GROWTH_RHO, FAR_GAP_CELLS, MAX_NEIGHBOURS, first_cell, grid_fits, grid_for


@dataclass
class DeviceFrame:
    """A prepared frame whose arrays stay on the device: prepare.Frame's fields as Warp arrays
    (no far list, no tapering), and the SceneData that views them."""

    scene_data: SceneData
    arrays: dict  # prepare.Frame's array fields by name: Warp arrays on the device
    scalars: dict  # and its other fields

    def host(self) -> Frame:
        """The same frame on the host, as prepare.prepare returns it (tests, tools)."""
        a = {k: v.numpy() for k, v in self.arrays.items()}
        f32 = np.float32
        m, p = self.scalars["neighbours"], self.scalars["pairs"]
        return Frame(
            **{k: v for k, v in self.scalars.items() if k not in ("neighbours", "pairs")},
            seg_a=a["seg_a"].astype(f32), seg_b=a["seg_b"].astype(f32), seg_d=a["seg_d"], seg_w=a["seg_w"],
            tapered=False, obj_seg=a["obj_seg"], obj_par=a["obj_par"], obj_bound=a["obj_bound"],
            obj_color=a["obj_color"], obj_flags=a["obj_flags"], obj_nbr=a["obj_nbr"],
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
                  inputs=[params, nbr_count, nbr_start, nbr_sup, model, iso, 1.0 + BOUND_GROWTH,
                          BOUND_GROWTH_RHO, obj_nbr, bound, bound32, obj_par, bad])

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
        if st[7] > MAX_NEIGHBOURS or st[8] != 0:
            return None  # prepare words the error
        cell_hint = first_cell(median)
        if not grid_fits(hi_all - lo_all, cell_hint) and self._gaps(blo, bhi, n_seg, cell_hint):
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
        obj_flags = up(object_flags(scene), int, np.int32)
        if n_items == 0:  # an empty item list marks an empty scene for the kernel
            items = wp.empty((0,), dtype=wp.vec3i, device=dev)
        arrays = dict(seg_a=seg_a, seg_b=seg_b, seg_d=seg_d, seg_w=seg_w, obj_seg=obj_seg, obj_par=obj_par,
                      obj_bound=bound32, obj_color=obj_color, obj_flags=obj_flags, obj_nbr=obj_nbr,
                      nbr_obj=nbr_obj, nbr_par=nbr_par, nbr_coef=nbr_coef, pairs=pair, pair_delta=delta,
                      cell_start=cell_start, cell_items=items)
        sd = SceneData()
        sd.model, sd.iso, sd.c, sd.dt, sd.tol = model, iso, scalars["c"], scalars["dt"], scalars["tol"]
        sd.seg_a, sd.seg_d, sd.seg_w, sd.tapered = seg_a32, seg_d, seg_w, 0
        sd.obj_seg, sd.obj_par, sd.obj_bound = obj_seg, obj_par, bound32
        sd.obj_color, sd.obj_flags = obj_color, obj_flags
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
                      inputs=[keys, float(FAR_GAP_CELLS * cell_hint), axis, count])
        return bool(count.numpy().any())

    def _grid_for(self, lo_all, hi_all, cell_hint, blo, bhi):
        """policy.grid_for's origin, cell and dims, its count of entries taken on the device."""
        return grid_for(lo_all, hi_all, cell_hint, lambda origin, cell: self.ops.box_entries(blo, bhi, origin, cell))
