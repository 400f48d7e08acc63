"""Distances to skeletons, the fields, the deformation terms and the deformed fields g_i with
their analytic gradient (docs/math.md sections 1, 2 and 4), in float32."""

import warp as wp

from .data import DUAL_LAYER, ENVELOPE, F_MAX, FAR_DIST2, MODULE_OPTIONS, X_MIN, SceneData

wp.set_module_options(MODULE_OPTIONS)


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


@wp.func
def segment_ndist2(p: wp.vec3, a: wp.vec3, d: wp.vec4, w: wp.vec2):
    """The squared distance from p to the segment over the square of the segment's width factor
    at p's nearest point (a tapered line's normalised distance, docs/math.md 1.1)."""
    ab = seg_dir(d)
    t = wp.clamp(wp.dot(p - a, ab) * d[3], 0.0, 1.0)
    q = p - (a + ab * t)
    ww = w[0] + w[1] * t
    return wp.dot(q, q) / (ww * ww)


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
    (FAR_DIST2 for the others): each segment is loaded once for all of them."""
    d0 = float(FAR_DIST2)
    d1 = float(FAR_DIST2)
    d2 = float(FAR_DIST2)
    if sd.tapered != 0:  # normalised by the widths (tapered lines)
        for s in range(first, first + count):
            a = sd.seg_a[s]
            sdir = sd.seg_d[s]
            w = sd.seg_w[s]
            d0 = wp.min(d0, segment_ndist2(p0, a, sdir, w))
            if n > 1:
                d1 = wp.min(d1, segment_ndist2(p1, a, sdir, w))
                if n > 2:
                    d2 = wp.min(d2, segment_ndist2(p2, a, sdir, w))
        return wp.vec3(d0, d1, d2)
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
def skeleton_nearest(sd: SceneData, rng: wp.vec2i, p: wp.vec3):
    """Distance to the skeleton of segments rng (first, count) and its gradient: the unit vector
    from its nearest point to p. Tapered lines: the normalised distance d / w(t) and its
    gradient, (p - q) / (d w) - d w' (b - a) / (|b - a|^2 w^2) where the nearest point q is
    inside its segment (docs/math.md 1.1)."""
    if sd.tapered != 0:
        best_n = float(FAR_DIST2)
        grad = wp.vec3(0.0, 0.0, 0.0)
        for s in range(rng[0], rng[0] + rng[1]):
            a = sd.seg_a[s]
            sdir = sd.seg_d[s]
            w = sd.seg_w[s]
            ab = seg_dir(sdir)
            raw = wp.dot(p - a, ab) * sdir[3]
            t = wp.clamp(raw, 0.0, 1.0)
            q = p - (a + ab * t)
            ww = w[0] + w[1] * t
            d = wp.length(q)
            rn = d / ww
            if rn < best_n:
                best_n = rn
                g = wp.vec3(0.0, 0.0, 0.0)
                if d > 0.0:
                    g = q / (d * ww)
                if raw > 0.0 and raw < 1.0:
                    g = g - ab * (sdir[3] * d * w[1] / (ww * ww))
                grad = g
        return best_n, grad
    best = float(FAR_DIST2)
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


# --- fields (docs/math.md section 2) -------------------------------------------------------

@wp.func
def dual_coefficients(par: wp.vec4):
    """q = r0 - R, A and B of the dual layer's deformable layer (docs/math.md 2.1)."""
    k = par[0]
    r0 = par[1]
    big_r = par[2]
    q = r0 - big_r
    return q, -k * q - 2.0, k * r0 * q - big_r + 3.0 * r0


@wp.func
def field(model: int, r: float, par: wp.vec4):
    k = par[0]
    if model == DUAL_LAYER:
        r0 = par[1]
        big_r = par[2]
        if r <= r0:
            return k * (r0 - r) + 1.0
        if r <= big_r:
            q, a, b = dual_coefficients(par)
            return (r - big_r) * (r - big_r) * (a * r + b) / (q * q * q)
        return 0.0
    x = wp.max(r / k, X_MIN)
    if x <= 1.0:
        return 1.0 / x - 1.0
    return 0.0


@wp.func
def field_sq(model: int, r2: float, par: wp.vec4):
    """f at squared distance r2: the single layer's k / r - 1 (r < k, at most F_MAX - 1) as k
    rsqrt(r2), without r; the dual layer through field."""
    if model == DUAL_LAYER:
        return field(model, wp.sqrt(r2), par)
    k = par[0]
    if r2 >= k * k:
        return 0.0
    return wp.min(k * rsqrt(r2), F_MAX) - 1.0


@wp.func
def field_slope(model: int, r: float, par: wp.vec4):
    """df/dr."""
    k = par[0]
    if model == DUAL_LAYER:
        r0 = par[1]
        big_r = par[2]
        if r <= r0:
            return -k
        if r <= big_r:
            q, a, b = dual_coefficients(par)
            return (2.0 * (r - big_r) * (a * r + b) + a * (r - big_r) * (r - big_r)) / (q * q * q)
        return 0.0
    x = r / k
    if x > X_MIN and x <= 1.0:
        return -k / (r * r)
    return 0.0


# --- deformation terms (docs/math.md section 4) ---------------------------------------------

@wp.func
def bulge_envelope(iso: float, fi: float):
    """e(f_i), the factor on i's bulges (docs/math.md 4.7): exactly 1 where f_i >= ENVELOPE iso,
    a smoothstep in f_i down to 0 at the edge of i's support."""
    t = fi / (ENVELOPE * iso)
    if t >= 1.0:
        return 1.0
    t = wp.max(t, 0.0)
    return t * t * (3.0 - 2.0 * t)


@wp.func
def bulge_envelope_slope(iso: float, fi: float):
    """de/df_i."""
    t = fi / (ENVELOPE * iso)
    if t >= 1.0 or t <= 0.0:
        return 0.0
    return 6.0 * t * (1.0 - t) / (ENVELOPE * iso)


@wp.func
def deformation_term(model: int, iso: float, c: float, fj: float, rj: float, par_j: wp.vec4, coef: wp.vec4,
                     env: float):
    """d_ij at a point where j's field is fj (distance rj, used by the dual layer only), its bulge
    times env, the envelope e(f_i) of bulge_envelope; coef are
    the pair's terms as prepare.term_coefficients writes them: dual A, B, C, w; single layers
    h', m', 1 / (m' - c), 1 / L' (0 when L' = 0). The single layers' branches are selects, so that
    a warp's lanes in different zones do not take turns."""
    if model == DUAL_LAYER:
        if fj > iso:
            return iso - fj  # 4.1 interpenetration zone
        s = rj - par_j[1]  # 4.2 Gascuel
        w = coef[3]
        if s <= 0.0 or s > w:
            return 0.0
        if s <= 0.5 * w:
            return ((coef[0] * s + coef[1]) * s + par_j[0]) * s * env
        sw = s - w
        return coef[2] * sw * sw * (4.0 * s - w) * env
    h = coef[0]  # 4.3 / 4.4 (h', m' already scaled)
    m = coef[1]
    t = (fj - c) * coef[2]
    low = h * t * t * (3.0 - 2.0 * t)
    big_l = iso - m
    u = (fj - m) * coef[3]
    high = h + (big_l - 3.0 * h) * u * u + (2.0 * h - big_l) * u * u * u
    d = wp.where(fj <= m, low, high)
    d = wp.where(fj < c, 0.0, d * env)
    return wp.where(fj > iso, iso - fj, d)  # 4.1 interpenetration zone


@wp.func
def deformation_slope(model: int, iso: float, c: float, fj: float, rj: float, par_j: wp.vec4, coef: wp.vec4):
    """d(d_ij)/d(r_j), from the pair's coefficients as deformation_term reads them (the chain
    rule through f_j for the single layers)."""
    dfj = field_slope(model, rj, par_j)
    if fj > iso:
        return -dfj  # 4.1 interpenetration zone
    if model == DUAL_LAYER:  # 4.2: d/ds of ((A s + B) s + k) s and of C (s - w)^2 (4 s - w)
        s = rj - par_j[1]
        w = coef[3]
        if s <= 0.0 or s > w:
            return 0.0
        if s <= 0.5 * w:
            return (3.0 * coef[0] * s + 2.0 * coef[1]) * s + par_j[0]
        sw = s - w
        return coef[2] * (2.0 * sw * (4.0 * s - w) + 4.0 * sw * sw)
    h = coef[0]  # 4.3 / 4.4 in f_j: t = (f_j - c) / (m' - c), u = (f_j - m') / L'
    m = coef[1]
    if fj < c:
        return 0.0
    if fj <= m:
        t = (fj - c) * coef[2]
        return h * 6.0 * t * (1.0 - t) * coef[2] * dfj
    big_l = iso - m
    u = (fj - m) * coef[3]
    return (2.0 * (big_l - 3.0 * h) * u + 3.0 * (2.0 * h - big_l) * u * u) * coef[3] * dfj


@wp.func
def deformed_field_gradient(sd: SceneData, i: int, p: wp.vec3):
    """The gradient of g_i at p (docs/math.md section 4), analytically: zero where f_i <= 0, and
    through the envelope, d(e(f_i) P)/dp = e grad P + e'(f_i) P grad f_i for the bulges' sum P. It
    reads the neighbour entries as deformed_fields does (nbr_seg, nbr_opar, nbr_coef)."""
    ri, ui = skeleton_nearest(sd, sd.obj_seg[i], p)
    par_i = sd.obj_par[i]
    fi = field(sd.model, ri, par_i)
    if fi <= 0.0:
        return wp.vec3(0.0, 0.0, 0.0)
    env = bulge_envelope(sd.iso, fi)
    env_slope = bulge_envelope_slope(sd.iso, fi)
    df = field_slope(sd.model, ri, par_i)
    grad = ui * df
    bulge_sum = float(0.0)
    nb = sd.obj_nbr[i]
    for e in range(nb[0], nb[0] + nb[1]):
        par_j = sd.nbr_opar[e]
        coef = sd.nbr_coef[e]
        rj, uj = skeleton_nearest(sd, sd.nbr_seg[e], p)
        fj = field(sd.model, rj, par_j)
        slope = deformation_slope(sd.model, sd.iso, sd.c, fj, rj, par_j, coef)
        if fj <= sd.iso:  # a bulge: times e(f_i)
            slope = slope * env
            if env_slope != 0.0:
                bulge_sum += deformation_term(sd.model, sd.iso, sd.c, fj, rj, par_j, coef, 1.0)
        grad += uj * slope
    return grad + ui * (df * env_slope * bulge_sum)


@wp.func
def base_field(model: int, live: int, r2: float, par: wp.vec4):
    """f_i at squared distance r2 where `live` (else 0), and whether it takes deformation terms."""
    if live != 0:
        f = field_sq(model, r2, par)
        if f > 0.0:
            return f, True
    return float(0.0), False


@wp.func
def term_sq(model: int, iso: float, c: float, rj2: float, par_j: wp.vec4, coef: wp.vec4, env: float):
    """d_ij at squared distance rj2 from j's skeleton, its bulge times env (deformation_term; the
    distance itself is taken only for the dual layer, the single layers need f_j alone)."""
    rj = float(0.0)
    if model == DUAL_LAYER:
        rj = wp.sqrt(rj2)
    return deformation_term(model, iso, c, field_sq(model, rj2, par_j), rj, par_j, coef, env)


@wp.func
def add_term(sd: SceneData, grows: bool, total: float, env: float, rj2: float, par_j: wp.vec4, coef: wp.vec4):
    if grows:
        return total + term_sq(sd.model, sd.iso, sd.c, rj2, par_j, coef, env)
    return total


@wp.func
def deformed_fields(sd: SceneData, par_i: wp.vec4, nb: wp.vec2i, p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, n: int,
                    r2: wp.vec3, near: int):
    """g_i (docs/math.md section 4) at those of p0, p1, p2 whose bit is set in `near`, given i's parameters and
    neighbour entries and the points' squared distances r2 to i's skeleton: f_i plus the terms
    of the colliding objects where f_i > 0 (their bulges times e(f_i)), and 0 where f_i <= 0. The neighbours' data and
    segments are loaded once for all the points."""
    t0, g0 = base_field(sd.model, near & 1, r2[0], par_i)
    t1, g1 = base_field(sd.model, near & 2, r2[1], par_i)
    t2, g2 = base_field(sd.model, near & 4, r2[2], par_i)
    if g0 or g1 or g2:
        e0 = bulge_envelope(sd.iso, t0)  # each point's f_i, before the terms
        e1 = bulge_envelope(sd.iso, t1)
        e2 = bulge_envelope(sd.iso, t2)
        for e in range(nb[0], nb[0] + nb[1]):
            rng = sd.nbr_seg[e]
            par_j = sd.nbr_opar[e]
            coef = sd.nbr_coef[e]
            rj2 = segments_dist2(sd, rng[0], rng[1], p0, p1, p2, n)
            t0 = add_term(sd, g0, t0, e0, rj2[0], par_j, coef)
            t1 = add_term(sd, g1, t1, e1, rj2[1], par_j, coef)
            t2 = add_term(sd, g2, t2, e2, rj2[2], par_j, coef)
    return wp.vec3(t0, t1, t2)


@wp.func
def object_dist2(sd: SceneData, i: int, p: wp.vec3):
    rng = sd.obj_seg[i]
    return segments_dist2(sd, rng[0], rng[1], p, p, p, 1)



@wp.func
def owner_field(sd: SceneData, i: int, p: wp.vec3):
    """g_i(p), anywhere."""
    return deformed_fields(sd, sd.obj_par[i], sd.obj_nbr[i], p, p, p, 1, object_dist2(sd, i, p), 1)[0]
