"""Warp kernels: fields, deformation, marching points, shading (SPEC sections 2-6).

One fused launch per frame computes every output. Each thread is one pixel (a warp takes an
8x4 tile): it casts `samples` rays (sample 0 at the pixel centre, the rest jittered), marches
each with SPEC 6's fixed-step lattice t_k = t_start + k dt, refines the first outside->inside
bracket by bisection and shades the hit.

The fast path samples the *same* lattice as fixed-step marching, so it finds the same first
hit; it only skips lattice points that are provably outside: points in grid cells no object
bound reaches, and points outside the bound spheres and capsules (radius rho+) of every object
listed in their cell, whose ray intervals are exact (`capsule_interval`). The bisection takes
the same midpoints; inside one cell it leaves out the objects whose bounds miss its bracket.
Each evaluation takes up to three points of one cell at once (the next lattice points, or two
bisection steps), sharing their loads, which changes no bit of the picture.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # no gradients needed: half the compile time

FAR = wp.constant(1.0e10)  # background depth, as Blender's Depth pass
NO_HIT = wp.constant(-1.0e30)


@wp.struct
class SceneData:
    model: int  # 0 dual layer, 1 single layer, 2 scaled single layer
    iso: float
    c: float
    dt: float
    tol: float
    march_points: int  # lattice points evaluated together while marching (1-3, Renderer.march_points)
    bisect_split: int  # 1: two bisection steps per evaluation (Renderer.bisect_split)
    seg_a: wp.array(dtype=wp.vec3)  # a segment's first end
    seg_d: wp.array(dtype=wp.vec4)  # b - a, and 1 / |b - a|^2 (0 for a point): no division per distance
    obj_seg: wp.array(dtype=wp.vec2i)  # first segment, count
    obj_par: wp.array(dtype=wp.vec4)  # k, r0, support radius, rho
    obj_bound: wp.array(dtype=float)  # rho+
    obj_color: wp.array(dtype=wp.vec3)
    obj_nbr: wp.array(dtype=wp.vec2i)  # first neighbour entry, count
    nbr_obj: wp.array(dtype=int)
    nbr_par: wp.array(dtype=wp.vec2)  # dual: a0, w; single layers: h', m'
    nbr_coef: wp.array(dtype=wp.vec4)  # the same terms as coefficients (prepare.term_coefficients)
    nbr_seg: wp.array(dtype=wp.vec2i)  # the neighbour's obj_seg and obj_par, copied per entry: one
    nbr_opar: wp.array(dtype=wp.vec4)  # dependent load less in the deformation loop
    grid_origin: wp.vec3
    inv_cell: float
    cell: float
    grid_dims: wp.vec3i
    grid_hi: wp.vec3
    far_cell: int  # the last "cell": the far list, for every point outside the grid
    scene_lo: wp.vec3  # the box of every bound, far list included
    scene_hi: wp.vec3
    cell_start: wp.array(dtype=int)
    cell_items: wp.array(dtype=wp.vec3i)  # object, first segment, segment count (a run near the cell)


@wp.struct
class CameraData:
    inv_proj: wp.mat44
    inv_view: wp.mat44
    is_ortho: int
    clip_start: float
    clip_end: float
    width: int
    height: int


# --- distances ------------------------------------------------------------------------------

@wp.func
def seg_dir(d: wp.vec4):
    return wp.vec3(d[0], d[1], d[2])


@wp.func
def segment_closest(p: wp.vec3, a: wp.vec3, d: wp.vec4):
    """The point nearest to p of the segment from a along d's b - a (d[3] = 1 / |b - a|^2, 0 for a
    zero-length segment, which is its point)."""
    ab = seg_dir(d)
    return a + ab * wp.clamp(wp.dot(p - a, ab) * d[3], 0.0, 1.0)


@wp.func
def segment_dist2(p: wp.vec3, a: wp.vec3, d: wp.vec4):
    q = p - segment_closest(p, a, d)
    return wp.dot(q, q)


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return rsqrtf(x);
#else
    return 1.0f / sqrtf(x);
#endif
""")
def rsqrt(x: float) -> float:
    """1 / sqrt(x): one instruction on CUDA (sqrt then a division are two, in a chain)."""
    ...


@wp.func
def segments_dist2(sd: SceneData, first: int, count: int, p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, n: int):
    """Squared distances from the first n of p0, p1, p2 to the segments first .. first + count - 1
    (1e30 for the others): each segment is loaded once for all of them."""
    d0 = float(1.0e30)
    d1 = float(1.0e30)
    d2 = float(1.0e30)
    for s in range(first, first + count):
        a = sd.seg_a[s]
        sdir = sd.seg_d[s]
        d0 = wp.min(d0, segment_dist2(p0, a, sdir))
        if n > 1:
            d1 = wp.min(d1, segment_dist2(p1, a, sdir))
            if n > 2:
                d2 = wp.min(d2, segment_dist2(p2, a, sdir))
    return wp.vec3(d0, d1, d2)


@wp.func
def skeleton_nearest(sd: SceneData, i: int, p: wp.vec3):
    """Distance to i's skeleton and the unit vector from its nearest point to p (its gradient)."""
    rng = sd.obj_seg[i]
    best = float(1.0e30)
    q_best = p
    for s in range(rng[0], rng[0] + rng[1]):
        q = segment_closest(p, sd.seg_a[s], sd.seg_d[s])
        d2 = wp.dot(p - q, p - q)
        if d2 < best:
            best = d2
            q_best = q
    r = wp.sqrt(best)
    u = wp.vec3(0.0, 0.0, 0.0)
    if r > 0.0:
        u = (p - q_best) / r
    return r, u


# --- SPEC 2: fields -------------------------------------------------------------------------

@wp.func
def dual_coefficients(par: wp.vec4):
    """q = r0 - R, A and B of the dual layer's deformable layer (SPEC 2.1)."""
    k = par[0]
    r0 = par[1]
    big_r = par[2]
    q = r0 - big_r
    return q, -k * q - 2.0, k * r0 * q - big_r + 3.0 * r0


@wp.func
def field(model: int, r: float, par: wp.vec4):
    k = par[0]
    if model == 0:
        r0 = par[1]
        big_r = par[2]
        if r <= r0:
            return k * (r0 - r) + 1.0
        if r <= big_r:
            q, a, b = dual_coefficients(par)
            return (r - big_r) * (r - big_r) * (a * r + b) / (q * q * q)
        return 0.0
    x = wp.max(r / k, 1.0e-6)
    if x <= 1.0:
        return 1.0 / x - 1.0
    return 0.0


@wp.func
def field_sq(model: int, r2: float, par: wp.vec4):
    """f at squared distance r2: the single layer's k / r - 1 (r < k, at most 1e6 - 1) as k
    rsqrt(r2), without r; the dual layer through field."""
    if model == 0:
        return field(model, wp.sqrt(r2), par)
    k = par[0]
    if r2 >= k * k:
        return 0.0
    return wp.min(k * rsqrt(r2), 1.0e6) - 1.0


@wp.func
def field_slope(model: int, r: float, par: wp.vec4):
    """df/dr."""
    k = par[0]
    if model == 0:
        r0 = par[1]
        big_r = par[2]
        if r <= r0:
            return -k
        if r <= big_r:
            q, a, b = dual_coefficients(par)
            return (2.0 * (r - big_r) * (a * r + b) + a * (r - big_r) * (r - big_r)) / (q * q * q)
        return 0.0
    x = r / k
    if x > 1.0e-6 and x <= 1.0:
        return -k / (r * r)
    return 0.0


# --- SPEC 4: deformation terms --------------------------------------------------------------

@wp.func
def deformation_term(model: int, iso: float, c: float, fj: float, rj: float, par_j: wp.vec4, coef: wp.vec4):
    """d_ij at a point where j's field is fj (distance rj, used by the dual layer only); coef are
    the pair's terms as prepare.term_coefficients writes them: dual A, B, C, w; single layers
    h', m', 1 / (m' - c), 1 / L' (0 when L' = 0). The single layers' branches are selects, so that
    a warp's lanes in different zones do not take turns."""
    if model == 0:
        if fj > iso:
            return iso - fj  # 4.1 interpenetration zone
        s = rj - par_j[1]  # 4.2 Gascuel
        w = coef[3]
        if s <= 0.0 or s > w:
            return 0.0
        if s <= 0.5 * w:
            return ((coef[0] * s + coef[1]) * s + par_j[0]) * s
        sw = s - w
        return coef[2] * sw * sw * (4.0 * s - w)
    h = coef[0]  # 4.3 / 4.4 (h', m' already scaled)
    m = coef[1]
    t = (fj - c) * coef[2]
    low = h * t * t * (3.0 - 2.0 * t)
    big_l = iso - m
    u = (fj - m) * coef[3]
    high = h + (big_l - 3.0 * h) * u * u + (2.0 * h - big_l) * u * u * u
    d = wp.where(fj <= m, low, high)
    d = wp.where(fj < c, 0.0, d)
    return wp.where(fj > iso, iso - fj, d)  # 4.1 interpenetration zone


@wp.func
def deformation_slope(model: int, iso: float, c: float, fj: float, rj: float, par_j: wp.vec4, npar: wp.vec2):
    """d(d_ij)/d(r_j): the chain rule through f_j for the single layers."""
    dfj = field_slope(model, rj, par_j)
    if fj > iso:
        return -dfj
    if model == 0:
        s = rj - par_j[1]
        k = par_j[0]
        a0 = npar[0]
        w = npar[1]
        if s <= 0.0 or s > w:
            return 0.0
        w2 = w * w
        if s <= 0.5 * w:
            return 12.0 * (w * k - 4.0 * a0) / (w2 * w) * s * s + 8.0 * (3.0 * a0 - w * k) / w2 * s + k
        sw = s - w
        return 4.0 * a0 * (2.0 * sw * (4.0 * s - w) + 4.0 * sw * sw) / (w2 * w)
    h = npar[0]
    m = npar[1]
    if fj < c:
        return 0.0
    if fj <= m:
        t = (fj - c) / (m - c)
        return h * 6.0 * t * (1.0 - t) / (m - c) * dfj
    big_l = iso - m
    u = (fj - m) / big_l
    return (2.0 * (big_l - 3.0 * h) * u + 3.0 * (2.0 * h - big_l) * u * u) / big_l * dfj


@wp.func
def deformed_field_gradient(sd: SceneData, i: int, p: wp.vec3):
    """The gradient of g_i at p (SPEC 4), analytically: zero where f_i <= 0."""
    ri, ui = skeleton_nearest(sd, i, p)
    par_i = sd.obj_par[i]
    if field(sd.model, ri, par_i) <= 0.0:
        return wp.vec3(0.0, 0.0, 0.0)
    grad = ui * field_slope(sd.model, ri, par_i)
    nb = sd.obj_nbr[i]
    for e in range(nb[0], nb[0] + nb[1]):
        j = sd.nbr_obj[e]
        par_j = sd.obj_par[j]
        rj, uj = skeleton_nearest(sd, j, p)
        fj = field(sd.model, rj, par_j)
        grad += uj * deformation_slope(sd.model, sd.iso, sd.c, fj, rj, par_j, sd.nbr_par[e])
    return grad


@wp.func
def base_field(model: int, live: int, r2: float, par: wp.vec4):
    """f_i at squared distance r2 where `live` (else 0), and whether it takes deformation terms."""
    if live != 0:
        f = field_sq(model, r2, par)
        if f > 0.0:
            return f, True
    return float(0.0), False


@wp.func
def term_sq(model: int, iso: float, c: float, rj2: float, par_j: wp.vec4, coef: wp.vec4):
    """d_ij at squared distance rj2 from j's skeleton (deformation_term; the distance itself is
    taken only for the dual layer, the single layers need f_j alone)."""
    rj = float(0.0)
    if model == 0:
        rj = wp.sqrt(rj2)
    return deformation_term(model, iso, c, field_sq(model, rj2, par_j), rj, par_j, coef)


@wp.func
def add_term(sd: SceneData, grows: bool, total: float, rj2: float, par_j: wp.vec4, coef: wp.vec4):
    if grows:
        return total + term_sq(sd.model, sd.iso, sd.c, rj2, par_j, coef)
    return total


@wp.func
def deformed_fields(sd: SceneData, par_i: wp.vec4, nb: wp.vec2i, p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, n: int,
                    r2: wp.vec3, near: int):
    """g_i (SPEC 4) at those of p0, p1, p2 whose bit is set in `near`, given i's parameters and
    neighbour entries and the points' squared distances r2 to i's skeleton: f_i plus the terms
    of the colliding objects where f_i > 0, and 0 where f_i <= 0. The neighbours' data and
    segments are loaded once for all the points."""
    t0, g0 = base_field(sd.model, near & 1, r2[0], par_i)
    t1, g1 = base_field(sd.model, near & 2, r2[1], par_i)
    t2, g2 = base_field(sd.model, near & 4, r2[2], par_i)
    if g0 or g1 or g2:
        for e in range(nb[0], nb[0] + nb[1]):
            rng = sd.nbr_seg[e]
            par_j = sd.nbr_opar[e]
            coef = sd.nbr_coef[e]
            rj2 = segments_dist2(sd, rng[0], rng[1], p0, p1, p2, n)
            t0 = add_term(sd, g0, t0, rj2[0], par_j, coef)
            t1 = add_term(sd, g1, t1, rj2[1], par_j, coef)
            t2 = add_term(sd, g2, t2, rj2[2], par_j, coef)
    return wp.vec3(t0, t1, t2)


@wp.func
def object_dist2(sd: SceneData, i: int, p: wp.vec3):
    rng = sd.obj_seg[i]
    return segments_dist2(sd, rng[0], rng[1], p, p, p, 1)


# --- SPEC 5: the scene, through the acceleration grid ---------------------------------------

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
def eval_cell(sd: SceneData, cell: int, p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, n: int, skip: int):
    """(G, owner) at the first n of p0, p1, p2 (points in one cell, n <= 3: the marcher's next
    lattice points, or a midpoint and the midpoints of its two halves), over the runs listed in
    `cell`, less those whose bit is set in `skip` (bit j for the cell's j-th run, j < 32): a
    caller skips runs it has shown cannot reach the points. Every run, object and neighbour is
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
            b0, o0 = keep_best(near & 1, g[0] - sd.iso, i, b0, o0)
            b1, o1 = keep_best(near & 2, g[1] - sd.iso, i, b1, o1)
            b2, o2 = keep_best(near & 4, g[2] - sd.iso, i, b2, o2)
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
        return float(1.0e30), float(-1.0e30)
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
        c0 = float(1.0e30)
        c1 = float(-1.0e30)
        if qa > 1.0e-12:
            disc = qb * qb - qa * qc
            if disc >= 0.0:
                h = wp.sqrt(disc)
                inv_qa = 1.0 / qa
                c0 = (-qb - h) * inv_qa
                c1 = (-qb + h) * inv_qa
        elif qc <= 0.0:  # along the axis, inside the cylinder: the caps' balls hold the interval
            c0 = 1.0e30
        # the slab 0 <= (o + t d - a).ba <= len2
        if wp.abs(dba) > 1.0e-20:
            inv_dba = 1.0 / dba
            u0 = -oba * inv_dba
            u1 = (len2 - oba) * inv_dba
            c0 = wp.max(c0, wp.min(u0, u1))
            c1 = wp.min(c1, wp.max(u0, u1))
        elif oba < 0.0 or oba > len2:
            c0 = 1.0e30
        if c0 <= c1:
            t0 = wp.min(t0, c0)
            t1 = wp.max(t1, c1)
    return t0, t1


@wp.func
def cell_runs(sd: SceneData, cell: int, p: wp.vec3, d: wp.vec3, span: float):
    """The runs listed in `cell` against the stretch of ray from p (t' = 0) to t' = span, through
    their bound capsules rho+ (SPEC 6's spheres and capsules give exact intervals; they are taken
    from p, near the cell, to keep float32 exact): the first t' in [0, span) where the ray is
    inside one (span if it enters none), and bit j set for each of the cell's first 32 runs whose
    capsules miss the stretch, with a little slack (1e-3 of the stretch and 1e-4 of the bound, for
    points that round into the cell): no point of it is inside their objects, so an evaluation
    there may skip them (eval_cell)."""
    best = span
    first = sd.cell_start[cell]
    missing = int(0)
    for q in range(first, sd.cell_start[cell + 1]):
        item = sd.cell_items[q]
        r = sd.obj_bound[item[0]]
        slack = span * 1.0e-3 + r * 1.0e-4
        meets = int(0)
        for s in range(item[1], item[1] + item[2]):
            t0, t1 = capsule_interval(p, d, sd.seg_a[s], sd.seg_d[s], r)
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
    g, owner = eval_cell(sd, cell_id(sd, cell_coords(sd, p)), p, p, p, 1, 0)
    return g[0], owner[0]


@wp.func
def ray_box(o: wp.vec3, d: wp.vec3, lo: wp.vec3, hi: wp.vec3):
    t0 = float(-1.0e30)
    t1 = float(1.0e30)
    for a in range(3):
        if wp.abs(d[a]) < 1.0e-20:
            if o[a] < lo[a] or o[a] > hi[a]:
                t0 = 1.0e30
                t1 = -1.0e30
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
    existed), and 1e30 past the grid."""
    if cell == sd.far_cell:
        if grid_in > t:
            return grid_in
        if t <= grid_out:
            return t
        return float(1.0e30)
    lo = sd.grid_origin + wp.vec3(float(c[0]), float(c[1]), float(c[2])) * sd.cell
    t = float(1.0e30)
    for a in range(3):
        if d[a] > 1.0e-20:
            t = wp.min(t, (lo[a] + sd.cell - o[a]) / d[a])
        elif d[a] < -1.0e-20:
            t = wp.min(t, (lo[a] - o[a]) / d[a])
    return t


MAX_LATTICE = wp.constant(1.0e9)  # lattice indices stay well inside int32, however small dt


@wp.func
def lattice_index(x: float):
    """int(x) for a lattice index computed in float, clamped so that it cannot overflow."""
    return int(wp.clamp(x, -1.0, MAX_LATTICE))


@wp.func
def next_lattice(t_start: float, dt: float, t: float, k: int):
    """First lattice index whose t_k >= t (a little conservative), and at least k + 1."""
    return wp.max(k + 1, lattice_index(wp.ceil((t - t_start) / dt - 1.0e-3)))


@wp.func
def bisection_done(lo: float, hi: float, tol: float):
    """The bracket is shorter than tol, or float32 cannot split it any more (far from the origin,
    tol can be below the spacing of floats: without this the bisection would never end)."""
    mid = 0.5 * (lo + hi)
    return hi - lo <= tol or mid <= lo or mid >= hi


@wp.func
def pick(j: int, v: wp.vec3):
    """v[j] for j in 0..2 (a select, so that v stays in registers)."""
    return wp.where(j == 0, v[0], wp.where(j == 1, v[1], v[2]))


@wp.func
def pick_int(j: int, v: wp.vec3i):
    return wp.where(j == 0, v[0], wp.where(j == 1, v[1], v[2]))


@wp.func
def trace(sd: SceneData, o: wp.vec3, d: wp.vec3, t_start: float, t_end: float):
    """First hit (t, owner) of the ray on [t_start, t_end]; owner -1 for no hit.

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
        grid_in = float(1.0e30)
        grid_out = float(-1.0e30)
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
        elif sd.bisect_split != 0:
            t1 = 0.5 * (lo + t)
            t2 = 0.5 * (t + hi)
            if not bisection_done(lo, t, sd.tol) and not bisection_done(t, hi, sd.tol):
                if cell_id(sd, cell_coords(sd, o + d * t1)) == cell and cell_id(sd, cell_coords(sd, o + d * t2)) == cell:
                    n = 3
        cell_skip = int(0)
        if cell == skip_cell:
            cell_skip = skip
        g, owner = eval_cell(sd, cell, p, o + d * t1, o + d * t2, n, cell_skip)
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
                    if k + j == 0:  # the ray starts inside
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
                    entry, skip = cell_runs(sd, cell, pj, d, cell_exit(sd, cell, c, o, d, tj, grid_in, grid_out) - tj)
                    skip_cell = wp.where(cell == sd.far_cell, -1, cell)
                    k = next_lattice(t_start, dt, tj + entry, k + j)
        else:
            if g[0] > 0.0:
                hi = t
                owner_hi = owner[0]
                if n == 3:  # the second step, in [lo, t]
                    if g[1] > 0.0:
                        hi = t1
                        owner_hi = owner[1]
                    else:
                        lo = t1
            else:
                lo = t
                if n == 3:  # in [t, hi]
                    if g[2] > 0.0:
                        hi = t2
                        owner_hi = owner[2]
                    else:
                        lo = t2
    return hit_t, hit_owner


# --- normals and shading --------------------------------------------------------------------

@wp.func
def owner_field(sd: SceneData, i: int, p: wp.vec3):
    """g_i(p), anywhere."""
    return deformed_fields(sd, sd.obj_par[i], sd.obj_nbr[i], p, p, p, 1, object_dist2(sd, i, p), 1)[0]


@wp.func
def surface_normal(sd: SceneData, i: int, p: wp.vec3):
    """Outward unit normal: minus the normalised gradient of the owner's g_i (SPEC 6)."""
    g = deformed_field_gradient(sd, i, p)
    n = wp.length(g)
    if n < 1.0e-20:
        return wp.vec3(0.0, 0.0, 0.0)
    return -g / n


@wp.func
def shade(n: wp.vec3, v: wp.vec3, albedo: wp.vec3, inv_view: wp.mat44):
    """Key and fill light fixed to the camera, an ambient term and a soft highlight (linear)."""
    key = wp.normalize(wp.transform_vector(inv_view, wp.vec3(-0.45, 0.55, 0.7)))
    fill = wp.normalize(wp.transform_vector(inv_view, wp.vec3(0.65, -0.25, 0.45)))
    nk = wp.max(wp.dot(n, key), 0.0)
    nf = wp.max(wp.dot(n, fill), 0.0)
    half = wp.normalize(key + v)
    spec = 0.22 * wp.pow(wp.max(wp.dot(n, half), 0.0), 48.0)
    light = 0.16 + 0.82 * nk + 0.28 * nf
    return albedo * light + wp.vec3(spec, spec, spec)


# --- camera ---------------------------------------------------------------------------------

@wp.func
def camera_ray(cam: CameraData, x: float, y: float):
    """World ray through image point (x, y) (pixels, rows from the top): o, d, t0, t1, cos."""
    ndc_x = 2.0 * x / float(cam.width) - 1.0
    ndc_y = 1.0 - 2.0 * y / float(cam.height)
    q = cam.inv_proj * wp.vec4(ndc_x, ndc_y, -1.0, 1.0)
    qv = wp.vec3(q[0], q[1], q[2]) / q[3]
    ov = wp.vec3(0.0, 0.0, 0.0)
    dv = wp.vec3(0.0, 0.0, -1.0)
    if cam.is_ortho != 0:
        ov = wp.vec3(qv[0], qv[1], 0.0)
    else:
        dv = wp.normalize(qv)
    cosv = -dv[2]
    o = wp.transform_point(cam.inv_view, ov)
    d = wp.normalize(wp.transform_vector(cam.inv_view, dv))
    return o, d, cam.clip_start / cosv, cam.clip_end / cosv, cosv


# --- pixels in tiles --------------------------------------------------------------------------

TILE_W = 8  # a warp of 32 threads takes an 8x4 tile of pixels: neighbouring rays march together
TILE_H = 4


@wp.func
def tile_pixel(t: int, width: int):
    """Pixel (x, y) of thread t: threads go tile by tile, tiles row by row (x may pass the width)."""
    tiles_x = (width + TILE_W - 1) / TILE_W
    tile = t / (TILE_W * TILE_H)
    lane = t - tile * (TILE_W * TILE_H)
    return (tile % tiles_x) * TILE_W + lane % TILE_W, (tile / tiles_x) * TILE_H + lane / TILE_W


# --- the fused frame kernel -----------------------------------------------------------------

# CUDA register cap of the render kernel: measured by tools/gpu_tune.py on an H200 and an H100
# (BENCHMARKS.md); a cap lets more warps stay resident, which these latency-bound rays need more
# than registers
RENDER_MAX_REGISTERS = 128
# The build of render_kernel the Renderer launches on CUDA (render_kernel_build): the cap above
# and fast math (approximate division and square root, denormals flushed), 1.4-2.1x faster on the
# H100; it moves a few grazing pixels in a million, within the CPU-against-CUDA agreement. "128"
# is the same cap with IEEE arithmetic. The CPU ignores both (it runs render_kernel as is).
CUDA_RENDER_BUILD = "128f"


def build_options(spec: str) -> dict:
    """wp.kernel's options for a build spec of the frame kernel: a CUDA register cap (255: none)
    with optional suffixes, s for spilling to shared memory and f for fast math ("255", "96s",
    "128f"). Each build is a module of its own, so that loading this module compiles none of
    them, and builds the renderer does not launch are never compiled."""
    return {"cuda_max_registers": int(spec.rstrip("sf")), "enable_backward": False, "module": "unique",
            "enable_cuda_smem_spilling": ("s" in spec) or None,
            "module_options": {"enable_backward": False, "fast_math": True} if "f" in spec else None}


@wp.func
def pixel_jitter(seed: int, idx: int):
    """The pixel's random rotation of its sample pattern (Cranley-Patterson)."""
    state = wp.rand_init(seed, idx)
    rx = wp.randf(state)
    ry = wp.randf(state)
    return rx, ry


@wp.func
def sample_ray(cam: CameraData, px: int, py: int, s: int, rx: float, ry: float):
    """Sample s of pixel (px, py): the centre for s = 0, then R2 low-discrepancy points, rotated."""
    jx = float(0.5)
    jy = float(0.5)
    if s > 0:
        jx = wp.mod(rx + float(s) * 0.7548776662, 1.0)
        jy = wp.mod(ry + float(s) * 0.5698402910, 1.0)
    return camera_ray(cam, float(px) + jx, float(py) + jy)


@wp.kernel(**build_options(str(RENDER_MAX_REGISTERS)))
def render_kernel(
    sd: SceneData,
    cam: CameraData,
    samples: int,
    seed: int,
    bottom_up: int,
    first_thread: int,
    rgba: wp.array(dtype=wp.vec4),
    depth: wp.array(dtype=float),
    normal: wp.array(dtype=wp.vec3),
    object_id: wp.array(dtype=int),
):
    """The frame: every pixel's samples traced and shaded, into the four outputs."""
    px, py = tile_pixel(first_thread + wp.tid(), cam.width)
    if px >= cam.width or py >= cam.height:
        return
    idx = py * cam.width + px
    rx, ry = pixel_jitter(seed, idx)
    out = idx
    if bottom_up != 0:  # Blender's row order: the output row of image row py
        out = (cam.height - 1 - py) * cam.width + px
    color = wp.vec3(0.0, 0.0, 0.0)
    cover = float(0.0)
    depth[out] = FAR
    normal[out] = wp.vec3(0.0, 0.0, 0.0)
    object_id[out] = 0
    for s in range(samples):
        o, d, t0, t1, cosv = sample_ray(cam, px, py, s, rx, ry)
        t, owner = trace(sd, o, d, t0, t1)
        if owner >= 0:
            p = o + d * t
            n = surface_normal(sd, owner, p)
            color += shade(n, -d, sd.obj_color[owner], cam.inv_view)
            cover += 1.0
            if s == 0:
                depth[out] = t * cosv
                normal[out] = n
                object_id[out] = owner + 1
    inv = 1.0 / float(samples)
    rgba[out] = wp.vec4(color[0] * inv, color[1] * inv, color[2] * inv, cover * inv)


_builds = {}


def render_kernel_build(spec: str):
    """The frame kernel a build spec names (build_options): "built" for render_kernel as
    decorated (the CPU's, and the IEEE build with the default cap), else a build of the same
    function. One kernel (and module) per spec and process."""
    if spec in ("", "built", "none"):
        return render_kernel
    if spec not in _builds:
        _builds[spec] = wp.kernel(render_kernel.func, **build_options(spec))
    return _builds[spec]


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
