"""Exact marching (docs/math.md 6.5) and the choice of marcher: each ray is traced by the paper's
fixed-step lattice (trace.py) or, with `SceneData.exact`, by steps that a Lipschitz bound of
every deformed field proves cannot pass a surface."""

import warp as wp

from .data import (
    DUAL_LAYER,
    ENVELOPE,
    FLAG_NO_CAMERA,
    FLAG_NO_SHADOW,
    MODULE_OPTIONS,
    NO_HIT,
    T_NEVER,
    SceneData,
)
from .fields import add_term, base_field, bulge_envelope, field, field_sq, segments_dist2
from .trace import (
    bisect_points,
    bisect_step,
    bisection_done,
    cell_coords,
    cell_exit,
    cell_id,
    cell_runs,
    eval_cell,
    keep_best,
    ray_box,
    scene_value,
    trace_lattice,
    trace_lattice_any,
)

wp.set_module_options(MODULE_OPTIONS)

EXACT_GROW = wp.constant(1.0001)  # the bounds' growth against float32 rounding
LOCAL_SAFE_STEPS = wp.constant(4)  # bisection steps of local_safe: within 1/16 of the longest safe step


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


@wp.func
def field_slope_sup(model: int, par: wp.vec4):
    """sup |f'(r)| for r >= rho, outside the undeformed blob: the dual layer's cone slope k or its
    cubic's steepest point; the single layer's k / rho^2."""
    k = par[0]
    if model == DUAL_LAYER:
        r0 = par[1]
        big_r = par[2]
        q = r0 - big_r
        a = -k * q - 2.0
        b = k * r0 * q - big_r + 3.0 * r0
        s = k
        if a != 0.0:  # f' is quadratic in r: its vertex, where f'' = 0
            rv = (4.0 * a * big_r - 2.0 * b) / (6.0 * a)
            if rv > r0 and rv < big_r:
                u = rv - big_r
                s = wp.max(s, wp.abs((2.0 * u * (a * rv + b) + a * u * u) / (q * q * q)))
        return s
    rho = par[3]
    return k / (rho * rho)


@wp.func
def quadratic_sup(a: float, b: float, c: float, lo: float, hi: float):
    """sup |a x^2 + b x + c| on [lo, hi]."""
    s = wp.max(wp.abs((a * lo + b) * lo + c), wp.abs((a * hi + b) * hi + c))
    if a != 0.0:
        xv = -b / (2.0 * a)
        if xv > lo and xv < hi:
            s = wp.max(s, wp.abs((a * xv + b) * xv + c))
    return s


@wp.func
def bulge_sup(model: int, iso: float, par_j: wp.vec4, coef: wp.vec4):
    """(sup d_ij, sup |d d_ij / d r_j|) of a bulge (docs/math.md 4.2 to 4.4, 6.2), from the
    coefficients deformation_term reads; the single layers' through sup |f_j'| outside j."""
    if model == DUAL_LAYER:
        w = coef[3]
        a0 = coef[2] * w * w * w * 0.25  # C = 4 a0 / w^3
        k = par_j[0]
        first = quadratic_sup(3.0 * coef[0], 2.0 * coef[1], k, 0.0, 0.5 * w)  # ((A s + B) s + k) s
        return a0 + 2.0 * k * w / 27.0, wp.max(first, 3.0 * a0 / w)  # C (s - w)^2 (4 s - w): 3 a0 / w at 3w/4
    h = coef[0]
    big_l = iso - coef[1]
    low = 1.5 * h * coef[2]  # h smoothstep(t), t = (f - c) / (m' - c)
    high = float(0.0)
    if coef[3] > 0.0:  # (L' - 3h) u^2 + (2h - L') u^3 in u = (f - m') / L'
        high = quadratic_sup(3.0 * (2.0 * h - big_l), 2.0 * (big_l - 3.0 * h), 0.0, 0.0, 1.0) * coef[3]
    return h + 4.0 * big_l / 27.0, wp.max(low, high) * field_slope_sup(model, par_j)


@wp.kernel
def exact_entries_kernel(sd: SceneData, entry: wp.array(dtype=wp.vec4), entry_taper: wp.array(dtype=wp.vec2)):
    """Per neighbour entry (docs/math.md 6.5): its bulge's sup and sup |grad| (through the neighbour's
    lambda; both as computed, a reader grows them by EXACT_GROW), the normalised distance from the
    neighbour's skeleton beyond which the bulge is 0 (dual: r0_j + w; single layers: where f_j falls
    below c; grown), and the neighbour's taper. exact_bounds_kernel sums these."""
    e = wp.tid()
    par_j = sd.nbr_opar[e]
    coef = sd.nbr_coef[e]
    tj = taper_of(sd, sd.nbr_seg[e])
    sup, slope = bulge_sup(sd.model, sd.iso, par_j, coef)
    zone = par_j[0] / (sd.c + 1.0)
    if sd.model == DUAL_LAYER:
        zone = par_j[1] + coef[3]
    entry[e] = wp.vec4(sup, slope * (1.0 + par_j[2] * tj[1]) / tj[0], zone * EXACT_GROW, 0.0)
    entry_taper[e] = tj


@wp.kernel
def exact_bounds_kernel(sd: SceneData, lip: wp.array(dtype=wp.vec4), taper: wp.array(dtype=wp.vec2)):
    """Per object i (docs/math.md 6.5): 1 / L_i, L_i >= |grad g_i| wherever no undeformed blob is; S_i
    >= |grad P_i| and B_i >= P_i for the sum P_i of its bulges; lambda_i >= |grad r_i|; and its taper
    (w_min, c), which bounds how fast its normalised distance changes. It sums its entries'
    exact_entries_kernel values, which must be there first."""
    i = wp.tid()
    par = sd.obj_par[i]
    ti = taper_of(sd, sd.obj_seg[i])
    lam_i = (1.0 + par[2] * ti[1]) / ti[0]  # |grad r^| within the support: (1 + R c) / w_min
    bulges = float(0.0)
    slopes = float(0.0)
    nb = sd.obj_nbr[i]
    for e in range(nb[0], nb[0] + nb[1]):
        ex = sd.nbr_exact[e]
        bulges += ex[0]
        slopes += ex[1]
    # |grad g_i| <= |f_i'| |grad r_i| (1 + e' sum P) + e sum |P'| |grad r_j|, e <= 1, e' <= 1.5 / f_e
    big_l = field_slope_sup(sd.model, par) * lam_i * (1.0 + 1.5 / (ENVELOPE * sd.iso) * bulges) + slopes
    grow = EXACT_GROW
    lip[i] = wp.vec4(1.0 / (big_l * grow), slopes * grow, bulges * grow, lam_i * grow)
    taper[i] = ti


# --- marching ---------------------------------------------------------------------------------

@wp.func
def bound_distance(taper: wp.vec2, r: float, bound: float):
    """A lower bound of the distance from a point at normalised distance r >= bound to the bound's
    tube: r - bound times w_min, or with a taper (w_min / c) ln((1 + r c) / (1 + bound c)), from
    |grad r^| <= (1 + r^ c) / w_min."""
    c = taper[1]
    if c > 0.0:
        return taper[0] / c * wp.log((1.0 + r * c) / (1.0 + bound * c))
    return (r - bound) * taper[0]


@wp.func
def reach_field(sd: SceneData, par_i: wp.vec4, nb: wp.vec2i, p: wp.vec3, r2: wp.vec3):
    """g_i at p (deformed_fields' value, to the bit) and how its bulges can grow around p: the sum S of
    sup |grad P_ij| over the neighbours whose bulge zone holds p, and for the others the sum B of
    their sups and the least distance D from p to their zones (docs/math.md 6.5)."""
    g, grows = base_field(sd.model, 1, r2[0], par_i)
    s_in = float(0.0)
    b_out = float(0.0)
    d_out = float(T_NEVER)
    if grows:
        env = bulge_envelope(sd.iso, g)
        for e in range(nb[0], nb[0] + nb[1]):
            rng = sd.nbr_seg[e]
            rj2 = segments_dist2(sd, rng[0], rng[1], p, p, p, 1)
            g = add_term(sd, grows, g, env, rj2[0], sd.nbr_opar[e], sd.nbr_coef[e])
            ex = sd.nbr_exact[e]
            rj = wp.sqrt(rj2[0])
            if rj < ex[2]:
                s_in += ex[1] * EXACT_GROW
            else:
                b_out += ex[0] * EXACT_GROW
                d_out = wp.min(d_out, bound_distance(sd.nbr_taper[e], rj, ex[2]))
    return g, s_in, b_out, d_out


@wp.func
def local_bound(sd: SceneData, model: int, par: wp.vec4, lip: wp.vec4, r: float, bulges: float,
                reach: wp.vec3, s: float):
    """An upper bound of g_i over the ball of radius s around a point at normalised distance r whose
    bulges sum to `bulges` (docs/math.md 6.5): f_i(r - lambda s) + e(f_i(...)) min(B_i, P_i + S s + B'),
    B' the bulges whose zones the ball may reach (reach: reach_field's S, B, D), or iso where the
    ball may reach i's undeformed blob."""
    rs = r - lip[3] * s
    if rs <= par[3]:
        return sd.iso
    fs = field(model, rs, par)
    grown = bulges + reach[0] * s
    if s >= reach[2]:
        grown += reach[1]
    return fs + bulge_envelope(sd.iso, fs) * wp.min(lip[2], grown)


@wp.func
def local_safe(sd: SceneData, model: int, par: wp.vec4, lip: wp.vec4, r2: float, g: float, v: float,
               reach: wp.vec3):
    """A distance from a point outside every blob (G < 0) within which g_i stays below iso, for an
    object whose bound reaches it (docs/math.md 6.5): the longest s found by bisection between the
    Lipschitz step -v / L_i and (r_i - rho_i) / lambda_i with local_bound(s) < iso, where P_i =
    (g_i - f_i) / e(f_i) are the bulges here."""
    lo = -v * lip[0]
    r = wp.sqrt(r2)
    hi = (r - par[3]) / lip[3]
    if hi <= lo:
        return lo
    f = field_sq(model, r2, par)
    env = bulge_envelope(sd.iso, f)
    bulges = lip[2]
    if env > 0.0:
        bulges = wp.min(bulges, wp.max(g - f, 0.0) / env)
    for _ in range(LOCAL_SAFE_STEPS):
        mid = 0.5 * (lo + hi)
        if local_bound(sd, model, par, lip, r, bulges, reach, mid) < sd.iso:
            lo = mid
        else:
            hi = mid
    return lo


@wp.func
def eval_safe(sd: SceneData, cell: int, p: wp.vec3, skip: int, hide: int):
    """(G, owner, safe) at p, over the runs listed in `cell` (eval_cell's, less those whose bit is set
    in `skip` and those whose objects share a bit with `hide`): safe is a distance from p within which
    no such object's value can reach 0 where G < 0: local_safe for an object whose bound reaches p,
    the distance to its bound for one whose bound does not."""
    best = float(NO_HIT)
    owner = int(-1)
    safe = float(T_NEVER)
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
        b = sd.obj_bound[i]
        r2 = segments_dist2(sd, item[1], item[2], p, p, p, 1)
        if r2[0] < b * b:
            par_i = sd.obj_par[i]
            g, s_in, b_out, d_out = reach_field(sd, par_i, sd.obj_nbr[i], p, r2)
            v = scene_value(g, sd.iso, r2[0], par_i[3])
            best, owner = keep_best(1, v, i, best, owner)
            if v < 0.0:
                reach = wp.vec3(s_in, b_out, d_out)
                safe = wp.min(safe, local_safe(sd, sd.model, par_i, sd.obj_lip[i], r2[0], g, v, reach))
            else:  # on the surface (v = 0: G is not yet inside): the shortest step
                safe = 0.0
        else:
            safe = wp.min(safe, bound_distance(sd.obj_taper[i], wp.sqrt(r2[0]), b))
    return best, owner, safe


def _exact_function(any_hit: bool):
    """trace_exact's function, or with any_hit (shadow rays) one that stops at the first point
    found inside a blob."""

    def trace_exact(sd: SceneData, o: wp.vec3, d: wp.vec3, t_start: float, t_end: float):
        """First hit (t, owner) of the ray on [t_start, t_end] (owner -1 for none) by exact marching
        (docs/math.md 6.5). `reach` is how far the ray is proven free of surfaces: each point
        outside every blob proves the distance no listed object can reach the surface in
        (eval_safe), at least sd.min_step, within its grid cell. From a point that proves less than
        a lattice step dt, a probe one step ahead (in the same cell): inside, the surface is
        bracketed between reach and the probe; outside, what the probe proves around itself joins
        reach if it touches it, else the ray walks on from reach until it does. Bisection ends the
        bracket at tol. Only a stretch of blob shorter than min_step along the ray can be passed."""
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
        reach = t  # no surface on [t_in, reach] but stretches shorter than min_step
        cert = t  # ... and none at all on [prev, cert]: a bracket's outside end
        prev = t  # the last point evaluated outside
        probing = int(0)  # 1: t is a probe a step ahead of reach
        ahead_lo = float(T_NEVER)  # a stretch a probe proved free, not yet joined to reach
        ahead_hi = float(-T_NEVER)
        last_cell = int(-1)
        skip = int(0)  # the runs of last_cell that miss the rest of the ray in it (cell_runs)
        while live != 0:
            if bisecting != 0:
                if bisection_done(lo, hi, sd.tol):
                    hit_t = 0.5 * (lo + hi)
                    live = 0
                    continue
                mid = 0.5 * (lo + hi)  # and with bisect_split the midpoints of both halves: two steps
                pm = o + d * mid
                bcell = cell_id(sd, cell_coords(sd, pm))
                t1, t2, n = bisect_points(sd, o, d, bcell, lo, mid, hi)
                gm, om = eval_cell(sd, bcell, pm, o + d * t1, o + d * t2, n, 0, hide)
                lo, hi, hit_owner = bisect_step(lo, hi, hit_owner, mid, t1, t2, n, gm, om)
                continue
            if t > tz:
                live = 0  # no hit
                continue
            p = o + d * t
            c = cell_coords(sd, p)
            cell = cell_id(sd, c)
            exit_t = wp.max(cell_exit(sd, cell, c, o, d, t, grid_in, grid_out), t + sd.min_step)
            if sd.cell_start[cell] == sd.cell_start[cell + 1]:  # empty: on to the cell's exit
                last_cell = cell
                prev = t
                reach = exit_t
                cert = exit_t
                t = exit_t
                continue
            if cell != last_cell:  # a new cell: straight to where the ray first enters a bound there
                last_cell = cell
                entry, skip = cell_runs(sd, cell, p, d, exit_t - t)
                if cell == sd.far_cell:
                    skip = 0  # (the far list is not one convex cell)
                if entry > 0.0:
                    prev = t
                    reach = wp.min(t + entry, exit_t)
                    cert = reach
                    t = reach
                    continue
            g, owner, safe = eval_safe(sd, cell, p, skip, hide)
            if g > 0.0:
                hit_owner = owner
                if t == t_in or wp.static(any_hit):  # the ray starts inside (or any hit will do)
                    hit_t = t
                    live = 0
                    continue
                bisecting = 1
                lo = wp.where(probing != 0, cert, prev)
                hi = t
                continue
            if g == NO_HIT:  # outside every bound here: on to where the ray enters one
                entry, _missing = cell_runs(sd, cell, p, d, exit_t - t)
                safe = wp.max(safe, entry)
            if probing != 0:
                probing = 0
                if t - safe <= reach:  # what the probe proves joins reach: probe on beyond it
                    prev = t
                    cert = wp.min(t + safe, exit_t)
                    reach = wp.min(t + wp.max(safe, sd.min_step), exit_t)
                    if reach + sd.dt < wp.min(exit_t, tz):
                        probing = 1
                        t = reach + sd.dt
                        continue
                else:  # walk on from reach towards what it proves
                    ahead_lo = t - safe
                    ahead_hi = wp.min(t + safe, exit_t)
                t = reach
                continue
            prev = t
            cert = wp.min(t + safe, exit_t)
            reach = wp.min(t + wp.max(safe, sd.min_step), exit_t)
            if reach >= ahead_lo:
                reach = wp.max(reach, ahead_hi)
                ahead_lo = float(T_NEVER)
                ahead_hi = float(-T_NEVER)
            if reach + sd.dt < wp.min(exit_t, tz) and ahead_lo == T_NEVER:  # probe a step beyond reach
                probing = 1
                t = reach + sd.dt
            else:
                t = reach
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
