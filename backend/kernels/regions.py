"""The kernels of point queries, volumes and meshes (queries.py, volume.py, mesh.py): G and the
deformed fields at arbitrary points, the blobs' volumes by sampling, and the mesh lattice, cells,
refinement and normals (docs/math.md sections 4.6, 5.1 and 11). A Warp module of their own,
defined and loaded when first used: a render needs none of them."""

import warp as wp

from .data import FAR, MODULE_OPTIONS, NO_HIT, SEAM, ZERO_GRADIENT, SceneData
from .fields import deformed_field_gradient, deformed_fields, owner_field, segments_dist2, skeleton_nearest
from .trace import cell_coords, cell_id, eval_cell, eval_scene, scene_value

wp.set_module_options(MODULE_OPTIONS)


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


# --- meshes (mesh.py, docs/math.md section 11) ----------------------------------------------------
MESH_BLOCK = wp.constant(8)  # cells along each side of a block of the mesh lattice
MESH_BLOCK_POINTS = MESH_BLOCK ** 3  # lattice points a block evaluates: its cells' lower corners
MESH_OUTSIDE = wp.constant(-1)  # a missing neighbour block (mesh_cells_kernel): beyond every bound reaching the region
MESH_INSIDE = wp.constant(-2)  # a missing neighbour block wholly inside an undeformed blob
REFINE_TOL = wp.constant(1.0 / 4096.0)  # the refinement stops on a bracket this much of its edge
BOUND_CUT = wp.constant(1.0e-4)  # a vertex this close (relative) to its blob's bound lies where the bound cuts it


def _blob_region_function(points: int):
    """blob_region_cell's function for up to `points` points (1 or 3; its loops over them unrolled
    with wp.static): blob_region takes the one-point build, whose code is as short as before."""

    def region(sd: SceneData, b: int, cell: int, p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, n: int):
        """blob_region at the first n of p0, p1, p2 (n <= 3, points in grid cell `cell`), as
        vectors (G, v_b - v_j, j, floors): each object and neighbour is loaded once for them all
        (as trace.eval_cell), and each point's values are the ones it has alone."""
        G = wp.vec3(float(NO_HIT))
        vb = wp.vec3(float(NO_HIT))
        vj = wp.vec3(float(NO_HIT))
        j = wp.vec3i(-1)
        floor_b = wp.vec3i(0)
        floor_j = wp.vec3i(0)
        for q in range(sd.cell_start[cell], sd.cell_start[cell + 1]):
            item = sd.cell_items[q]
            i = item[0]
            bound = sd.obj_bound[i]
            r2 = segments_dist2(sd, item[1], item[2], p0, p1, p2, n)
            near = int(0)  # bit k: point k is within the bound
            for k in range(wp.static(points)):
                if r2[k] < bound * bound:
                    near = near | (1 << k)
            if near != 0:
                par_i = sd.obj_par[i]
                g = deformed_fields(sd, par_i, sd.obj_nbr[i], p0, p1, p2, n, r2, near)
                for k in range(wp.static(points)):
                    if (near >> k) & 1 != 0:
                        v = scene_value(g[k], sd.iso, r2[k], par_i[3])
                        G[k] = wp.max(G[k], v)
                        floor = wp.where(v > g[k] - sd.iso, 1, 0)
                        if i == b:
                            if v > vb[k]:
                                vb[k] = v
                                floor_b[k] = floor
                        elif v > vj[k] or (v == vj[k] and i < j[k]):
                            vj[k] = v
                            j[k] = i
                            floor_j[k] = floor
        d = wp.vec3(float(-NO_HIT))
        flat = wp.vec3i(0)
        for k in range(wp.static(points)):
            if vb[k] <= float(NO_HIT):
                d[k] = float(NO_HIT)
            elif j[k] >= 0:
                d[k] = vb[k] - vj[k]
                if d[k] == 0.0:  # equal fields: the lower index owns the point, for both blobs' meshes alike
                    d[k] = wp.where(b < j[k], float(SEAM), -float(SEAM))
            flat[k] = floor_b[k] | (floor_j[k] << 1)
        return G, d, j, flat

    return wp.func(region, name=f"blob_region_{points}")


blob_region_cell = _blob_region_function(3)
_blob_region_one = _blob_region_function(1)


@wp.func
def blob_region(sd: SceneData, b: int, p: wp.vec3):
    """(G, v_b - v_j, j) at p: the union's value G, and how far blob b's value v_b (scene_value:
    g_b - iso, at least SEAM inside b's undeformed blob) exceeds the largest of any other blob j.
    That is the owner rule of the ray caster and the volume (docs/math.md 5.1): b owns p where it
    is positive. An exact tie is +-SEAM, the lower index's. Blobs whose bound does not reach p do
    not count (v_b there: NO_HIT; no j: j = -1 and the difference is huge). The fourth value says
    which of v_b (bit 1) and v_j (bit 2) is the floor SEAM rather than g - iso: its gradient is 0."""
    G, d, j, flat = _blob_region_one(sd, b, cell_id(sd, cell_coords(sd, p)), p, p, p, 1)
    return G[0], d[0], j[0], flat[0]


@wp.func
def region_value(sd: SceneData, b: int, p: wp.vec3):
    """> 0 inside the part of the union that blob b owns (inside the union, where its value v_b is
    larger than every other blob's, docs/math.md 5.1 and 11), < 0 outside it; b < 0: G, the whole
    union. Across the contact surface of b and j it is v_b - v_j, the exact negative of j's value
    there, so both meshes cross each lattice edge at the same point."""
    if b < 0:
        g, owner = eval_scene(sd, p)
        return g
    G, d, j, flat = blob_region(sd, b, p)
    return wp.min(G, d)


@wp.func
def refine_value(sd: SceneData, b: int, p: wp.vec3, contact: int):
    """What the refinement brackets: region_value, or on a contact edge (both ends inside the
    union, b >= 0) the partition term v_b - v_j alone, which is the exact negative of j's, so that
    both blobs' refinements take the same steps to the same point."""
    if contact == 0:
        return region_value(sd, b, p)
    G, d, j, flat = blob_region(sd, b, p)
    return d


@wp.func
def lattice_point(origin: wp.vec3, h: float, c: wp.vec3i):
    """The mesh lattice's point c: computed from its integer coordinates alone, so that every block
    sharing it gets the same float32 point, and the same value."""
    return wp.vec3(origin[0] + h * float(c[0]), origin[1] + h * float(c[1]), origin[2] + h * float(c[2]))


@wp.func
def block_point(local: int):
    """(x, y, z) of a block's point `local`, (z * MESH_BLOCK + y) * MESH_BLOCK + x."""
    n = MESH_BLOCK
    z = local / (n * n)
    y = (local - z * n * n) / n
    return local - z * n * n - y * n, y, z


@wp.func
def axis_step(a: int):
    """The unit lattice step along axis a (0 x, 1 y, 2 z)."""
    return wp.vec3i(wp.where(a == 0, 1, 0), wp.where(a == 1, 1, 0), wp.where(a == 2, 1, 0))


@wp.func
def point_segment_distance64(p: wp.vec3d, a: wp.vec3d, b: wp.vec3d):
    """|p - the nearest point of segment ab|, in float64 (fields.point_segment_distance)."""
    ab = b - a
    den = wp.dot(ab, ab)
    t = wp.float64(0.0)
    if den > wp.float64(0.0):
        t = wp.clamp(wp.dot(p - a, ab) / den, wp.float64(0.0), wp.float64(1.0))
    return wp.length(p - (a + ab * t))


@wp.func
def box_point_distance64(p: wp.vec3d, lo: wp.vec3d, hi: wp.vec3d):
    """|p - the nearest point of the box [lo, hi]|, in float64."""
    q = wp.vec3d(wp.float64(0.0))
    for k in range(3):
        q[k] = wp.max(wp.max(lo[k] - p[k], p[k] - hi[k]), wp.float64(0.0))
    return wp.length(q)


BOX_SEARCH_STEPS = wp.constant(24)  # mesh_blocks_kernel's ternary search steps (the bracket: (2/3)^24 of the segment)


@wp.func
def box_segment_distance_below(a: wp.vec3d, b: wp.vec3d, lo: wp.vec3d, hi: wp.vec3d):
    """A lower bound, within 1e-4 of the segment's length, of the distance from segment ab to the
    box [lo, hi]: the distance to a box is convex along the segment, so a ternary search brackets
    its minimum; less the most the bracket can still hide (the length times the bracket's
    half-width). A point's is exact."""
    length = wp.length(b - a)
    if length == wp.float64(0.0):
        return box_point_distance64(a, lo, hi)
    t0 = wp.float64(0.0)
    t1 = wp.float64(1.0)
    for _step in range(BOX_SEARCH_STEPS):
        m0 = t0 + (t1 - t0) / wp.float64(3.0)
        m1 = t1 - (t1 - t0) / wp.float64(3.0)
        if box_point_distance64(a + (b - a) * m0, lo, hi) < box_point_distance64(a + (b - a) * m1, lo, hi):
            t1 = m1
        else:
            t0 = m0
    mid = wp.float64(0.5) * (t0 + t1)
    return box_point_distance64(a + (b - a) * mid, lo, hi) - length * wp.float64(0.5) * (t1 - t0)


@wp.kernel
def mesh_blocks_kernel(seg_a: wp.array(dtype=wp.vec3d), seg_b: wp.array(dtype=wp.vec3d),
                       low: wp.array(dtype=wp.vec3i), span: wp.array(dtype=wp.vec3i), start: wp.array(dtype=int),
                       bound: wp.array(dtype=wp.float64), rho_in: wp.array(dtype=wp.float64), size: wp.float64,
                       first: int, flags: wp.array(dtype=wp.int8)):
    """mesh.Blocks' candidates: the blocks (of `size`) of each segment s's box of blocks low[s],
    span[s] (x slowest, z fastest), candidate start[s] on (start: an exclusive scan). Flag 0:
    bound[s] (its bound tube) misses the block's box; 1: it reaches it; 2: and the box lies within
    rho_in[s] (its undeformed tube). The centre's distance decides most; the box's nearest points
    (a ternary search, box_segment_distance_below) and farthest (a corner: the distance is
    convex) decide those whose sphere straddles the bound or rho_in."""
    tid = wp.tid() + first
    lo_s = int(0)
    hi_s = start.shape[0] - 1
    while lo_s < hi_s:  # the last segment whose candidates start at or before tid
        mid = (lo_s + hi_s + 1) / 2
        if start[mid] <= tid:
            lo_s = mid
        else:
            hi_s = mid - 1
    s = lo_s
    local = tid - start[s]
    sp = span[s]
    c = low[s] + wp.vec3i(local / (sp[1] * sp[2]), (local / sp[2]) % sp[1], local % sp[2])
    cd = wp.vec3d(wp.float64(c[0]), wp.float64(c[1]), wp.float64(c[2]))
    corner = cd * size
    half_diag = wp.float64(0.5) * wp.sqrt(wp.float64(3.0)) * size
    a = seg_a[s]
    b = seg_b[s]
    d = point_segment_distance64((cd + wp.vec3d(wp.float64(0.5))) * size, a, b)
    flag = wp.int8(0)
    if d <= bound[s] + half_diag:
        near = True
        if d > bound[s] - half_diag:
            near = box_segment_distance_below(a, b, corner, corner + wp.vec3d(size)) <= bound[s]
        if near:
            flag = wp.int8(1)
            inner = d + half_diag < rho_in[s]
            if not inner and d - half_diag < rho_in[s]:
                far = wp.float64(0.0)
                for k in range(8):
                    step = wp.vec3d(wp.float64(k & 1), wp.float64((k >> 1) & 1), wp.float64(k >> 2)) * size
                    far = wp.max(far, point_segment_distance64(corner + step, a, b))
                inner = far < rho_in[s]
            if inner:
                flag = wp.int8(2)
    flags[tid] = flag


MESH_RUN = wp.constant(3)  # lattice points along x one thread of mesh_lattice_kernel evaluates together
MESH_RUNS = wp.constant((MESH_BLOCK + MESH_RUN - 1) // MESH_RUN)  # such runs per row of a block
MESH_LATTICE_THREADS = wp.constant(MESH_BLOCK * MESH_BLOCK * MESH_RUNS)  # mesh_lattice_kernel's threads per block


@wp.func
def region_sample(b: int, G: float, d: float, j: int):
    """(region_value, owner) of blob b's part from blob_region's G, v_b - v_j and j (lattice_sample)."""
    owner = int(-1)
    if G > 0.0:
        owner = wp.where(d > 0.0, b, j)
    return wp.min(G, d), owner


@wp.func
def lattice_sample(sd: SceneData, b: int, p: wp.vec3):
    """(region_value, owner) at p: the owner is the blob that owns p inside the union (the owner
    rule of blob_region), -1 outside it."""
    if b < 0:
        g, o = eval_scene(sd, p)
        return g, wp.where(g > 0.0, o, -1)
    G, d, j, flat = blob_region(sd, b, p)
    return region_sample(b, G, d, j)


@wp.kernel
def mesh_lattice_kernel(sd: SceneData, blob: int, blocks: wp.array(dtype=wp.vec3i), origin: wp.vec3, h: float,
                        first: int, values: wp.array(dtype=float), owners: wp.array(dtype=int)):
    """region_value and its owner (lattice_sample) at every lattice point a block owns, its cells'
    lower corners: block k's point (x, y, z), each 0..MESH_BLOCK - 1, is
    values[k * MESH_BLOCK_POINTS + (z * B + y) * B + x] (the points on its upper faces are its
    neighbours'). Thread first + wp.tid() (launch.launch_split) takes a run of up to MESH_RUN
    points along x; when they lie in one grid cell, in one evaluation (eval_cell for the union,
    blob_region_cell for a blob's part, load each object once for them all; each point's value is
    the one it has alone)."""
    tid = wp.tid() + first
    n = MESH_BLOCK
    k = tid / MESH_LATTICE_THREADS
    local = tid - k * MESH_LATTICE_THREADS
    row = local / MESH_RUNS  # z * n + y
    x0 = (local - row * MESH_RUNS) * MESH_RUN
    count = wp.min(MESH_RUN, n - x0)
    z = row / n
    y = row - z * n
    c = blocks[k] * n + wp.vec3i(x0, y, z)
    base = k * n * n * n + row * n + x0
    p0 = lattice_point(origin, h, c)
    p1 = lattice_point(origin, h, c + wp.vec3i(wp.min(1, count - 1), 0, 0))
    p2 = lattice_point(origin, h, c + wp.vec3i(count - 1, 0, 0))
    cell = cell_id(sd, cell_coords(sd, p0))
    if cell != cell_id(sd, cell_coords(sd, p2)):  # (the cells are boxes: p1 lies in p0's if p2 does)
        cell = -1
    if blob < 0 and cell >= 0:
        g, own = eval_cell(sd, cell, p0, p1, p2, count, 0, 0)
        for i in range(count):
            values[base + i] = g[i]
            owners[base + i] = wp.where(g[i] > 0.0, own[i], -1)
    elif cell >= 0:
        G, d, j, flat = blob_region_cell(sd, blob, cell, p0, p1, p2, count)
        for i in range(count):
            value, owner = region_sample(blob, G[i], d[i], j[i])
            values[base + i] = value
            owners[base + i] = owner
    else:
        for i in range(count):
            value, owner = lattice_sample(sd, blob, lattice_point(origin, h, c + wp.vec3i(i, 0, 0)))
            values[base + i] = value
            owners[base + i] = owner


GROOVE_FILL = wp.constant(1.0e-6)  # a closed groove's lattice point: just inside (mesh_cells_kernel keeps it off 0)


@wp.func
def lattice_slot(neighbours: wp.array(dtype=int), k: int, x: int, y: int, z: int):
    """The index into the lattice's values of block k's point (x, y, z), each 0..2 MESH_BLOCK - 1
    (past an upper face: the neighbour block's point, as lattice_value); -1 where that block is
    missing."""
    n = MESH_BLOCK
    bits = wp.where(x >= n, 1, 0) + wp.where(y >= n, 2, 0) + wp.where(z >= n, 4, 0)
    j = k
    if bits != 0:
        j = neighbours[7 * k + bits - 1]
        if j < 0:
            return -1
    return j * n * n * n + ((z % n) * n + (y % n)) * n + (x % n)


@wp.func
def colliding(sd: SceneData, i: int, j: int):
    """1 where i and j are blobs (not -1) and j is among i's colliding neighbours (its neighbour
    entries: never i itself), else 0."""
    if i < 0 or j < 0:
        return 0
    first = sd.obj_seg[j][0]
    entries = sd.obj_nbr[i]
    for e in range(entries[0], entries[0] + entries[1]):
        if sd.nbr_seg[e][0] == first:
            return 1
    return 0


@wp.func
def groove_point(sd: SceneData, b: int, origin: wp.vec3, h: float, c: wp.vec3i):
    """1 where lattice point c (outside the union) closes a groove, by mesh_groove_kernel's rule
    with the owners evaluated here: its two neighbours along an axis lie inside two colliding
    blobs. The refinement asks it at an edge's ends, to tell a contact edge in a closed groove."""
    for a in range(3):
        step = axis_step(a)
        below, i = lattice_sample(sd, b, lattice_point(origin, h, c - step))
        if i >= 0:
            above, j = lattice_sample(sd, b, lattice_point(origin, h, c + step))
            if colliding(sd, i, j) != 0:
                return 1
    return 0


@wp.kernel
def mesh_groove_kernel(sd: SceneData, blob: int, blocks: wp.array(dtype=wp.vec3i), neighbours: wp.array(dtype=int),
                       meeting: wp.array(dtype=int), owners: wp.array(dtype=int), origin: wp.vec3, h: float,
                       first: int, values: wp.array(dtype=float)):
    """Closes the grooves thinner than two voxels between colliding blobs (docs/math.md 11): a
    lattice point outside the union whose two neighbours along an axis lie inside two colliding
    blobs, i and j, is taken as inside (GROOVE_FILL), in blob b's region only where b's value
    there exceeds the other's. Marching cubes would close such a groove where no lattice point
    falls in it and leave it open where one does: a channel under a closed lip, a handle. Thread
    first + wp.tid() takes point t % MESH_BLOCK_POINTS of block meeting[t / MESH_BLOCK_POINTS]
    (only where blobs may meet: Blocks.meeting), the lower of the three; it reads only the owners,
    so the points it closes may be written by several threads alike."""
    t = wp.tid() + first
    n = MESH_BLOCK
    local = t % (n * n * n)
    k = meeting[t / (n * n * n)]
    i = owners[k * n * n * n + local]
    if i < 0:
        return
    x, y, z = block_point(local)
    for a in range(3):
        step = axis_step(a)
        mid = lattice_slot(neighbours, k, x + step[0], y + step[1], z + step[2])
        if mid < 0:
            continue
        if owners[mid] >= 0:
            continue
        far_end = lattice_slot(neighbours, k, x + 2 * step[0], y + 2 * step[1], z + 2 * step[2])
        if far_end < 0:
            continue
        if colliding(sd, i, owners[far_end]) == 0:
            continue
        fill = float(GROOVE_FILL)
        if blob >= 0:  # in b's region where b's value exceeds the other's
            c = blocks[k] * n + wp.vec3i(x, y, z) + step
            G, d, rival, flat = blob_region(sd, blob, lattice_point(origin, h, c))
            fill = wp.min(fill, d)
        values[mid] = fill


@wp.func
def lattice_value(values: wp.array(dtype=float), neighbours: wp.array(dtype=int), k: int, x: int, y: int, z: int):
    """The value at block k's point (x, y, z), each 0..MESH_BLOCK: on an upper face, the point of
    the neighbour block across it (neighbours[7 k + (bits - 1)], bit 1 across x, 2 across y, 4
    across z), or where that block is missing, NO_HIT beyond every bound or +1 inside an
    undeformed blob."""
    n = MESH_BLOCK
    bits = wp.where(x == n, 1, 0) + wp.where(y == n, 2, 0) + wp.where(z == n, 4, 0)
    if bits == 0:
        return values[k * n * n * n + (z * n + y) * n + x]
    j = neighbours[7 * k + bits - 1]
    if j == MESH_OUTSIDE:
        return float(NO_HIT)
    if j == MESH_INSIDE:
        return 1.0
    return values[j * n * n * n + ((z % n) * n + (y % n)) * n + (x % n)]


@wp.kernel
def mesh_cells_kernel(values: wp.array(dtype=float), neighbours: wp.array(dtype=int), blocks: wp.array(dtype=wp.vec3i),
                      first: int, far: float, capacity: int, count: wp.array(dtype=int),
                      cells: wp.array(dtype=wp.vec3i),
                      corners: wp.array(dtype=float)):
    """The cells of blocks first + (wp.tid() / MESH_BLOCK^3) (evaluated by mesh_lattice_kernel,
    with their neighbours) with corners on both sides of the surface: each gets a slot (count[0]
    counts them all, slots up to `capacity` are written), its global cell coordinates and its 8
    corner values negated for Warp's marching cubes (inside is below 0 there), in its corner
    order, (0,0,0) (1,0,0) (1,1,0) (0,1,0) and the same at z + 1. A corner beyond every bound
    (NO_HIT) takes the value -far, and values are kept at least far / 1000 from 0, so that every
    interpolated vertex lies inside its edge, not on a corner, and names that edge (the
    refinement then finds the surface on it); the values depend on the point alone, so
    neighbouring cells agree on them."""
    B = MESH_BLOCK
    tid = wp.tid() + first * B * B * B
    k = tid / (B * B * B)
    x, y, z = block_point(tid - k * B * B * B)
    v = wp.vector(lattice_value(values, neighbours, k, x, y, z), lattice_value(values, neighbours, k, x + 1, y, z),
                  lattice_value(values, neighbours, k, x + 1, y + 1, z),
                  lattice_value(values, neighbours, k, x, y + 1, z),
                  lattice_value(values, neighbours, k, x, y, z + 1),
                  lattice_value(values, neighbours, k, x + 1, y, z + 1),
                  lattice_value(values, neighbours, k, x + 1, y + 1, z + 1),
                  lattice_value(values, neighbours, k, x, y + 1, z + 1), length=8, dtype=float)
    inside = int(0)
    for c in range(8):
        if v[c] > 0.0:
            inside += 1
    if inside == 0 or inside == 8:
        return
    slot = wp.atomic_add(count, 0, 1)
    if slot >= capacity:
        return
    cells[slot] = blocks[k] * B + wp.vec3i(x, y, z)
    for c in range(8):
        value = v[c]
        if value <= float(NO_HIT) * 0.1:
            value = -far
        elif value > 0.0:  # kept a thousandth of `far` from 0, so that no vertex lands on a corner
            value = wp.max(value, 1.0e-3 * far)
        else:
            value = wp.min(value, -1.0e-3 * far)
        corners[8 * slot + c] = -value


@wp.func
def around_value(values: wp.array(dtype=float), around: wp.array(dtype=int), k: int, x: int, y: int, z: int):
    """The value at block k's point (x, y, z), each -MESH_BLOCK..2 MESH_BLOCK - 1, through the
    27 blocks around it (Blocks.region_around): a missing one's points are NO_HIT beyond every
    bound, +1 wholly inside an undeformed blob (as lattice_value)."""
    n = MESH_BLOCK
    bx = wp.where(x < 0, 0, wp.where(x >= n, 2, 1))
    by = wp.where(y < 0, 0, wp.where(y >= n, 2, 1))
    bz = wp.where(z < 0, 0, wp.where(z >= n, 2, 1))
    j = around[27 * k + bx + 3 * by + 9 * bz]
    if j == MESH_OUTSIDE:
        return float(NO_HIT)
    if j == MESH_INSIDE:
        return 1.0
    return values[j * n * n * n + (((z + n) % n) * n + (y + n) % n) * n + (x + n) % n]


@wp.kernel
def mesh_enclosed_kernel(values: wp.array(dtype=float), around: wp.array(dtype=int), first: int,
                         marks: wp.array(dtype=int), enclosed: wp.array(dtype=int)):
    """For each lattice point of the union (thread first + wp.tid(), as values): marks -1, or where
    it is outside and each of the eight cells around it has a corner inside (so they are all on
    the surface: mesh.micro_voids looks for micro voids among such points; enclosed 1), the bits of
    its axis neighbours that are outside too (+x, -x, +y, -y, +z, -z: mesh.AXIS_STEPS)."""
    tid = wp.tid() + first
    n = MESH_BLOCK
    k = tid / (n * n * n)
    x, y, z = block_point(tid - k * n * n * n)
    marks[tid] = -1
    enclosed[tid] = 0
    if values[tid] > 0.0:
        return
    for octant in range(8):  # the cell whose corners are the point and its neighbours towards it
        sx = wp.where(octant & 1 != 0, 1, -1)
        sy = wp.where((octant >> 1) & 1 != 0, 1, -1)
        sz = wp.where(octant >> 2 != 0, 1, -1)
        any_in = int(0)
        for corner in range(1, 8):  # (most points far outside fail the first cell at once)
            dx = wp.where(corner & 1 != 0, sx, 0)
            dy = wp.where((corner >> 1) & 1 != 0, sy, 0)
            dz = wp.where(corner >> 2 != 0, sz, 0)
            if around_value(values, around, k, x + dx, y + dy, z + dz) > 0.0:
                any_in = 1
                break
        if any_in == 0:
            return
    outside = int(0)
    for a in range(6):
        step = axis_step(a / 2) * wp.where(a % 2 == 0, 1, -1)
        if around_value(values, around, k, x + step[0], y + step[1], z + step[2]) <= 0.0:
            outside = outside | (1 << a)
    marks[tid] = outside
    enclosed[tid] = 1


@wp.kernel
def mesh_gather_kernel(marks: wp.array(dtype=int), enclosed: wp.array(dtype=int), rank: wp.array(dtype=int),
                       first: int, slots: wp.array(dtype=int), bits: wp.array(dtype=int)):
    """The enclosed points (mesh_enclosed_kernel) in their order, each at its rank (the inclusive
    scan of enclosed) less one: its slot among the lattice's points and its marks."""
    tid = wp.tid() + first
    if enclosed[tid] != 0:
        at = rank[tid] - 1
        slots[at] = tid
        bits[at] = marks[tid]


@wp.kernel
def mesh_fill_kernel(slots: wp.array(dtype=int), first: int, values: wp.array(dtype=float)):
    """values[slots[i]] taken as inside (GROOVE_FILL): a micro void's points (mesh.micro_voids)."""
    values[slots[wp.tid() + first]] = GROOVE_FILL


@wp.func
def lattice_edge(origin: wp.vec3, h: float, p: wp.vec3):
    """(lower end, axis) of the lattice edge p lies inside: the axis along which p is farthest
    from a lattice plane (in float64, as mesh._edges_of)."""
    lo = wp.vec3i(0)
    axis = int(0)
    far_off = wp.float64(-1.0)
    for a in range(3):
        u = wp.float64(p[a] - origin[a]) / wp.float64(h)
        r = wp.round(u)
        lo[a] = int(r)
        off = wp.abs(u - r)
        if off > far_off:
            far_off = off
            axis = a
    u = wp.float64(p[axis] - origin[axis]) / wp.float64(h)
    lo[axis] = int(wp.floor(u))
    return lo, axis


@wp.kernel
def mesh_refine_kernel(sd: SceneData, blobs: wp.array(dtype=int), origin: wp.vec3, h: float, steps: int, first: int,
                       points: wp.array(dtype=wp.vec3), placed: wp.array(dtype=int)):
    """Moves each vertex onto the surface along its lattice edge (lattice_edge: marching cubes put
    it inside one), when the edge's ends are on both sides (placed 1; else the vertex stays, placed
    0: an edge of a closed groove, mesh_groove_kernel): regula falsi, Illinois' way
    (the end that stays twice has its value halved), with a bisection where three steps did not
    halve the bracket and where an end is beyond every bound (NO_HIT): within h / 2^(steps / 3)
    of the surface at worst, much closer where the field is smooth. It stops early once the
    bracket or the last step is within REFINE_TOL of the edge, or a step lands on the root."""
    tid = wp.tid() + first
    b = blobs[tid]
    c0, ax = lattice_edge(origin, h, points[tid])
    c1 = c0 + axis_step(ax)
    a = lattice_point(origin, h, c0)
    e = lattice_point(origin, h, c1)
    contact = int(0)
    fa = float(0.0)
    fe = float(0.0)
    if b >= 0:  # the ends' values as refine_value has them, from one evaluation each
        Ga, da, ja, flat_a = blob_region(sd, b, a)
        Ge, de, je, flat_e = blob_region(sd, b, e)
        in_a = Ga > 0.0
        in_e = Ge > 0.0
        # an end outside the union that closes a groove is inside it (mesh_groove_kernel): the
        # edge to a point of the other blob is a contact edge, the same in both blobs' meshes
        if in_e and not in_a and ja >= 0:
            in_a = groove_point(sd, b, origin, h, c0) != 0
        elif in_a and not in_e and je >= 0:
            in_e = groove_point(sd, b, origin, h, c1) != 0
        if in_a and in_e:
            contact = 1
            fa = da
            fe = de
        else:
            fa = wp.min(Ga, da)
            fe = wp.min(Ge, de)
    else:
        fa = region_value(sd, b, a)
        fe = region_value(sd, b, e)
    inside_a = fa > 0.0
    if inside_a == (fe > 0.0):
        placed[tid] = 0
        return
    placed[tid] = 1
    best = (a + e) * 0.5
    side = int(0)
    width = wp.length_sq(e - a)
    back2 = float(FAR)  # the bracket's squared width two steps back (none yet)
    bisect = int(0)
    tol2 = width * REFINE_TOL * REFINE_TOL
    for step in range(steps):
        t = float(0.5)
        if bisect == 0 and fa > float(NO_HIT) * 0.1 and fe > float(NO_HIT) * 0.1:
            t = wp.clamp(fa / (fa - fe), 0.01, 0.99)
        m = a + (e - a) * t
        fm = refine_value(sd, b, m, contact)
        moved = wp.length_sq(m - best)
        best = m
        if (fm > 0.0) == inside_a:
            a = m
            fa = fm
            if side == -1:
                fe = fe * 0.5
            side = -1
        else:
            e = m
            fe = fm
            if side == 1:
                fa = fa * 0.5
            side = 1
        # three steps that did not halve the bracket are followed by a bisection
        shrunk = wp.length_sq(e - a)
        bisect = wp.where(shrunk > 0.25 * back2, 1, 0)
        back2 = width
        width = shrunk
        # converged: the bracket, or (regula falsi closing in from one side) the step, is within
        # REFINE_TOL of the edge, or the step landed on the root
        if shrunk <= tol2 or (step > 0 and moved <= tol2) or fm == 0.0:
            break
    points[tid] = best


@wp.func
def nearest_bound(sd: SceneData, p: wp.vec3):
    """(relative gap, object) of the bound rho+ nearest p among the objects listed in p's grid
    cell (every bound through p is): |r_i - rho+_i| / rho+_i."""
    best = float(FAR)
    obj = int(-1)
    cell = cell_id(sd, cell_coords(sd, p))
    for q in range(sd.cell_start[cell], sd.cell_start[cell + 1]):
        item = sd.cell_items[q]
        i = item[0]
        bound = sd.obj_bound[i]
        gap = wp.abs(wp.sqrt(segments_dist2(sd, item[1], item[2], p, p, p, 1)[0]) - bound) / bound
        if gap < best:
            best = gap
            obj = i
    return best, obj


@wp.kernel
def mesh_normal_kernel(sd: SceneData, blobs: wp.array(dtype=int), points: wp.array(dtype=wp.vec3),
                       placed: wp.array(dtype=int), first: int, normals: wp.array(dtype=wp.vec3),
                       owners: wp.array(dtype=int)):
    """The outward unit normal at each vertex from the analytic gradient of the region's value:
    -grad g_o for the union (o its owner there), and for blob b -grad g_b, or -(grad g_b - grad g_j)
    where the contact with j bounds it. Where a bound rho+ cuts the surface (the region's value
    jumps there, for the marcher too), the bound's own normal. A vertex mesh_refine_kernel did not
    place (a closed groove's, off the surface) gets none (0: its faces' normal, mesh.py). The
    owner: o (or the blob whose bound cuts there), or b."""
    tid = wp.tid() + first
    p = points[tid]
    b = blobs[tid]
    owner = b
    j = int(-1)
    cut = int(-1)
    grad_b = float(1.0)  # the weights of g_b's and g_j's gradients in the region's (0: the floor SEAM)
    grad_j = float(1.0)
    if b < 0:
        g, o = eval_scene(sd, p)
        owner = o
        gap, i = nearest_bound(sd, p)
        if gap < BOUND_CUT:
            cut = i
            if o < 0:
                owner = i
    else:
        G, d, rival, flat = blob_region(sd, b, p)
        if d < G:  # the contact with rival bounds b here
            j = rival
            if flat == 1 or flat == 2:  # one side is the floor SEAM: the surface is the other's g = iso
                grad_b = float(1 - (flat & 1))
                grad_j = float(1 - (flat >> 1))
        rb, ub = skeleton_nearest(sd, sd.obj_seg[b], p)
        if wp.abs(rb - sd.obj_bound[b]) < BOUND_CUT * sd.obj_bound[b]:
            cut = b
    n = wp.vec3(0.0)
    if cut >= 0:
        r, u = skeleton_nearest(sd, sd.obj_seg[cut], p)
        n = u
    elif owner >= 0:
        grad = deformed_field_gradient(sd, owner, p) * grad_b
        if j >= 0:
            grad = grad - deformed_field_gradient(sd, j, p) * grad_j
        n = -grad
    length = wp.length(n)
    if length > ZERO_GRADIENT and placed[tid] != 0:
        n = n / length
    else:
        n = wp.vec3(0.0)
    normals[tid] = n
    owners[tid] = owner


@wp.kernel
def mesh_faces_kernel(triangles: wp.array(dtype=int), owners: wp.array(dtype=int), normals: wp.array(dtype=wp.vec3),
                      blobs: wp.array(dtype=int), first: int, triangle_blob: wp.array(dtype=int),
                      touched: wp.array(dtype=wp.int8)):
    """Each triangle's blob: its region's (blobs, per vertex, >= 0 in a blob's own mesh), or in
    the union's mesh the owner most of its vertices have (the first, on a tie); and touched bit 1
    where a vertex has no owner (-1), bit 2 where one has no normal (0): the few triangles
    mesh.py then mends on the host."""
    tid = wp.tid() + first
    v0 = triangles[3 * tid]
    v1 = triangles[3 * tid + 1]
    v2 = triangles[3 * tid + 2]
    o0 = owners[v0]
    o1 = owners[v1]
    o2 = owners[v2]
    b = blobs[v0]
    if b < 0:
        b = wp.where(o1 == o2, o1, o0)
    triangle_blob[tid] = b
    mend = int(0)
    zero = wp.vec3(0.0)
    if o0 < 0 or o1 < 0 or o2 < 0:
        mend = 1
    if normals[v0] == zero or normals[v1] == zero or normals[v2] == zero:
        mend = mend | 2
    touched[tid] = wp.int8(mend)
