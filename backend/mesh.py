"""The deformed blobs as a triangle mesh (docs/math.md section 11).

    mesh = extract(renderer, scene)                  # one mesh of the whole union
    mesh = extract(renderer, scene, separate=True)   # each blob its own closed mesh
    mesh.vertices, mesh.normals, mesh.triangles, mesh.triangle_blob, mesh.vertex_blob

The field is sampled on the renderer's device on a lattice of spacing `voxel` (origin at 0), in
blocks of 8^3 cells kept only where a blob's bound rho+ reaches (never a dense grid over the
scene). The cells whose corners lie on both sides of the surface go to Warp's sparse marching
cubes, which shares the vertices of neighbouring cells, so the mesh is closed. Each vertex is
then moved onto the surface along its lattice edge (regula falsi with a bisection fallback), and
its normal comes from the analytic gradient.

Where two colliding blobs leave a groove thinner than two voxels at a contact's rim, the
lattice points in it count as inside (kernels.regions.mesh_groove_kernel), so marching cubes
closes it everywhere rather than in places, which made handles; those vertices (Mesh.groove) lie
within a voxel of the surface.

With `separate`, blob b's mesh bounds the part of the union it owns: its value there is v_b less
the largest other value (kernels.regions.region_value). Across a contact surface that is the exact
negative of the other blob's value, so the two meshes meet on the same vertices: no gap and no
overlap.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from .checks import SceneError
from .scene import ValidScene, valid_scene

VOXEL_FRACTION = 1.0 / 16.0  # the default voxel: the smallest blob radius over 16
DEFAULT_MAX_TRIANGLES = 4_000_000
SPARSE_MARCHING_CUBES = "warp.geometry.sparse_marching_cubes"  # the Warp module of its sparse marching cubes
REFINE_STEPS = 8  # regula falsi steps along a lattice edge (the tests: within voxel / 1000 at the median)
SPLIT_MIN_CELLS = 200_000  # from this many surface cells the CPU polygonises two halves at once
MIN_MAX_BLOCKS = 65536  # lattice blocks a mesh may take at least (2 KB each); else max_triangles / 8


@dataclass
class Mesh:
    """Triangles (T, 3) into vertices (V, 3); per-vertex normals and blob; per-triangle blob.
    Blobs are indices into `names` and `colors` (the scene's objects). In a separate mesh no
    vertex is shared between blobs."""

    vertices: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    vertex_blob: np.ndarray
    triangle_blob: np.ndarray
    names: list = field(default_factory=list)
    colors: np.ndarray = None
    voxel: float = 0.0
    separate: bool = False
    # (V,) True where a vertex closes a groove thinner than two voxels between colliding blobs
    # (kernels.regions.mesh_groove_kernel): within a voxel of the surface rather than on it
    groove: np.ndarray = None

    @property
    def vertex_colors(self) -> np.ndarray:
        """(V, 3) each vertex's blob colour (linear RGB)."""
        if len(self.vertices) == 0:
            return np.zeros((0, 3), np.float32)
        return np.asarray(self.colors, np.float32)[np.maximum(self.vertex_blob, 0)]

    def part(self, blob: int) -> Mesh:
        """The triangles of one blob, with only the vertices they use."""
        tri = self.triangles[self.triangle_blob == blob]
        used, inverse = np.unique(tri.ravel(), return_inverse=True)
        return Mesh(self.vertices[used], self.normals[used], inverse.reshape(-1, 3).astype(np.int32),
                    self.vertex_blob[used], np.full(len(tri), blob, np.int32), self.names, self.colors, self.voxel,
                    self.separate, None if self.groove is None else self.groove[used])

    def blobs(self) -> list:
        """The blobs that have triangles, in order."""
        return [int(b) for b in np.unique(self.triangle_blob)]


def warp_modules() -> list:
    """Warp's own modules that a mesh loads (its sparse marching cubes), which prebuilt.py ships
    beside ours; [] if this Warp does not lay them out so."""
    import warp as wp

    try:
        import warp.geometry  # noqa: F401  (registers Warp's geometry modules)
    except ImportError:
        return []
    module = wp.get_module(SPARSE_MARCHING_CUBES)  # by its public name: Warp's kernels live there
    return [module] if module.kernels else []


def default_voxel(scene: ValidScene) -> float:
    """The smallest blob radius (rho, its distance surface at rest; a tapered line's thinnest) over 16."""
    scene = valid_scene(scene)
    if scene.num_objects == 0:
        raise SceneError("mesh: the scene has no blobs")
    return scene.thinnest * VOXEL_FRACTION


def check_voxel(voxel) -> float:
    try:
        v = float(voxel)
    except (TypeError, ValueError):
        raise SceneError(f"mesh: voxel must be a number, got {voxel!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise SceneError(f"mesh: voxel must be a positive length, got {voxel!r}")
    return v


KEY_BITS = 21  # bits per axis of a packed block coordinate
MESH_OUTSIDE, MESH_INSIDE = -1, -2  # kernels.regions': a missing neighbour block beyond the bounds, or inside
KEY_HALF = 1 << (KEY_BITS - 1)
MAX_CANDIDATES = 1 << 28  # blocks the segments' boxes may hold in all (a byte each: Blocks)
DENSE_MAX = 1 << 22  # blocks in the box of a region's up to which its neighbours are read from a table (16 MB)


class Blocks:
    """The lattice blocks each blob's bound rho+ reaches, and which of them lie wholly inside its
    undeformed blob (r < rho), each decided by the block's box. Inside an undeformed blob the
    union is inside (the seam rule, docs/math.md 5), so such a block holds no surface of the
    union, nor of that blob's own part when no other bound reaches it: neither is evaluated."""

    def __init__(self, renderer, frame, block_size: float):
        wp = renderer.wp
        dev = renderer.device
        # per segment, in world units: the bound tube of its widest end (a margin for the kernels'
        # float32 distances), and the undeformed tube of its thinnest
        owner = np.repeat(np.arange(frame.num_objects), frame.obj_seg[:, 1].astype(np.int64))
        w0 = frame.seg_w[:, 0].astype(np.float64)
        w1 = w0 + frame.seg_w[:, 1].astype(np.float64)
        bound = frame.obj_bound.astype(np.float64)[owner] * 1.001 * np.maximum(w0, w1)
        rho_in = frame.obj_par[:, 3].astype(np.float64)[owner] * (1.0 - 1e-4) * np.minimum(w0, w1)
        seg_a, seg_b = frame.seg_a.astype(np.float64), frame.seg_b.astype(np.float64)
        # each segment's box of blocks its bound tube may reach; every block of it a candidate
        reach = (bound + 0.5 * np.sqrt(3.0) * block_size)[:, None]
        lo = np.floor((np.minimum(seg_a, seg_b) - reach) / block_size).astype(np.int64)
        hi = np.floor((np.maximum(seg_a, seg_b) + reach) / block_size).astype(np.int64)
        if np.any(np.abs(lo) >= KEY_HALF - 1) or np.any(np.abs(hi) >= KEY_HALF - 1):
            raise SceneError("mesh: the voxel is too small for where the blobs are (more than a million "
                             "blocks from the origin); use a larger voxel")
        span = hi - lo + 1
        counts = span.prod(axis=1)
        start = np.cumsum(counts) - counts
        total = int(counts.sum())
        if total > MAX_CANDIDATES:  # (blocks grow as the voxel's cube shrinks)
            voxel = block_size / int(renderer.kernels.MESH_BLOCK)
            raise SceneError(f"mesh: the blobs' bounds span more than {MAX_CANDIDATES:,} lattice blocks at voxel "
                             f"{voxel:g}; use a larger voxel (about {voxel * (total / MAX_CANDIDATES) ** (1 / 3):.3g} "
                             "or more)")
        # each candidate's flag on the device (mesh_blocks_kernel): beyond the bound, reached, or inside
        flags = wp.empty(max(total, 1), dtype=wp.int8, device=dev)
        if total:
            k = renderer.kernels
            renderer.launcher.launch_split(
                k.mesh_blocks_kernel, total,
                [wp.array(seg_a, dtype=wp.vec3d, device=dev), wp.array(seg_b, dtype=wp.vec3d, device=dev),
                 wp.array(lo.astype(np.int32), dtype=wp.vec3i, device=dev),
                 wp.array(span.astype(np.int32), dtype=wp.vec3i, device=dev),
                 wp.array(start.astype(np.int32), dtype=int, device=dev),
                 wp.array(bound, dtype=wp.float64, device=dev), wp.array(rho_in, dtype=wp.float64, device=dev),
                 wp.float64(block_size)], [flags])
        flag = flags.numpy()[:total]
        rows = np.flatnonzero(flag)
        seg = np.searchsorted(start, rows, side="right") - 1
        local = rows - start[seg]
        sy, sz = span[seg, 1], span[seg, 2]
        grid = lo[seg] + np.column_stack([local // (sy * sz), (local // sz) % sy, local % sz])
        objs = owner[seg].astype(np.int32)
        inner = flag[rows] == 2
        keys = self.pack(grid)
        # one entry per (block, blob): inside the blob if any of its segments says so
        order = np.lexsort((~inner, objs, keys))  # per (key, obj), an inner entry first
        keys, objs, inner = keys[order], objs[order], inner[order]
        first = np.ones(len(keys), bool)
        first[1:] = (keys[1:] != keys[:-1]) | (objs[1:] != objs[:-1])
        self.keys, self.objs, self.inner = keys[first], objs[first], inner[first]
        # blocks more than one blob's bound reaches
        ukeys, counts = np.unique(self.keys, return_counts=True)
        self.shared = counts[np.searchsorted(ukeys, self.keys)] > 1
        by_obj = np.argsort(self.objs, kind="stable")
        bounds = np.searchsorted(self.objs[by_obj], np.arange(frame.num_objects + 1))
        self._rows = [by_obj[bounds[i]:bounds[i + 1]] for i in range(frame.num_objects)]
        self._shared_keys = None  # (meeting's, found at its first call)

    @staticmethod
    def pack(c: np.ndarray) -> np.ndarray:
        c = c.astype(np.int64) + KEY_HALF
        return (c[:, 0] << (2 * KEY_BITS)) | (c[:, 1] << KEY_BITS) | c[:, 2]

    @staticmethod
    def unpack(k: np.ndarray) -> np.ndarray:
        mask = (1 << KEY_BITS) - 1
        return (np.stack([k >> (2 * KEY_BITS), (k >> KEY_BITS) & mask, k & mask], axis=1) - KEY_HALF).astype(np.int32)

    def union(self):
        """(blocks (K, 3), neighbours (K, 7), around (K, 27)) of the union's region: the blocks that
        may hold its surface, region_neighbours of each, and region_around of each (the micro
        voids' search reads the points around a point, below it too)."""
        inside = np.unique(self.keys[self.inner])
        keys = np.setdiff1d(np.unique(self.keys), inside, assume_unique=True)
        return self.unpack(keys), self.region_neighbours(keys, inside), self.region_around(keys, inside)

    def of_blob(self, b: int):
        """(blocks (K, 3), neighbours (K, 7)) of blob b's part: the blocks that may hold its
        surface, and region_neighbours of each."""
        rows = self._rows[b]
        keep = ~self.inner[rows] | self.shared[rows]
        keys = self.keys[rows[keep]]  # ascending (the entries are sorted by key)
        return self.unpack(keys), self.region_neighbours(keys, self.keys[rows[~keep]])

    def meeting(self, blocks: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
        """The indices of the region's `blocks` (with their region_neighbours) where two blobs may
        meet within two lattice steps: those more than one blob's bound reaches, and those whose
        neighbour across +x, +y or +z is (kernels.regions.mesh_groove_kernel looks that far)."""
        if self._shared_keys is None:
            self._shared_keys = np.unique(self.keys[self.shared])
        shared_keys = self._shared_keys
        keys = self.pack(blocks)
        pos = np.minimum(np.searchsorted(shared_keys, keys), max(len(shared_keys) - 1, 0))
        shared = shared_keys[pos] == keys if len(shared_keys) else np.zeros(len(keys), bool)
        near = shared.copy()
        for bits in (1, 2, 4):
            j = neighbours[:, bits - 1]
            near |= (j >= 0) & shared[np.maximum(j, 0)]
        return np.flatnonzero(near).astype(np.int32)

    @staticmethod
    def _neighbour_blocks(keys: np.ndarray, inside: np.ndarray, steps) -> np.ndarray:
        """(K, len(steps)) int32: for each of the sorted `keys` and each block step (dx, dy, dz),
        the index among them of the block there, MESH_INSIDE where that block is in `inside`
        (skipped, wholly inside an undeformed blob), or MESH_OUTSIDE (no bound reaching the
        region reaches it: its points are beyond them). Read from a dense table of the blocks' box
        where that box (with a block around it) has at most DENSE_MAX blocks, else by a search."""
        out = np.full((len(keys), len(steps)), MESH_OUTSIDE, np.int32)
        if not len(keys):
            return out
        known = np.concatenate([keys, inside])
        label = np.concatenate([np.arange(len(keys), dtype=np.int32), np.full(len(inside), MESH_INSIDE, np.int32)])
        at = Blocks.unpack(known).astype(np.int64)
        lo = at.min(axis=0) - 1
        dims = at.max(axis=0) - lo + 2
        if int(np.prod(dims)) <= DENSE_MAX:
            stride = np.array([dims[1] * dims[2], dims[2], 1])
            table = np.full(int(np.prod(dims)), MESH_OUTSIDE, np.int32)
            flat = (at - lo) @ stride
            table[flat] = label
            for col, step in enumerate(steps):
                out[:, col] = table[flat[:len(keys)] + int(np.dot(step, stride))]
            return out
        order = np.argsort(known, kind="stable")
        known, label = known[order], label[order]
        for col, (dx, dy, dz) in enumerate(steps):
            nk = keys + ((dx << (2 * KEY_BITS)) + (dy << KEY_BITS) + dz)
            pos = np.minimum(np.searchsorted(known, nk), len(known) - 1)
            out[:, col] = np.where(known[pos] == nk, label[pos], MESH_OUTSIDE)
        return out

    @classmethod
    def region_neighbours(cls, keys: np.ndarray, inside: np.ndarray) -> np.ndarray:
        """(K, 7): _neighbour_blocks across +x, +y, +x+y, +z, +x+z, +y+z, +x+y+z (bit 1 x, 2 y, 4 z,
        less one)."""
        return cls._neighbour_blocks(keys, inside, [(b & 1, (b >> 1) & 1, b >> 2) for b in range(1, 8)])

    @classmethod
    def region_around(cls, keys: np.ndarray, inside: np.ndarray) -> np.ndarray:
        """(K, 27): _neighbour_blocks at every step in {-1, 0, 1}^3, column (dx + 1) + 3 (dy + 1) +
        9 (dz + 1) (13: the block itself)."""
        return cls._neighbour_blocks(keys, inside, [(c % 3 - 1, c // 3 % 3 - 1, c // 9 - 1) for c in range(27)])


def _edge_keys(lo: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """One int64 per lattice edge of one x plane (its lower end's y and z, and its axis; lattice
    coordinates stay within 2^24, Blocks)."""
    c = lo.astype(np.int64) + (1 << 29)
    return ((c[:, 1] << 30) | c[:, 2]) << 2 | axis.astype(np.int64)


def _edges_of(vertices: np.ndarray, voxel: float):
    """Each vertex's lattice edge (marching cubes puts it on one): its lower end and axis."""
    u = vertices.astype(np.float64) / voxel
    r = np.round(u)
    axis = np.argmax(np.abs(u - r), axis=1)
    lo = r.copy()
    rows = np.arange(len(u))
    lo[rows, axis] = np.floor(u[rows, axis])
    return lo.astype(np.int32), axis.astype(np.int32)


def _timed(state, phase, t0):
    t1 = time.perf_counter()
    state["ms"][phase] = state["ms"].get(phase, 0.0) + (t1 - t0) * 1e3
    return t1


def _extract_region(renderer, sd, lattice_blocks, blob: int, voxel: float, state: dict, far: float):
    """Vertices (V,) vec3 and triangles (3 T,) int, Warp arrays on the renderer's device, of one
    region (blob b's part, or the union for -1), or None where it has no surface; all on the device:
    the lattice values of its blocks, the cells they cross the surface in, Warp's sparse marching
    cubes on those."""
    import warp.geometry as wpg

    wp = renderer.wp
    dev = renderer.device
    k = renderer.kernels
    B = int(k.MESH_BLOCK)
    t = time.perf_counter()
    if blob < 0:
        blocks, neighbours, around = lattice_blocks.union()
    else:
        blocks, neighbours = lattice_blocks.of_blob(blob)
    t = _timed(state, "blocks", t)
    state["blocks"] += len(blocks)
    if len(blocks) > state["max_blocks"]:
        raise SceneError(f"mesh: the lattice needs {len(blocks):,} blocks of 8^3 cells at voxel {voxel:g} (at most "
                         f"{state['max_blocks']:,} for this triangle budget); use a larger voxel (about "
                         f"{voxel * np.sqrt(len(blocks) / state['max_blocks']):.3g} or more)")
    capacity = max(1, state["max_triangles"] // 2 - state["cells"])
    # on the CPU, whose launches are serial, the cells are found in parts, one per thread, each
    # with its own count and slots (Warp's CPU atomics assume one launch at a time)
    n_parts = renderer.launcher.threads if dev == "cpu" and len(blocks) >= 2 * renderer.launcher.threads else 1
    counts = [wp.zeros(1, dtype=int, device=dev) for _ in range(n_parts)]
    P = int(k.MESH_BLOCK_POINTS)
    # every block's own points, then each block's cells with its neighbours' faces
    values = wp.empty(max(1, len(blocks)) * P, dtype=float, device=dev)
    if len(blocks):
        owners = wp.empty(len(blocks) * P, dtype=int, device=dev)
        blocks_d = wp.array(blocks, dtype=wp.vec3i, device=dev)
        renderer.launcher.launch_split(k.mesh_lattice_kernel, len(blocks) * int(k.MESH_LATTICE_THREADS),
                                       [sd, int(blob), blocks_d, wp.vec3(0.0, 0.0, 0.0), float(voxel)],
                                       [values, owners])
        neighbours_d = wp.array(neighbours.ravel(), dtype=int, device=dev)
        meeting = lattice_blocks.meeting(blocks, neighbours)
        if len(meeting):
            meeting_d = wp.array(meeting, dtype=int, device=dev)
            renderer.launcher.launch_split(k.mesh_groove_kernel, len(meeting) * P,
                                           [sd, int(blob), blocks_d, neighbours_d, meeting_d, owners,
                                            wp.vec3(0.0, 0.0, 0.0), float(voxel)], [values])
        del owners
        if blob < 0:  # a micro void's points are taken as inside: its cells close over it
            _fill_micro_voids(renderer, blocks, around, values)
        slots = [(wp.empty(capacity, dtype=wp.vec3i, device=dev), wp.empty(8 * capacity, dtype=float, device=dev))
                 for _ in range(n_parts)]
        bounds = np.linspace(0, len(blocks), n_parts + 1).astype(int)

        def find_cells(part, values):
            k0, k1 = int(bounds[part]), int(bounds[part + 1])
            wp.launch(k.mesh_cells_kernel, dim=(k1 - k0) * B ** 3, device=dev,
                      inputs=[values, neighbours_d, blocks_d, k0, float(far), capacity, counts[part], *slots[part]])

        if n_parts == 1:
            find_cells(0, values)
        else:
            renderer.launcher.run_all([partial(find_cells, i, values) for i in range(n_parts)])
    found_parts = [int(c.numpy()[0]) for c in counts] if len(blocks) else [0]
    found = sum(found_parts)
    t = _timed(state, "lattice and cells", t)
    state["cells"] += found
    if max(found_parts) > capacity or 2 * state["cells"] > state["max_triangles"]:
        raise SceneError(f"mesh: more than {state['max_triangles']:,} triangles at voxel {voxel:g}; "
                         f"use a larger voxel (about {voxel * np.sqrt(2 * state['cells'] / state['max_triangles']):.3g}"
                         " or more), or raise the triangle budget")
    if found == 0:
        return None
    del values  # (its memory, and the slots', back for marching cubes)
    # on the host: the CPU's parts (in the blocks' order, as one launch would have them)
    if n_parts > 1:
        cells_np = np.concatenate([c.numpy()[:f] for (c, _), f in zip(slots, found_parts)])
        corners_np = np.concatenate([v.numpy()[:8 * f] for (_, v), f in zip(slots, found_parts)])
        del slots
        if found >= SPLIT_MIN_CELLS:  # the CPU's marching cubes in two threads
            vertices, triangles = _polygonise_halves(wp, cells_np, corners_np, voxel)
            _timed(state, "marching cubes", t)  # (the CPU's Warp arrays alias numpy's)
            return (wp.array(vertices, dtype=wp.vec3, device=dev, copy=False),
                    wp.array(triangles.ravel(), dtype=int, device=dev, copy=False))
        cells = wp.array(cells_np, dtype=wp.vec3i, device=dev)
        corners = wp.array(corners_np, dtype=float, device=dev)
    else:
        cells, corners = slots[0][0][:found], slots[0][1][:8 * found]
    result = wpg.sparse_marching_cubes_from_cells(cells, corners, origin=(0.0, 0.0, 0.0), cell_width=float(voxel),
                                                  threshold=0.0, device=dev)
    _timed(state, "marching cubes", t)
    return result


VOID_MAX_POINTS = 8  # a pocket of at most this many lattice points outside the surface, wholly inside: a micro void
# the six axis steps, in the order of mesh_enclosed_kernel's bits
AXIS_STEPS = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)], np.int64)


def micro_voids(points: np.ndarray, outside: np.ndarray) -> np.ndarray:
    """Which of the enclosed lattice points (points (E, 3): outside the surface, every cell around
    each on the surface; outside (E,) bits: which of its AXIS_STEPS neighbours are outside too)
    lie in a micro void: a pocket of at most VOID_MAX_POINTS such points, joined along lattice
    edges, none of them next to an outside point that is not enclosed (so the union encloses it),
    as a contact's rim can leave between two blobs' bulges. Marching cubes would close each in a
    tiny inward shell. Returns a mask over the points."""
    e = len(points)
    if not e:
        return np.zeros(0, bool)
    pts = np.asarray(points, np.int64)
    lo = pts.min(axis=0) - 1
    span = pts.max(axis=0) - lo + 2

    def key(q):
        return ((q[..., 2] - lo[2]) * span[1] + (q[..., 1] - lo[1])) * span[0] + (q[..., 0] - lo[0])

    keys = key(pts)
    order = np.argsort(keys)
    near = key(pts[:, None, :] + AXIS_STEPS[None, :, :])  # (E, 6)
    at = order[np.minimum(np.searchsorted(keys[order], near), e - 1)]
    is_outside = (np.asarray(outside, np.int64)[:, None] >> np.arange(6)) & 1 != 0
    is_enclosed = keys[at] == near
    parent = list(range(e))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    opened = np.any(is_outside & ~is_enclosed, axis=1)  # next to the open outside
    rows, cols = np.nonzero(is_outside & is_enclosed)
    for a, b in zip(rows.tolist(), at[rows, cols].tolist()):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[rb] = ra
    roots = np.array([find(a) for a in range(e)])
    size = np.bincount(roots, minlength=e)
    open_root = np.zeros(e, bool)
    open_root[roots[opened]] = True
    return (size[roots] <= VOID_MAX_POINTS) & ~open_root[roots]


def _fill_micro_voids(renderer, blocks, around, values):
    """The union's micro voids (micro_voids) taken as inside in the lattice's values, before its
    cells are found: the enclosed points are found on the device (kernels.regions.
    mesh_enclosed_kernel), their pockets on the host (few points: thin grooves and voids)."""
    wp = renderer.wp
    dev = renderer.device
    k = renderer.kernels
    P = int(k.MESH_BLOCK_POINTS)
    around_d = wp.array(around.ravel(), dtype=int, device=dev)
    n = len(blocks) * P
    marks, enclosed, rank = (wp.empty(n, dtype=int, device=dev) for _ in range(3))
    renderer.launcher.launch_split(k.mesh_enclosed_kernel, n, [values, around_d], [marks, enclosed])
    wp.utils.array_scan(enclosed, rank, inclusive=True)
    count = int(rank[n - 1:].numpy()[0])
    if not count:
        return
    slots_d, bits_d = wp.empty(count, dtype=int, device=dev), wp.empty(count, dtype=int, device=dev)
    renderer.launcher.launch_split(k.mesh_gather_kernel, n, [marks, enclosed, rank], [slots_d, bits_d])
    slots, bits = slots_d.numpy(), bits_d.numpy()
    B = int(k.MESH_BLOCK)
    local = slots % P
    points = (blocks[slots // P].astype(np.int64) * B
              + np.column_stack([local % B, local // B % B, local // (B * B)]))
    void = micro_voids(points, bits)
    if void.any():
        renderer.launcher.launch_split(k.mesh_fill_kernel, int(void.sum()),
                                       [wp.array(slots[void].astype(np.int32), dtype=int, device=dev)], [values])


def _polygonise_halves(wp, cells: np.ndarray, corners: np.ndarray, voxel: float):
    """Warp's sparse marching cubes on the CPU, whose launches are serial, on the two halves of
    the cells (split across x) in two threads, the vertices of the plane they share then welded:
    both halves interpolate them from the same corner values, so they are the same float32
    points."""
    import warp.geometry as wpg

    split = int(np.median(cells[:, 0]))
    low = cells[:, 0] < split

    def run(mask):
        c = np.ascontiguousarray(cells[mask])
        v = np.ascontiguousarray(corners.reshape(-1, 8)[mask]).ravel()
        if not len(c):
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
        verts, idx = wpg.sparse_marching_cubes_from_cells(wp.array(c, dtype=wp.vec3i, device="cpu"),
                                                          wp.array(v, dtype=float, device="cpu"),
                                                          origin=(0.0, 0.0, 0.0),
                                                          cell_width=float(voxel), threshold=0.0, device="cpu")
        return verts.numpy().reshape(-1, 3).astype(np.float32), idx.numpy().reshape(-1, 3).astype(np.int32)

    with ThreadPoolExecutor(2) as pool:
        (va, ta), (vb, tb) = pool.map(run, (low, ~low))
    # the same lattice edge is the same vertex (each call computes positions from its own offset,
    # so they differ in the last bits): match the halves' vertices on the shared plane by edge
    lo_a, ax_a = _edges_of(va, voxel)
    on_a = np.flatnonzero((lo_a[:, 0] == split) & (ax_a != 0))
    key_a = _edge_keys(lo_a[on_a], ax_a[on_a])
    lo_b, ax_b = _edges_of(vb, voxel)
    key_b = _edge_keys(lo_b, ax_b)
    order = np.argsort(key_a)
    pos = np.minimum(np.searchsorted(key_a[order], key_b), max(len(order) - 1, 0))
    matched = (key_a[order][pos] == key_b) & (lo_b[:, 0] == split) if len(order) else np.zeros(len(vb), bool)
    remap = np.empty(len(vb), np.int64)
    remap[matched] = on_a[order[pos[matched]]]
    remap[~matched] = len(va) + np.arange(int((~matched).sum()))
    vertices = np.concatenate([va, vb[~matched]])
    triangles = np.concatenate([ta, remap[tb].astype(np.int32)])
    return vertices, triangles


def _adopt_owners(vertex_blob, triangles, rounds: int = 4):
    """Vertices with no owner (-1: a closed groove's, beyond every bound) take one of a triangle's
    other vertices, in place, spreading up to `rounds` triangles from an owned vertex."""
    for _ in range(rounds):
        o = vertex_blob[triangles]
        lost = o < 0
        if not lost.any():
            return
        near = np.where(o[:, 1] >= 0, o[:, 1], np.where(o[:, 2] >= 0, o[:, 2], o[:, 0]))
        near = np.where(o[:, 0] >= 0, o[:, 0], near)
        rows, cols = np.nonzero(lost & (near >= 0)[:, None])
        if not len(rows):
            return
        vertex_blob[triangles[rows, cols]] = near[rows]


def _fill_flat_normals(vertices, triangles, normals):
    """Where the gradient gives no direction (zero), the area-weighted normal of the faces around."""
    flat = (normals[:, 0] == 0) & (normals[:, 1] == 0) & (normals[:, 2] == 0)
    rows = np.flatnonzero(flat)
    if not len(rows):
        return
    slot = np.full(len(vertices), -1, np.int64)  # each flat vertex's row in the sums
    slot[rows] = np.arange(len(rows))
    near = slot[triangles]
    tri = triangles[(near >= 0).any(axis=1)]
    near = slot[tri]
    v0 = vertices[tri[:, 0]]
    e1, e2 = (vertices[tri[:, 1]] - v0).T, (vertices[tri[:, 2]] - v0).T
    # each face's cross product, by components (np.cross's float32 products, in its order)
    face = [(e1[(c + 1) % 3] * e2[(c + 2) % 3] - e1[(c + 2) % 3] * e2[(c + 1) % 3]).astype(np.float64)
            for c in range(3)]
    acc = np.zeros((len(rows), 3))
    for k in range(3):  # each face's area-weighted normal onto its flat corners (others to a spare bin)
        to = np.where(near[:, k] >= 0, near[:, k], len(rows))
        for c in range(3):
            acc[:, c] += np.bincount(to, weights=face[c], minlength=len(rows) + 1)[:-1]
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    normals[rows] = np.where(length > 0, acc / np.maximum(length, 1e-30), 0.0).astype(np.float32)


def extract(renderer, scene, voxel: float | None = None, separate: bool = False,
            max_triangles: int = DEFAULT_MAX_TRIANGLES, stats: dict | None = None) -> Mesh:
    """The deformed blobs of `scene` as a Mesh (see the module's docstring), on the renderer's
    device. `voxel` defaults to default_voxel(scene); more than `max_triangles` triangles (or
    the lattice cells that would make them) is refused with a SceneError naming a voxel that fits.
    `stats`, when given, receives the blocks and surface cells it took."""
    scene = valid_scene(scene)
    voxel = default_voxel(scene) if voxel is None else check_voxel(voxel)
    if int(max_triangles) < 1:
        raise SceneError(f"mesh: the triangle budget must be at least 1, got {max_triangles!r}")
    wp = renderer.wp
    dev = renderer.device
    k = renderer.kernels
    n = scene.num_objects
    if n == 0:
        raise SceneError("mesh: the scene has no blobs")
    if scene.deformation.preserve_volume:
        frame, sd = renderer.preserving_volume(scene)
    else:
        frame = renderer.prepare(scene)
        sd = renderer.upload(frame)
    state = {"cells": 0, "blocks": 0, "max_triangles": int(max_triangles), "ms": {},
             "max_blocks": max(MIN_MAX_BLOCKS, int(max_triangles) // 8)}
    t0 = time.perf_counter()
    blocks = Blocks(renderer, frame, int(k.MESH_BLOCK) * voxel)
    _timed(state, "blocks", t0)
    parts = []
    for blob in (range(n) if separate else [-1]):
        part = _extract_region(renderer, sd, blocks, blob, voxel, state, far=max(float(frame.iso), 1e-3))
        if part is not None and part[1].shape[0]:
            parts.append((blob, *part))
    if stats is not None:
        stats.update(blocks=state["blocks"], cells=state["cells"])
    if not parts:
        empty3 = np.zeros((0, 3), np.float32)
        return Mesh(empty3, empty3.copy(), np.zeros((0, 3), np.int32), np.zeros(0, np.int32), np.zeros(0, np.int32),
                    list(scene.names), np.asarray(scene.color, np.float32), voxel, separate, np.zeros(0, bool))
    t = time.perf_counter()
    if len(parts) == 1:  # (one region's, as the union's: its arrays stay on the device)
        pts, tris = parts[0][1], parts[0][2]
        blobs = wp.full(pts.shape[0], parts[0][0], dtype=int, device=dev)
    else:  # the blobs' own meshes, one after another
        sizes = np.cumsum([0] + [p[1].shape[0] for p in parts])
        pts = wp.array(np.concatenate([p[1].numpy() for p in parts]), dtype=wp.vec3, device=dev)
        tris = wp.array(np.concatenate([p[2].numpy() + int(o) for p, o in zip(parts, sizes)]), dtype=int, device=dev)
        blobs = wp.array(np.repeat(np.array([p[0] for p in parts], np.int32), np.diff(sizes)), dtype=int, device=dev)
    del parts
    num_v, num_t = pts.shape[0], tris.shape[0] // 3

    # onto the surface, along each vertex's lattice edge; then the analytic normals and owners, and
    # each triangle's blob, all on the device
    placed = wp.empty(num_v, dtype=int, device=dev)
    renderer.launcher.launch_split(k.mesh_refine_kernel, num_v,
                                   [sd, blobs, wp.vec3(0.0, 0.0, 0.0), float(voxel), REFINE_STEPS], [pts, placed])
    normals = wp.empty(num_v, dtype=wp.vec3, device=dev)
    owners = wp.empty(num_v, dtype=int, device=dev)
    renderer.launcher.launch_split(k.mesh_normal_kernel, num_v, [sd, blobs, pts, placed], [normals, owners])
    tri_blob = wp.empty(num_t, dtype=int, device=dev)
    touched = wp.empty(num_t, dtype=wp.int8, device=dev)
    renderer.launcher.launch_split(k.mesh_faces_kernel, num_t, [tris, owners, normals, blobs], [tri_blob, touched])
    wp.synchronize_device(dev)
    t = _timed(state, "refine and normals", t)
    vertices = pts.numpy()
    normals = normals.numpy()
    vertex_blob = owners.numpy()
    groove = placed.numpy() == 0  # on a closed groove's edges: off the surface, the faces' normal
    triangles = tris.numpy().reshape(-1, 3)
    tri_blob = tri_blob.numpy()
    touched = touched.numpy()
    t = _timed(state, "read back", t)
    lost = np.flatnonzero(touched & 1)  # the triangles with a vertex of no owner
    if len(lost):
        near = triangles[lost]
        _adopt_owners(vertex_blob, near)
        if not separate:  # a triangle belongs to the blob most of its vertices do (the first, on a tie)
            o = vertex_blob[near]
            tri_blob[lost] = np.where(o[:, 1] == o[:, 2], o[:, 1], o[:, 0])
    flat = np.flatnonzero(touched & 2)  # and of no normal
    if len(flat):
        _fill_flat_normals(vertices, triangles[flat], normals)
    # one winding for the whole mesh: the triangles' faces agree with the analytic normals (a
    # sample of them decides; marching cubes winds them all alike)
    few = triangles[:: max(1, len(triangles) // 20000)]
    face = np.cross(vertices[few[:, 1]] - vertices[few[:, 0]], vertices[few[:, 2]] - vertices[few[:, 0]])
    if np.einsum("ij,ij->", face, normals[few].sum(axis=1)) < 0:
        triangles = triangles[:, ::-1]
    _timed(state, "mend", t)
    if stats is not None:
        stats["ms"] = state["ms"]
    return Mesh(vertices, normals, np.ascontiguousarray(triangles, np.int32), vertex_blob,
                np.asarray(tri_blob, np.int32), list(scene.names), np.asarray(scene.color, np.float32), voxel, separate,
                groove)
