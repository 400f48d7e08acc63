"""docs/math.md sections 1 to 5 in numpy, float64: fields, collision, compression and deformation.

This is the readable reference of the mathematics. The per-frame preparation uses its
collision code; the Warp kernels (`kernels/`) implement the same formulas in float32
and the tests hold the two together.
"""

from __future__ import annotations

import numpy as np

X_MIN = 1e-6  # single layer: x = r / k clamped away from 0 (the field is infinite there)
SEAM = 1e-30  # G, at least, inside an undeformed blob (docs/math.md section 5)
ENVELOPE = 0.5  # the bulges fade out where f_i falls below this fraction of iso (docs/math.md 4.7)


# --- 2.1 dual layer -------------------------------------------------------------------------

def dual_layer_field(r, k, r0, big_r):
    r = np.asarray(r, np.float64)
    a = -k * (r0 - big_r) - 2.0
    b = k * r0 * (r0 - big_r) - big_r + 3.0 * r0
    rigid = k * (r0 - r) + 1.0
    deform = (r - big_r) ** 2 * (a * r + b) / (r0 - big_r) ** 3
    return np.where(r <= r0, rigid, np.where(r <= big_r, deform, 0.0))


def dual_layer_inverse(y, k, r0, big_r, iterations=80):
    """r with f(r) = y on the deformable layer (y <= 1); the support radius for y <= 0."""
    y = np.asarray(y, np.float64)
    lo = np.full(np.broadcast(y, r0).shape, 1.0) * r0
    hi = np.full_like(lo, 1.0) * big_r
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        inside = dual_layer_field(mid, k, r0, big_r) > y
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    return np.where(y <= 0.0, big_r, np.where(y >= 1.0, r0, hi))


# --- 2.2 single layer -----------------------------------------------------------------------

def single_layer_field(r, k):
    x = np.maximum(np.asarray(r, np.float64) / k, X_MIN)
    return np.where(x <= 1.0, 1.0 / x - 1.0, 0.0)


def single_layer_inverse(y, k):
    y = np.asarray(y, np.float64)
    return np.where(y <= 0.0, k, k / (np.maximum(y, 0.0) + 1.0))


# --- 4.2 / 4.3 / 4.4 propagation terms ------------------------------------------------------

def dual_propagation(s, k, a0, w):
    """Gascuel's bulge at signed distance s = r_j - r0_j > 0 outside j (docs/math.md 4.2)."""
    s = np.asarray(s, np.float64)
    first = 4.0 * (w * k - 4.0 * a0) / w**3 * s**3 + 4.0 * (3.0 * a0 - w * k) / w**2 * s**2 + k * s
    second = 4.0 * a0 * (s - w) ** 2 * (4.0 * s - w) / w**3
    return np.where(s <= 0.0, 0.0, np.where(s <= 0.5 * w, first, np.where(s <= w, second, 0.0)))


def single_propagation(fj, c, m, h, iso):
    """Angelidis et al.'s term as a function of f_j <= iso (docs/math.md 4.3 and its errata, section 7)."""
    fj = np.asarray(fj, np.float64)
    big_l = iso - m
    t = (fj - c) / (m - c)
    u = (fj - m) / np.where(big_l > 0.0, big_l, 1.0)  # L' = 0 (no overlap): that branch is empty
    low = h * t * t * (3.0 - 2.0 * t)
    high = h + (big_l - 3.0 * h) * u * u + (2.0 * h - big_l) * u**3
    return np.where(fj < c, 0.0, np.where(fj <= m, low, high))


def envelope(fi, iso):
    """The factor e(f_i) on i's bulges (docs/math.md 4.7): 1 where f_i >= ENVELOPE iso, falling
    C1-smoothly (a smoothstep in f_i) to 0 at f_i = 0, the edge of i's support."""
    t = np.clip(np.asarray(fi, np.float64) / (ENVELOPE * iso), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def sigma(delta_i, rho_i, kappa):
    return np.clip(np.asarray(delta_i, np.float64) / (kappa * rho_i), 0.0, 1.0)


def scaled_parameters(sig, m, h, iso):
    """h' and m' of the scaled single layer (docs/math.md 4.4)."""
    return sig * h, iso - sig * (iso - m)


def propagation_sup(model, par_a, par_b, k_j, iso, m):
    """sup d_ij of the propagation term (docs/math.md 6): dual a0 + 2 k_j w / 27, single h' + 4 L' / 27."""
    if model == "dual_layer":
        return par_a + 2.0 * k_j * par_b / 27.0
    return par_a + 4.0 * (iso - par_b) / 27.0


# --- 3. closest points ----------------------------------------------------------------------

def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def closest_points_segments(p1, q1, p2, q2, eps=1e-18):
    """Closest points of segments p1q1 and p2q2 (broadcasting over leading axes).

    Robust for parallel, crossing and zero-length segments (Ericson, Real-Time Collision
    Detection 5.1.9). Returns (c1, c2, s, t).
    """
    p1, q1, p2, q2 = (np.asarray(v, np.float64) for v in (p1, q1, p2, q2))
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    a_ok, e_ok = a > eps, e > eps
    denom = a * e - b * b
    safe_a, safe_e = np.where(a_ok, a, 1.0), np.where(e_ok, e, 1.0)
    # general case
    s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0, 1), 0.0)
    t = (b * s + f) / safe_e
    s = np.where(t < 0.0, np.clip(-c / safe_a, 0, 1), np.where(t > 1.0, np.clip((b - c) / safe_a, 0, 1), s))
    t = np.clip(t, 0.0, 1.0)
    # degenerate cases
    s = np.where(~e_ok, np.clip(-c / safe_a, 0, 1), s)
    t = np.where(~e_ok, 0.0, t)
    s = np.where(~a_ok, 0.0, s)
    t = np.where(~a_ok, np.where(e_ok, np.clip(f / safe_e, 0, 1), 0.0), t)
    c1 = p1 + d1 * s[..., None]
    c2 = p2 + d2 * t[..., None]
    return c1, c2, s, t


def point_segment_distance(p, a, b):
    p, a, b = (np.asarray(v, np.float64) for v in (p, a, b))
    ab = b - a
    den = _dot(ab, ab)
    t = np.clip(_dot(p - a, ab) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    return np.linalg.norm(p - (a + ab * t[..., None]), axis=-1)


def skeleton_segments(points, cyclic=False):
    """(n_seg, 3) starts and ends of a skeleton; a point skeleton is one zero-length segment."""
    pts = np.asarray(points, np.float64)
    if len(pts) == 1:
        return pts.copy(), pts.copy()
    a, b = pts[:-1], pts[1:]
    if cyclic and len(pts) > 2:
        a, b = np.vstack([a, pts[-1:]]), np.vstack([b, pts[:1]])
    return a, b


def skeleton_distance(p, seg_a, seg_b):
    """Distance from points p (n, 3) to the skeleton given by its segments."""
    p = np.asarray(p, np.float64)
    d = point_segment_distance(p[:, None, :], seg_a[None], seg_b[None])
    return d.min(axis=1)


def closest_points_skeletons(seg_a_i, seg_b_i, seg_a_j, seg_b_j):
    """C_i, C_j and D for two skeletons: the minimum over all segment pairs."""
    c1, c2, _, _ = closest_points_segments(seg_a_i[:, None], seg_b_i[:, None], seg_a_j[None], seg_b_j[None])
    d = np.linalg.norm(c2 - c1, axis=-1)
    ii, jj = np.unravel_index(np.argmin(d), d.shape)
    return c1[ii, jj], c2[ii, jj], float(d[ii, jj])


def tapered_overlap(a1, b1, w1, a2, b2, w2, rho1, rho2, iterations=60):
    """The largest overlap of two tapered segments' undeformed tubes (docs/math.md 3): the max over
    t, u in [0, 1] of rho1 w1(t) + rho2 w2(u) - |P1(t) - P2(u)|, w linear from w[..., 0] to
    w[..., 1]. It is concave in (t, u): for each t the best u has a closed form (the tube's
    slope against the distance's), and a golden-section search over t finds the rest. Returns
    (overlap, w1(t), w2(u)) at the maximum; with constant widths the overlap is
    rho1 w1 + rho2 w2 - D, D the segments' distance. Broadcasts over leading axes."""
    a1, b1, a2, b2 = (np.asarray(v, np.float64) for v in (a1, b1, a2, b2))
    w1, w2 = np.asarray(w1, np.float64), np.asarray(w2, np.float64)
    U, V = b1 - a1, b2 - a2
    L = np.sqrt(_dot(V, V))
    vhat = V / np.where(L > 0, L, 1.0)[..., None]
    slope2 = rho2 * (w2[..., 1] - w2[..., 0])  # d(rho2 w2)/du
    beta = np.where(L > 0, slope2 / np.where(L > 0, L, 1.0), 0.0)

    def best(t):
        c = a1 + U * t[..., None] - a2  # P1(t) - a2
        along = _dot(c, vhat)
        perp = np.sqrt(np.maximum(_dot(c, c) - along * along, 0.0))
        # the stationary point: the tube's rise along u matches the distance's
        x = np.where(np.abs(beta) < 1.0, -beta * perp / np.sqrt(np.maximum(1.0 - beta * beta, 1e-300)), 0.0)
        u = np.where(np.abs(beta) < 1.0, (along - x) / np.where(L > 0, L, 1.0), np.where(beta > 0, 1.0, 0.0))
        u = np.where(L > 0, np.clip(u, 0.0, 1.0), 0.0)
        d = np.sqrt(_dot(c - V * u[..., None], c - V * u[..., None]))
        ww1 = w1[..., 0] + (w1[..., 1] - w1[..., 0]) * t
        ww2 = w2[..., 0] + (w2[..., 1] - w2[..., 0]) * u
        return rho1 * ww1 + rho2 * ww2 - d, ww1, ww2

    g = 0.5 * (np.sqrt(5.0) - 1.0)
    lo, hi = np.zeros(np.shape(L)), np.ones(np.shape(L))
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = best(x1)[0], best(x2)[0]
    for _ in range(iterations):
        left = f1 >= f2  # the maximum is in [lo, x2]
        hi, lo = np.where(left, x2, hi), np.where(left, lo, x1)
        x2n, x1n = np.where(left, x1, lo + g * (hi - lo)), np.where(left, hi - g * (hi - lo), x2)
        f2n = np.where(left, f1, np.nan)
        f1n = np.where(left, np.nan, f2)
        x1, x2 = x1n, x2n
        e1, e2 = best(x1)[0], best(x2)[0]
        f1, f2 = np.where(np.isnan(f1n), e1, f1n), np.where(np.isnan(f2n), e2, f2n)
    # the ends, where the maximum of a concave function may lie
    cands = [best(lo), best(hi), best(0.5 * (lo + hi)), best(np.zeros_like(lo)), best(np.ones_like(lo))]
    e = np.stack([c[0] for c in cands])
    k = np.argmax(e, axis=0)
    pick = lambda n: np.take_along_axis(np.stack([c[n] for c in cands]), k[None], 0)[0]  # noqa: E731
    return pick(0), pick(1), pick(2)


def compressions(model, e, rho_i, rho_j, k_i, k_j):
    """delta_i, delta_j for overlap e > 0 (docs/math.md 3.3), each clamped to [0, rho]."""
    if model == "dual_layer":
        di, dj = e * k_j / (k_i + k_j), e * k_i / (k_i + k_j)
    else:
        di, dj = rho_i * e / (rho_i + rho_j), rho_j * e / (rho_i + rho_j)
    return np.clip(di, 0.0, rho_i), np.clip(dj, 0.0, rho_j)


# --- 4 and 5: brute-force deformed scene (every object, every pair) -------------------------

class ReferenceScene:
    """Brute-force float64 evaluation of docs/math.md sections 3-5 for a scene (tests)."""

    def __init__(self, scene):
        from .parameters import PARAM_COLUMNS
        from .scene import valid_scene

        scene = valid_scene(scene)
        self.scene = scene
        self.model = scene.model
        self.dfm = scene.deformation
        self.params = [dict(zip(PARAM_COLUMNS, row)) for row in scene.params.tolist()]
        for p in self.params:
            p["R"] = p["support"]
        n = scene.num_objects
        self.segs = [skeleton_segments(pts, bool(cyc)) for pts, cyc in zip(scene.object_points(), scene.cyclic)]
        self.delta = np.zeros((n, n))  # delta[i, j]: compression of i by j (0 if no collision)
        self.collides = np.zeros((n, n), bool)
        for i in range(n):
            for j in range(i + 1, n):
                pi, pj = self.params[i], self.params[j]
                _, _, dist = closest_points_skeletons(*self.segs[i], *self.segs[j])
                e = pi["rho"] + pj["rho"] - dist
                if e > 0:
                    di, dj = compressions(self.model, e, pi["rho"], pj["rho"], pi["k"], pj["k"])
                    self.delta[i, j], self.delta[j, i] = di, dj
                    self.collides[i, j] = self.collides[j, i] = True

    def field(self, i, r):
        p = self.params[i]
        if self.model == "dual_layer":
            return dual_layer_field(r, p["k"], p["r0"], p["R"])
        return single_layer_field(r, p["k"])

    def term(self, i, j, fj, rj, fi):
        """d_ij at points where f_j = fj (r_j = rj) and f_i = fi (the bulge's envelope)."""
        iso = self.scene.iso
        inter = iso - fj
        pi, pj = self.params[i], self.params[j]
        if self.model == "dual_layer":
            w = self.dfm.w if self.dfm.w is not None else self.dfm.w_ratio * pi["r0"]
            a0 = self.dfm.a * pi["k"] * self.delta[i, j]
            prop = dual_propagation(rj - pj["r0"], pj["k"], a0, w)
        else:
            h, m = self.dfm.h, self.dfm.m
            if self.model == "single_layer_scaled":
                h, m = scaled_parameters(sigma(self.delta[i, j], pi["rho"], self.dfm.kappa), m, h, self.dfm.iso)
            prop = single_propagation(fj, self.dfm.c, m, h, self.dfm.iso)
        return np.where(fj > iso, inter, envelope(fi, iso) * prop)

    def iso(self):
        return self.scene.iso

    def g(self, i, points):
        """Deformed field g_i at points (n, 3)."""
        r = [skeleton_distance(points, *s) for s in self.segs]
        fi = self.field(i, r[i])
        total = fi.copy()
        for j in np.nonzero(self.collides[i])[0]:
            total += self.term(i, j, self.field(j, r[j]), r[j], fi)
        return np.where(fi > 0.0, total, 0.0)

    def blob_of(self, points):
        """The blob each point belongs to, -1 outside every blob: the owner where G > 0 (docs/math.md
        5.1: blob i is the part of the union where its value is the largest). No point belongs to
        two blobs, and the blobs together are the union."""
        g, owner = self.evaluate(points)
        return np.where(g > 0, owner, -1)

    def evaluate(self, points):
        """G(p) = max_i (g_i - iso) and the owning object index (-1 where no object)."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        n = self.scene.num_objects
        if n == 0:
            return np.full(len(points), -self.iso()), np.full(len(points), -1)
        values = []
        for i in range(n):  # g_i - iso, at least SEAM inside i's undeformed blob (docs/math.md section 5)
            v = self.g(i, points) - self.iso()
            inside = skeleton_distance(points, *self.segs[i]) < self.params[i]["rho"]
            values.append(np.where(inside, np.maximum(v, SEAM), v))
        gs = np.stack(values)
        owner = np.argmax(gs, axis=0)
        return gs[owner, np.arange(len(points))], owner
