"""Exact marching (docs/math.md 6.5) and the choice of marcher: each ray is traced by the paper's
fixed-step lattice (trace.py) or, with `SceneData.exact`, by segment tracing: windows of the ray
that bounds of every deformed field over the whole window prove free of surfaces are passed."""

import warp as wp

from .data import (
    DUAL_LAYER,
    FLAG_NO_CAMERA,
    FLAG_NO_SHADOW,
    MODULE_OPTIONS,
    RUN_SLACK_BOUND,
    RUN_SLACK_SPAN,
    T_NEVER,
    SceneData,
)
from .fields import field, seg_dir, segment_dist2, segments_dist2
from .trace import (
    bisect_points,
    bisect_step,
    bisection_done,
    capsule_interval,
    cell_coords,
    cell_exit,
    cell_id,
    eval_cell,
    ray_box,
    seg_widest,
    trace_lattice,
    trace_lattice_any,
)

wp.set_module_options(MODULE_OPTIONS)

EXACT_GROW = wp.constant(1.0001)  # the bounds' growth against float32 rounding
EXACT_JUMP = wp.constant(0.01)  # of min_step: a ray bound nearer than this is where the window starts
RAY_BOUND_STEPS = wp.constant(8)  # bisection steps of ray_bound (dual layer): within 1/256 of the bound


# --- the bounds (docs/math.md 6.5) ------------------------------------------------------------

@wp.func
def taper_of(sd: SceneData, rng: wp.vec2i):
    """(w_min, c) of a skeleton's segments: its smallest width factor and the largest |w_b - w_a| /
    |b - a|; (1, 0) for an untapered one."""
    w_min = float(1.0)
    c = float(0.0)
    if sd.tapered != 0:
        w_min = float(T_NEVER)
        for s in range(rng[0], rng[0] + rng[1]):
            w = sd.seg_w[s]
            w_min = wp.min(w_min, wp.min(w[0], w[0] + w[1]))
            c = wp.max(c, wp.abs(w[1]) * wp.sqrt(sd.seg_d[s][3]))  # seg_d[3] = 1 / |b - a|^2 (0: a point)
    return wp.vec2(w_min, c)


@wp.kernel
def exact_tapers_kernel(sd: SceneData, obj_taper: wp.array(dtype=wp.vec2), nbr_taper: wp.array(dtype=wp.vec2)):
    """Exact marching in a scene with tapered lines (docs/math.md 6.5): taper_of for each object
    (the first obj_taper.shape[0] threads) and for each neighbour entry's neighbour (the others),
    which bound how fast their normalised distances change along a ray."""
    k = wp.tid()
    n = obj_taper.shape[0]
    if k < n:
        obj_taper[k] = taper_of(sd, sd.obj_seg[k])
    else:
        nbr_taper[k - n] = taper_of(sd, sd.nbr_seg[k - n])


# --- the ray bounds ----------------------------------------------------------------------------

@wp.func
def ray_segment_dist(p: wp.vec3, d: wp.vec3, span: float, a: wp.vec3, sdir: wp.vec4):
    """The least distance between the stretch of ray p + s d, s in [0, span] (d a unit vector), and
    the segment from a along sdir (as SceneData.seg_d; a point when sdir[3] = 0): the closest
    points of two segments, with the clamps of each end."""
    ab = seg_dir(sdir)
    r = p - a
    c = wp.dot(d, r)
    s = wp.clamp(-c, 0.0, span)
    u = float(0.0)
    if sdir[3] > 0.0:
        e = wp.dot(ab, ab)
        b = wp.dot(d, ab)
        f = wp.dot(ab, r)
        denom = e - b * b
        s = float(0.0)
        if denom > 1.0e-6 * e:
            s = wp.clamp((b * f - c * e) / denom, 0.0, span)
        u = (b * s + f) * sdir[3]
        if u < 0.0:
            u = 0.0
            s = wp.clamp(-c, 0.0, span)
        elif u > 1.0:
            u = 1.0
            s = wp.clamp(b - c, 0.0, span)
    return wp.length(r + d * s - ab * u)


@wp.func
def taper_reach(taper: wp.vec2, r: float, s: float, sign: float):
    """The least (sign -1) or largest (sign 1) normalised distance of a skeleton of taper (w_min, c)
    at distance s from a point at normalised distance r: from |grad r^| <= (1 + r^ c) / w_min,
    ((1 + r c) exp(sign c s / w_min) - 1) / c, or r + sign s / w_min untapered."""
    c = taper[1]
    if c > 0.0:
        return ((1.0 + r * c) * wp.exp(sign * c * s / taper[0]) - 1.0) / c
    return r + sign * s / taper[0]


@wp.func
def run_range(sd: SceneData, first: int, count: int, taper: wp.vec2, p: wp.vec3, d: wp.vec3, span: float):
    """(least, largest) normalised distance to the segments first .. first + count - 1 over the
    stretch of ray from p to p + span d. Untapered: the least exactly (ray_segment_dist), the largest
    at most each segment's larger distance at the stretch's ends (a distance to a segment is convex
    along a line). Tapered: bounds from the ends' normalised distances through taper_reach over
    half the stretch, and the least at least the least world distance over each segment's widest
    factor."""
    lo = float(T_NEVER)
    hi = float(T_NEVER)
    pe = p + d * span
    if sd.tapered != 0:
        for s in range(first, first + count):
            lo = wp.min(lo, ray_segment_dist(p, d, span, sd.seg_a[s], sd.seg_d[s]) / seg_widest(sd, s))
        r2 = segments_dist2(sd, first, count, p, pe, pe, 2)
        r0 = wp.sqrt(r2[0])
        r1 = wp.sqrt(r2[1])
        lo = wp.max(lo, wp.min(taper_reach(taper, r0, 0.5 * span, -1.0), taper_reach(taper, r1, 0.5 * span, -1.0)))
        hi = wp.max(taper_reach(taper, r0, 0.5 * span, 1.0), taper_reach(taper, r1, 0.5 * span, 1.0))
        return lo, hi
    for s in range(first, first + count):
        a = sd.seg_a[s]
        sdir = sd.seg_d[s]
        lo = wp.min(lo, ray_segment_dist(p, d, span, a, sdir))
        hi = wp.min(hi, wp.sqrt(wp.max(segment_dist2(p, a, sdir), segment_dist2(pe, a, sdir))))
    return lo, hi


@wp.func
def cubic_sup(a: float, b: float, c: float, lo: float, hi: float):
    """sup of ((a s + b) s + c) s on [lo, hi]: its ends and its turning points inside."""
    m = wp.max(((a * lo + b) * lo + c) * lo, ((a * hi + b) * hi + c) * hi)
    # turning points: 3 a s^2 + 2 b s + c = 0
    if a != 0.0:
        disc = b * b - 3.0 * a * c
        if disc >= 0.0:
            q = wp.sqrt(disc)
            for k in range(2):
                x = (-b + (2.0 * float(k) - 1.0) * q) / (3.0 * a)
                if x > lo and x < hi:
                    m = wp.max(m, ((a * x + b) * x + c) * x)
    elif b != 0.0:
        x = -c / (2.0 * b)
        if x > lo and x < hi:
            m = wp.max(m, (b * x + c) * x)
    return m


@wp.func
def bulge_range_sup(sd: SceneData, r_lo: float, r_hi: float, par_j: wp.vec4, coef: wp.vec4):
    """An upper bound of neighbour j's term d_ij (its bulge without the envelope e(f_i) <= 1; a
    compression, below 0, counts as 0) over points whose normalised distance to j's skeleton lies in
    [r_lo, r_hi] (docs/math.md 6.5): the exact sup of the pieces of deformation_term there."""
    if sd.model == DUAL_LAYER:
        w = coef[3]
        s0 = wp.max(r_lo - par_j[1], 0.0)
        s1 = wp.min(r_hi - par_j[1], w)
        if s0 >= s1:
            return 0.0
        half = 0.5 * w
        if s0 >= half:  # C (s - w)^2 (4 s - w) falls on [w / 2, w]
            sw = s0 - w
            return coef[2] * sw * sw * (4.0 * s0 - w)
        return cubic_sup(coef[0], coef[1], par_j[0], s0, wp.min(s1, half))  # its value at w / 2 is the outer's largest
    f_hi = wp.min(field(sd.model, r_lo, par_j), sd.iso)
    f_lo = wp.max(field(sd.model, r_hi, par_j), sd.c)
    if f_lo >= f_hi:
        return 0.0
    h = coef[0]
    m = coef[1]
    best = float(0.0)
    if f_lo <= m:  # h smoothstep((f - c) / (m' - c)) rises to m'
        t = (wp.min(f_hi, m) - sd.c) * coef[2]
        best = h * t * t * (3.0 - 2.0 * t)
    if f_hi > m and coef[3] > 0.0:  # h + (L' - 3h) u^2 + (2h - L') u^3, u = (f - m') / L' in [0, 1]
        big_l = sd.iso - m
        u0 = (wp.max(f_lo, m) - m) * coef[3]
        u1 = (f_hi - m) * coef[3]
        best = wp.max(best, h + cubic_sup(2.0 * h - big_l, big_l - 3.0 * h, 0.0, u0, u1))
    return best


@wp.func
def ray_bound(sd: SceneData, par: wp.vec4, bound: float, bulges: float):
    """The normalised distance from an object's skeleton beyond which g_i < iso where its bulges
    sum to at most `bulges`: rho where they are 0, else where f_i = iso - bulges (the single layers'
    k / (iso - bulges + 1); the dual layer's by bisection, its outer end), grown, at most the bound
    rho+."""
    rho = par[3]
    if bulges <= 0.0:
        return rho
    v = sd.iso - bulges
    if v <= 0.0:
        return bound
    r = bound
    if sd.model == DUAL_LAYER:
        lo = rho
        for _ in range(RAY_BOUND_STEPS):
            mid = 0.5 * (lo + r)
            if field(sd.model, mid, par) > v:
                lo = mid
            else:
                r = mid
    else:
        r = par[0] / (v + 1.0)
    return wp.min(r * EXACT_GROW, bound)


@wp.func
def ray_bulges(sd: SceneData, nb: wp.vec2i, p: wp.vec3, d: wp.vec3, span: float):
    """Bulges' sum, at most, over the stretch of ray from p to p + span d, for an object with
    neighbour entries nb: each neighbour's bulge_range_sup over the range of its distance there."""
    bulges = float(0.0)
    for e in range(nb[0], nb[0] + nb[1]):
        rng = sd.nbr_seg[e]
        taper = wp.vec2(1.0, 0.0)
        if sd.tapered != 0:
            taper = sd.nbr_taper[e]
        r_lo, r_hi = run_range(sd, rng[0], rng[1], taper, p, d, span)
        bulges += bulge_range_sup(sd, r_lo / EXACT_GROW, r_hi * EXACT_GROW, sd.nbr_opar[e], sd.nbr_coef[e])
    return bulges * EXACT_GROW


@wp.func
def run_interval(sd: SceneData, item: wp.vec3i, p: wp.vec3, d: wp.vec3, r: float):
    """The hull of the ray's intervals (from p) in the capsules of normalised radius r around the
    segments of a cell item's run (a tapered segment's: its widest end's)."""
    lo = float(T_NEVER)
    hi = float(-T_NEVER)
    for s in range(item[1], item[1] + item[2]):
        t0, t1 = capsule_interval(p, d, sd.seg_a[s], sd.seg_d[s], r * seg_widest(sd, s))
        lo = wp.min(lo, t0)
        hi = wp.max(hi, t1)
    return lo, hi


@wp.func
def exact_stretch(sd: SceneData, cell: int, p: wp.vec3, d: wp.vec3, span: float, hide: int):
    """What exact marching knows of the window of ray from p (t' = 0) to t' = span in `cell`
    (docs/math.md 6.5): the first t' in [0, span] inside an undeformed blob (T_NEVER if none) and
    its object; u0, the first t' within an object's ray bound, before which no surface lies on the
    window (T_NEVER if none); and the bits (as cell_runs') of the runs that cannot be inside
    anywhere the window's evaluations and bracket lie: those whose bound capsules miss the window,
    or start past both the hit and u0 + dt, and those whose ray bound misses it. An object's ray
    bound (ray_bound) is the normalised distance beyond which g_i < iso with its bulges at most
    what ray_bulges finds on the part of the window inside its bound capsules. A tapered segment's
    undeformed blob is no capsule: only its ray bound's widest capsule counts, never as a hit."""
    hit = float(T_NEVER)
    owner = int(-1)
    u0 = float(T_NEVER)
    missing = int(0)
    first = sd.cell_start[cell]
    for q in range(first, sd.cell_start[cell + 1]):
        item = sd.cell_items[q]
        i = item[0]
        bit = int(0)
        if q - first < 32:
            bit = 1 << (q - first)
        bound = sd.obj_bound[i]
        slack = span * RUN_SLACK_SPAN + bound * RUN_SLACK_BOUND
        c0, c1 = run_interval(sd, item, p, d, bound)
        lo = wp.max(c0, 0.0)
        hi = wp.min(c1, span)
        last = wp.min(hit, u0 + sd.dt)  # the window's evaluations and bracket lie before this: an item
        if c1 < -slack or c0 > wp.min(span, last) + slack:  # starting past it cannot change the hit, nor
            missing = missing | bit  # what the marcher does from u0
            continue
        if lo > hi or lo > last:
            continue
        if hide != 0:
            if (sd.obj_flags[i] & hide) != 0:
                continue
        par = sd.obj_par[i]
        r_ray = ray_bound(sd, par, bound, ray_bulges(sd, sd.obj_nbr[i], p + d * lo, d, hi - lo))
        c0, c1 = run_interval(sd, item, p, d, r_ray)
        lo = wp.max(lo, c0)
        hi = wp.min(hi, c1)
        if lo <= hi and sd.tapered != 0:  # a tapered run's normalised distance over the stretch
            r_lo, _r_hi = run_range(sd, item[1], item[2], sd.obj_taper[i], p + d * lo, d, hi - lo)
            if r_lo >= r_ray:
                lo = float(T_NEVER)
        if lo > hi:  # below iso all along the stretch
            missing = missing | bit
            continue
        u0 = wp.min(u0, lo)
        for s in range(item[1], item[1] + item[2]):  # the undeformed blob's capsules (untapered segments)
            w = wp.vec2(1.0, 0.0)
            if sd.tapered != 0:
                w = sd.seg_w[s]
            if w[1] == 0.0:
                t0, t1 = capsule_interval(p, d, sd.seg_a[s], sd.seg_d[s], par[3] * w[0])
                if t1 >= 0.0 and t0 < hit and t0 <= span:
                    hit = wp.max(t0, 0.0)
                    owner = i
    return hit, owner, u0, missing


def _exact_function(any_hit: bool):
    """trace_exact's function, or with any_hit (shadow rays) one that stops at the first point
    found inside a blob."""

    def trace_exact(sd: SceneData, o: wp.vec3, d: wp.vec3, t_start: float, t_end: float):
        """First hit (t, owner) of the ray on [t_start, t_end] (owner -1 for none) by exact marching
        (docs/math.md 6.5), a segment tracing: the ray is proven free of surfaces up to t, and
        exact_stretch looks at a window beyond t, at first the rest of the cell. A window in no ray
        bound is free: t moves past it and the next window is twice as long. Where an undeformed
        blob comes first, that is the hit; where one comes within a lattice step of the first ray
        bound, that step brackets the hit. Else t moves to the first ray bound and, where that is
        where the window starts, G is evaluated at the window's end (at most a step on): inside,
        the window brackets the hit; outside, the window is halved, or passed once it is shorter
        than min_step. Bisection ends a bracket at tol."""
        tb0, tb1 = ray_box(o, d, sd.scene_lo, sd.scene_hi)
        t = wp.max(t_start, tb0)
        tz = wp.min(t_end, tb1)
        t_in = t
        live = int(1)
        hit_t = float(0.0)
        hit_owner = int(-1)
        if t > tz or sd.cell_items.shape[0] == 0:
            live = 0
        grid_in, grid_out = ray_box(o, d, sd.grid_origin, sd.grid_hi)
        if grid_in > grid_out:
            grid_in = float(T_NEVER)
            grid_out = float(-T_NEVER)
        hide = wp.static(FLAG_NO_SHADOW if any_hit else FLAG_NO_CAMERA)
        bisecting = int(0)
        lo = float(0.0)
        hi = float(0.0)
        last_cell = int(-1)
        window = float(T_NEVER)  # the next window's length
        skip = int(0)  # the runs of last_cell that cannot be inside on the window (exact_stretch)
        while live != 0:
            # this turn's evaluation, at one site (it keeps the CUDA kernel's code and registers down):
            # a bisection's points, or a window's end
            mid = float(0.0)
            t1 = float(0.0)
            t2 = float(0.0)
            n = int(1)
            ecell = int(0)
            eskip = int(0)
            step = float(0.0)
            span = float(0.0)
            if bisecting != 0:
                if bisection_done(lo, hi, sd.tol):
                    hit_t = 0.5 * (lo + hi)
                    live = 0
                    continue
                mid = 0.5 * (lo + hi)  # and with bisect_split the midpoints of both halves: two steps
                ecell = cell_id(sd, cell_coords(sd, o + d * mid))
                t1, t2, n = bisect_points(sd, o, d, ecell, lo, mid, hi)
                eskip = wp.where(ecell == last_cell, skip, 0)  # the bracket lies in the window
            else:
                if t > tz or (t == tz and t > t_in):
                    live = 0  # no hit
                    continue
                p = o + d * t
                c = cell_coords(sd, p)
                cell = cell_id(sd, c)
                exit_t = wp.max(cell_exit(sd, cell, c, o, d, t, grid_in, grid_out), t + sd.min_step)
                if sd.cell_start[cell] == sd.cell_start[cell + 1]:  # empty: on to the cell's exit
                    last_cell = cell
                    t = exit_t
                    continue
                rest = wp.min(exit_t, tz) - t
                if cell != last_cell:  # a new cell: the first window is all of the ray in it
                    last_cell = cell
                    window = rest
                span = wp.min(window, rest)
                hit_a, owner_a, u0, skip = exact_stretch(sd, cell, p, d, span, hide)
                if u0 == T_NEVER:  # no surface on the window
                    t = t + span
                    window = 2.0 * span
                    continue
                if hit_a <= u0 or (wp.static(any_hit) and owner_a >= 0):  # no ray bound before the blob
                    hit_t = t + hit_a
                    hit_owner = owner_a
                    live = 0
                    continue
                if hit_a - u0 <= sd.dt and (u0 > 0.0 or t > t_in):  # G < 0 at u0, > 0 in the blob:
                    bisecting = 1  # a bracket of at most a step, as the lattice's
                    lo = t + u0
                    hi = t + hit_a
                    hit_owner = owner_a
                    continue
                if u0 > EXACT_JUMP * sd.min_step:  # on to the first ray bound, where the next window starts
                    t = t + u0
                    window = wp.max(span - u0, sd.min_step)
                    continue
                step = wp.min(wp.max(span, sd.min_step), sd.dt)
                if t == t_in:
                    step = 0.0  # the ray may start inside a bulge: G at t first
                mid = t + step
                t1 = mid
                t2 = mid
                ecell = cell
                eskip = skip
            g, owner = eval_cell(sd, ecell, o + d * mid, o + d * t1, o + d * t2, n, eskip, hide)
            if bisecting != 0:
                lo, hi, hit_owner = bisect_step(lo, hi, hit_owner, mid, t1, t2, n, g, owner)
            elif g[0] > 0.0:
                hit_owner = owner[0]
                if step == 0.0 or wp.static(any_hit):  # the ray starts inside (or any hit will do)
                    hit_t = mid
                    live = 0
                else:
                    bisecting = 1
                    lo = t
                    hi = mid
            elif step == 0.0:
                t_in = -T_NEVER  # G < 0 where the ray starts: on as from any other point
                window = span
            elif step <= sd.min_step:  # a stretch shorter than min_step may be passed
                t = mid
                window = 2.0 * step
            else:
                window = 0.5 * step
        return hit_t, hit_owner

    return trace_exact


trace_exact = wp.func(_exact_function(False))
trace_exact_any = wp.func(_exact_function(True))


@wp.func
def trace(sd: SceneData, o: wp.vec3, d: wp.vec3, t_start: float, t_end: float):
    """First hit (t, owner) of a camera ray on [t_start, t_end]: the paper's lattice or exact
    marching, as the scene says (owner -1 for no hit)."""
    if sd.exact != 0:
        return trace_exact(sd, o, d, t_start, t_end)
    return trace_lattice(sd, o, d, t_start, t_end)


@wp.func
def trace_any(sd: SceneData, o: wp.vec3, d: wp.vec3, t_start: float, t_end: float):
    """Whether a shadow ray meets a blob on [t_start, t_end], and where (trace's choice of marcher)."""
    if sd.exact != 0:
        return trace_exact_any(sd, o, d, t_start, t_end)
    return trace_lattice_any(sd, o, d, t_start, t_end)
