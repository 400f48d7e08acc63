"""The scene through the acceleration grid, exact ray intervals of the bounds rho+, and the
tracer: fixed-step marching on the lattice t_k = t_start + k dt, then bisection (docs/math.md
sections 5 and 6)."""

import warp as wp

from .data import (
    AXIS_EPS2,
    DIR_EPS,
    FLAG_NO_CAMERA,
    FLAG_NO_SHADOW,
    LATTICE_SLACK,
    MAX_LATTICE,
    MODULE_OPTIONS,
    NO_HIT,
    RUN_SLACK_BOUND,
    RUN_SLACK_SPAN,
    SEAM,
    T_NEVER,
    SceneData,
)
from .fields import deformed_fields, seg_dir, segments_dist2

wp.set_module_options(MODULE_OPTIONS)


# --- the scene, through the acceleration grid -------------------------------------------------

@wp.func
def cell_coords(sd: SceneData, p: wp.vec3):
    q = (p - sd.grid_origin) * sd.inv_cell
    return wp.vec3i(int(wp.floor(q[0])), int(wp.floor(q[1])), int(wp.floor(q[2])))


@wp.func
def cell_id(sd: SceneData, c: wp.vec3i):
    """The cell at grid coordinates c; outside the grid, the far list (often empty)."""
    dims = sd.grid_dims
    if c[0] < 0 or c[1] < 0 or c[2] < 0 or c[0] >= dims[0] or c[1] >= dims[1] or c[2] >= dims[2]:
        return sd.far_cell
    return c[0] + dims[0] * (c[1] + dims[1] * c[2])


@wp.func
def keep_best(live: int, g: float, i: int, best: float, owner: int):
    if live != 0 and g > best:
        return g, i
    return best, owner


@wp.func
def scene_value(g: float, iso: float, r2: float, rho: float):
    """g_i - iso, at least SEAM inside i's undeformed blob (r_i < rho_i): there the pair's union is
    inside, and on the contact surface, where g_i = g_j = iso exactly, this keeps the ray from
    seeing through it (docs/math.md section 5)."""
    v = g - iso
    if r2 < rho * rho:
        v = wp.max(v, SEAM)
    return v


@wp.func
def eval_cell(sd: SceneData, cell: int, p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, n: int, skip: int, hide: int):
    """(G, owner) at the first n of p0, p1, p2 (points in one cell, n <= 3: the marcher's next
    lattice points, or a midpoint and the midpoints of its two halves), over the runs listed in
    `cell`, less those whose bit is set in `skip` (bit j for the cell's j-th run, j < 32): a
    caller skips runs it has shown cannot reach the points. Objects whose obj_flags share a bit
    with `hide` are left out (a camera ray passes FLAG_NO_CAMERA, a shadow ray FLAG_NO_SHADOW:
    Blender's ray visibility); their neighbours keep the deformation they give. Every run, object and neighbour is
    loaded once for all the points: on a GPU that shortens each ray's chain of dependent loads.

    Objects whose bound rho+ does not reach a point cannot be inside there (g_i < iso) and are
    not evaluated. G is NO_HIT where no object's bound reaches the point.
    """
    b0 = float(NO_HIT)
    b1 = float(NO_HIT)
    b2 = float(NO_HIT)
    o0 = int(-1)
    o1 = int(-1)
    o2 = int(-1)
    first = sd.cell_start[cell]
    for q in range(first, sd.cell_start[cell + 1]):
        j = q - first
        if j < 32:
            if (skip >> j) & 1 != 0:
                continue
        item = sd.cell_items[q]
        i = item[0]
        if hide != 0:
            if (sd.obj_flags[i] & hide) != 0:
                continue
        b = sd.obj_bound[i]  # i's data, loaded while the distances are computed
        par_i = sd.obj_par[i]
        nb = sd.obj_nbr[i]
        # distance to this run of i's segments: exact whenever a point is within i's bound (the
        # nearest segment is then listed here); g_i falls as r_i grows, so the max over runs is exact
        r2 = segments_dist2(sd, item[1], item[2], p0, p1, p2, n)
        near = int(0)  # bit k: point k is within the bound
        if r2[0] < b * b:
            near = 1
        if r2[1] < b * b:
            near = near | 2
        if r2[2] < b * b:
            near = near | 4
        if near != 0:
            g = deformed_fields(sd, par_i, nb, p0, p1, p2, n, r2, near)
            rho = par_i[3]
            b0, o0 = keep_best(near & 1, scene_value(g[0], sd.iso, r2[0], rho), i, b0, o0)
            b1, o1 = keep_best(near & 2, scene_value(g[1], sd.iso, r2[1], rho), i, b1, o1)
            b2, o2 = keep_best(near & 4, scene_value(g[2], sd.iso, r2[2], rho), i, b2, o2)
    best = wp.vec3(b0, b1, b2)
    owner = wp.vec3i(o0, o1, o2)
    return best, owner


@wp.func
def sphere_interval(o: wp.vec3, d: wp.vec3, c: wp.vec3, r: float):
    """[t0, t1] of the unit-direction ray o + t d inside the ball (c, r); t0 > t1 when it misses.

    The discriminant is r^2 minus the squared distance from c to the ray's line, formed from
    that distance's vector rather than as b^2 - |oc|^2 + r^2, which cancels in float32.
    """
    oc = o - c
    b = wp.dot(oc, d)
    q = oc - d * b
    disc = r * r - wp.dot(q, q)
    if disc < 0.0:
        return float(T_NEVER), float(-T_NEVER)
    h = wp.sqrt(disc)
    return -b - h, -b + h


@wp.func
def capsule_interval(o: wp.vec3, d: wp.vec3, a: wp.vec3, sdir: wp.vec4, r: float):
    """[t0, t1] of the ray inside the capsule of radius r around the segment from a along sdir
    (as SceneData.seg_d): a convex set, so one interval, the hull of the intervals of its two end
    balls and its cylinder between the caps."""
    t0, t1 = sphere_interval(o, d, a, r)
    ba = seg_dir(sdir)
    inv_len2 = sdir[3]
    if inv_len2 > 0.0:
        len2 = wp.dot(ba, ba)
        s0, s1 = sphere_interval(o, d, a + ba, r)
        t0 = wp.min(t0, s0)
        t1 = wp.max(t1, s1)
        oa = o - a
        dba = wp.dot(d, ba)
        oba = wp.dot(oa, ba)
        dp = d - ba * (dba * inv_len2)  # components across the axis
        op = oa - ba * (oba * inv_len2)
        qa = wp.dot(dp, dp)
        qb = wp.dot(op, dp)
        qc = wp.dot(op, op) - r * r
        c0 = float(T_NEVER)
        c1 = float(-T_NEVER)
        if qa > AXIS_EPS2:
            disc = qb * qb - qa * qc
            if disc >= 0.0:
                h = wp.sqrt(disc)
                inv_qa = 1.0 / qa
                c0 = (-qb - h) * inv_qa
                c1 = (-qb + h) * inv_qa
        elif qc <= 0.0:  # along the axis, inside the cylinder: the caps' balls hold the interval
            c0 = T_NEVER
        # the slab 0 <= (o + t d - a).ba <= len2
        if wp.abs(dba) > DIR_EPS:
            inv_dba = 1.0 / dba
            u0 = -oba * inv_dba
            u1 = (len2 - oba) * inv_dba
            c0 = wp.max(c0, wp.min(u0, u1))
            c1 = wp.min(c1, wp.max(u0, u1))
        elif oba < 0.0 or oba > len2:
            c0 = T_NEVER
        if c0 <= c1:
            t0 = wp.min(t0, c0)
            t1 = wp.max(t1, c1)
    return t0, t1


@wp.func
def seg_widest(sd: SceneData, s: int):
    """Segment s's largest width factor (1 untapered): the capsule of its bound's radius times this
    holds a tapered segment's bound."""
    if sd.tapered != 0:
        w = sd.seg_w[s]
        return wp.max(w[0], w[0] + w[1])
    return 1.0


@wp.func
def cell_runs(sd: SceneData, cell: int, p: wp.vec3, d: wp.vec3, span: float):
    """The runs listed in `cell` against the stretch of ray from p (t' = 0) to t' = span, through
    their bound capsules rho+ (the spheres and capsules of docs/math.md section 6 give exact
    intervals, or for a tapered segment its widest end's capsule, which holds it; they are
    taken from p, near the cell, to keep float32 exact): the first t' in
    [0, span) where the ray is inside one (span if it enters none), and bit j set for each of the
    cell's first 32 runs whose capsules miss the stretch, with a little slack (RUN_SLACK_SPAN of the
    stretch and RUN_SLACK_BOUND of the bound, for points that round into the cell): no point of it
    is inside their objects, so an evaluation there may skip them (eval_cell)."""
    best = span
    first = sd.cell_start[cell]
    missing = int(0)
    for q in range(first, sd.cell_start[cell + 1]):
        item = sd.cell_items[q]
        r = sd.obj_bound[item[0]]
        slack = span * RUN_SLACK_SPAN + r * RUN_SLACK_BOUND
        meets = int(0)
        for s in range(item[1], item[1] + item[2]):
            t0, t1 = capsule_interval(p, d, sd.seg_a[s], sd.seg_d[s], r * seg_widest(sd, s))
            if t1 >= 0.0 and t0 < best:
                best = wp.max(t0, 0.0)
            if t1 >= -slack and t0 <= span + slack:
                meets = 1
        if meets == 0 and q - first < 32:
            missing = missing | (1 << (q - first))
    return best, missing


@wp.func
def eval_scene(sd: SceneData, p: wp.vec3):
    """G(p) and its owner anywhere in space."""
    g, owner = eval_cell(sd, cell_id(sd, cell_coords(sd, p)), p, p, p, 1, 0, 0)
    return g[0], owner[0]


@wp.func
def ray_box(o: wp.vec3, d: wp.vec3, lo: wp.vec3, hi: wp.vec3):
    t0 = float(-T_NEVER)
    t1 = float(T_NEVER)
    for a in range(3):
        if wp.abs(d[a]) < DIR_EPS:
            if o[a] < lo[a] or o[a] > hi[a]:
                t0 = T_NEVER
                t1 = -T_NEVER
        else:
            inv = 1.0 / d[a]
            ta = (lo[a] - o[a]) * inv
            tb = (hi[a] - o[a]) * inv
            t0 = wp.max(t0, wp.min(ta, tb))
            t1 = wp.min(t1, wp.max(ta, tb))
    return t0, t1


@wp.func
def cell_exit(sd: SceneData, cell: int, c: wp.vec3i, o: wp.vec3, d: wp.vec3, t: float, grid_in: float,
              grid_out: float):
    """Where the ray (o + t' d, now at t) leaves `cell`. For the far list: where the ray enters
    the grid [grid_in, grid_out] if it has not yet, t itself where p rounded to just outside the
    grid while t is within it (the marcher then takes one lattice step, as before the far list
    existed), and T_NEVER past the grid."""
    if cell == sd.far_cell:
        if grid_in > t:
            return grid_in
        if t <= grid_out:
            return t
        return float(T_NEVER)
    lo = sd.grid_origin + wp.vec3(float(c[0]), float(c[1]), float(c[2])) * sd.cell
    t = float(T_NEVER)
    for a in range(3):
        if d[a] > DIR_EPS:
            t = wp.min(t, (lo[a] + sd.cell - o[a]) / d[a])
        elif d[a] < -DIR_EPS:
            t = wp.min(t, (lo[a] - o[a]) / d[a])
    return t


@wp.func
def lattice_index(x: float):
    """int(x) for a lattice index computed in float, clamped so that it cannot overflow."""
    return int(wp.clamp(x, -1.0, MAX_LATTICE))


@wp.func
def next_lattice(t_start: float, dt: float, t: float, k: int):
    """First lattice index whose t_k >= t (a little conservative), and at least k + 1."""
    return wp.max(k + 1, lattice_index(wp.ceil((t - t_start) / dt - LATTICE_SLACK)))


@wp.func
def bisection_done(lo: float, hi: float, tol: float):
    """The bracket is shorter than tol, or float32 cannot split it any more (far from the origin,
    tol can be below the spacing of floats: without this the bisection would never end)."""
    mid = 0.5 * (lo + hi)
    return hi - lo <= tol or mid <= lo or mid >= hi


@wp.func
def bisect_points(sd: SceneData, o: wp.vec3, d: wp.vec3, cell: int, lo: float, t: float, hi: float):
    """(t1, t2, n): what a bisection's evaluation at t, the middle of [lo, hi] in `cell`, takes
    with it. With bisect_split, the midpoints of both halves too (n = 3: two steps in one
    evaluation) where neither half is done and both lie in the cell; else t alone (n = 1)."""
    t1 = t
    t2 = t
    n = int(1)
    if sd.bisect_split != 0:
        m1 = 0.5 * (lo + t)
        m2 = 0.5 * (t + hi)
        if not bisection_done(lo, t, sd.tol) and not bisection_done(t, hi, sd.tol):
            if cell_id(sd, cell_coords(sd, o + d * m1)) == cell and cell_id(sd, cell_coords(sd, o + d * m2)) == cell:
                t1 = m1
                t2 = m2
                n = 3
    return t1, t2, n


@wp.func
def bisect_step(lo: float, hi: float, owner_hi: int, t: float, t1: float, t2: float, n: int, g: wp.vec3,
                owner: wp.vec3i):
    """The bracket (lo, hi, the owner at hi) after an evaluation of bisect_points' points: the
    step at t, and with n = 3 the second, at t1 in [lo, t] or at t2 in [t, hi]."""
    a = lo
    b = hi
    o = owner_hi
    if g[0] > 0.0:
        b = t
        o = owner[0]
        if n == 3:
            if g[1] > 0.0:
                b = t1
                o = owner[1]
            else:
                a = t1
    else:
        a = t
        if n == 3:
            if g[2] > 0.0:
                b = t2
                o = owner[2]
            else:
                a = t2
    return a, b, o


@wp.func
def pick(j: int, v: wp.vec3):
    """v[j] for j in 0..2 (a select, so that v stays in registers)."""
    return wp.where(j == 0, v[0], wp.where(j == 1, v[1], v[2]))


@wp.func
def pick_int(j: int, v: wp.vec3i):
    return wp.where(j == 0, v[0], wp.where(j == 1, v[1], v[2]))


def _trace_function(any_hit: bool):
    """trace_lattice's function, or with any_hit (shadow rays) one that stops at the first lattice point
    inside a blob instead of bisecting to the surface (its t is that point's). The camera's
    trace carries none of the shadow one's code (wp.static)."""

    def trace_lattice(sd: SceneData, o: wp.vec3, d: wp.vec3, t_start: float, t_end: float):
        """First hit (t, owner) of the ray on [t_start, t_end] by the paper's marching; owner -1 for no hit.

        One loop, one evaluation site (it keeps the CUDA kernel's registers down): marching the
        lattice t_k = t_start + k dt, then bisecting the first outside->inside bracket to tol. Runs
        whose bounds miss the rest of the ray in a grid cell are skipped while marching there, and
        those that miss the bracket while bisecting inside one cell (cell_runs).

        Each evaluation takes up to three points of one cell at once, sharing their loads: while
        marching, lattice points k .. k + march_points - 1; while bisecting (bisect_split), the
        midpoint and the midpoints of both its halves, which is two bisection steps. The points and
        the decisions are those of one point at a time, so the hit is the same.

        The loop has one exit: a finished ray sets `live` to 0 and leaves at the next turn, instead of
        returning from inside the loop. With CUDA's fast-math build that is 1.3-1.4x faster on an H100
        (BENCHMARKS.md), with IEEE arithmetic the same.
        """
        tb0, tb1 = ray_box(o, d, sd.scene_lo, sd.scene_hi)
        ta = wp.max(t_start, tb0)
        tz = wp.min(t_end, tb1)
        live = int(1)
        hit_t = float(0.0)
        hit_owner = int(-1)
        if ta > tz or sd.cell_items.shape[0] == 0:
            live = 0
        grid_in, grid_out = ray_box(o, d, sd.grid_origin, sd.grid_hi)  # the far list ends where the grid starts
        if grid_in > grid_out:  # the ray misses the grid
            grid_in = float(T_NEVER)
            grid_out = float(-T_NEVER)
        dt = sd.dt
        k = wp.max(lattice_index(wp.ceil((ta - t_start) / dt)), 0)
        k_end = lattice_index(wp.floor((tz - t_start) / dt))
        last_cell = int(-1)
        bisecting = int(0)
        lo = float(0.0)
        hi = float(0.0)
        owner_hi = int(-1)
        skip_cell = int(-1)  # the cell whose runs with a bit set in `skip` are left out (cell_runs)
        skip = int(0)
        while live != 0:
            t = float(0.0)
            if bisecting == 0:
                if k > k_end:
                    live = 0  # no hit
                    continue
                t = t_start + float(k) * dt
            else:
                if bisection_done(lo, hi, sd.tol):
                    hit_t = 0.5 * (lo + hi)
                    hit_owner = owner_hi
                    live = 0
                    continue
                t = 0.5 * (lo + hi)
            p = o + d * t
            c = cell_coords(sd, p)
            cell = cell_id(sd, c)
            if bisecting == 0:
                if sd.cell_start[cell] == sd.cell_start[cell + 1]:  # empty: on to the cell's exit
                    last_cell = cell
                    k = next_lattice(t_start, dt, cell_exit(sd, cell, c, o, d, t, grid_in, grid_out), k)
                    continue
                if cell != last_cell:  # a new cell: straight to where the ray first enters a bound
                    # (a ray meets a cell once, but the far list again past the grid: last_cell tracks
                    # empty cells too, so that the far list's runs are looked at afresh there)
                    last_cell = cell
                    entry, skip = cell_runs(sd, cell, p, d, cell_exit(sd, cell, c, o, d, t, grid_in, grid_out) - t)
                    skip_cell = wp.where(cell == sd.far_cell, -1, cell)  # the runs that miss the rest of
                    # the ray in this cell are skipped (not in the far list, which is not one convex cell)
                    t_in = t + entry
                    if t_in > t:
                        k = next_lattice(t_start, dt, t_in, k)
                        continue
            # the evaluation's other points, if they lie in this cell
            n = int(1)
            t1 = t
            t2 = t
            if bisecting == 0:
                want = wp.min(sd.march_points, k_end - k + 1)
                if want > 1:
                    t1 = t_start + float(k + 1) * dt
                    if cell_id(sd, cell_coords(sd, o + d * t1)) == cell:
                        n = 2
                        if want > 2:
                            t2 = t_start + float(k + 2) * dt
                            if cell_id(sd, cell_coords(sd, o + d * t2)) == cell:
                                n = 3
            else:
                t1, t2, n = bisect_points(sd, o, d, cell, lo, t, hi)
            cell_skip = int(0)
            if cell == skip_cell:
                cell_skip = skip
            g, owner = eval_cell(sd, cell, p, o + d * t1, o + d * t2, n, cell_skip,
                                 wp.static(FLAG_NO_SHADOW if any_hit else FLAG_NO_CAMERA))
            if bisecting == 0:
                j = n  # the first point inside, or outside every bound; n if none is
                for q in range(3):
                    if j == n and q < n:
                        if g[q] > 0.0 or g[q] == NO_HIT:
                            j = q
                if j == n:
                    k += n
                else:
                    tj = pick(j, wp.vec3(t, t1, t2))
                    pj = o + d * tj
                    if pick(j, g) > 0.0:
                        if k + j == 0 or wp.static(any_hit):  # the ray starts inside (or any hit will do)
                            hit_t = tj
                            hit_owner = pick_int(j, owner)
                            live = 0
                            continue
                        bisecting = 1
                        lo = tj - dt
                        hi = tj
                        owner_hi = pick_int(j, owner)
                        skip_cell = -1  # while bisecting, runs are skipped only where they miss the bracket
                        if cell_id(sd, cell_coords(sd, pj - d * dt)) == cell:
                            skip_cell = cell
                            entry, skip = cell_runs(sd, cell, o + d * lo, d, hi - lo)
                    else:  # outside every bound here: on to where the ray enters one, or the next cell
                        span = cell_exit(sd, cell, c, o, d, tj, grid_in, grid_out) - tj
                        entry, skip = cell_runs(sd, cell, pj, d, span)
                        skip_cell = wp.where(cell == sd.far_cell, -1, cell)
                        k = next_lattice(t_start, dt, tj + entry, k + j)
            else:
                lo, hi, owner_hi = bisect_step(lo, hi, owner_hi, t, t1, t2, n, g, owner)
        return hit_t, hit_owner

    return trace_lattice


trace_lattice = wp.func(_trace_function(False))
trace_lattice_any = wp.func(_trace_function(True))  # shadow rays: whether, not where



@wp.func
def camera_field(sd: SceneData, p: wp.vec3):
    """G(p) and its owner as camera rays see them (blobs hidden from the camera left out)."""
    g, owner = eval_cell(sd, cell_id(sd, cell_coords(sd, p)), p, p, p, 1, 0, FLAG_NO_CAMERA)
    return g[0], owner[0]


@wp.func
def trace_exit(sd: SceneData, o: wp.vec3, d: wp.vec3, t_start: float, t_end: float, blob: int):
    """Where a camera ray inside blob `blob` at t_start leaves it before t_end (docs/math.md 15:
    a partly transparent blob's far side): (t, the blob it enters there, -1 for none, or -2 where
    it does not leave before t_end, t then t_end). The lattice step from t_start, the step that
    leaves bisected to tol; t is the bracket's outer end, so that marching on starts outside.
    One evaluation site, as trace_lattice (the field's code is inlined once)."""
    lo = t_start
    hi = t_end
    t = t_start
    after = int(-2)
    bisecting = int(0)
    while True:
        if bisecting == 0:
            if t >= t_end:
                return t_end, int(-2)
            t = wp.min(t + sd.dt, t_end)
        else:
            if bisection_done(lo, hi, sd.tol):
                return hi, after
            t = 0.5 * (lo + hi)
        g, owner = camera_field(sd, o + d * t)
        if g > 0.0 and owner == blob:
            lo = t
        else:
            hi = t
            after = wp.where(g > 0.0, owner, -1)
            bisecting = 1
    return hi, after
