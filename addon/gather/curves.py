"""Curves as Blender evaluates them: each spline's centre line as a polyline at the curve's
resolution (Bezier, NURBS and poly), and the radius along it (Bevel Depth, point radii with the
spline's interpolation, the taper object)."""

from __future__ import annotations

import math

import numpy as np

from ...backend.blobs import MAX_WIDTH, MIN_WIDTH


def _position_weights(t: np.ndarray, kind: str) -> np.ndarray:
    """(len(t), 4) Blender's key_curve_position_weights: how the radius between control points
    1 and 2 of four takes theirs, for the spline's radius interpolation."""
    t2, t3 = t * t, t * t * t
    if kind == "CARDINAL":
        fc = 0.71
        return np.stack([-fc * t3 + 2 * fc * t2 - fc * t, (2 - fc) * t3 + (fc - 3) * t2 + 1,
                         (fc - 2) * t3 + (3 - 2 * fc) * t2 + fc * t, fc * t3 - fc * t2], axis=1)
    if kind == "BSPLINE":
        return np.stack([-t3 / 6 + 0.5 * t2 - 0.5 * t + 1 / 6, 0.5 * t3 - t2 + 2 / 3,
                         -0.5 * t3 + 0.5 * t2 + 0.5 * t + 1 / 6, t3 / 6], axis=1)
    if kind == "EASE":  # between the two points alone
        e = 3 * t2 - 2 * t3
        return np.stack([0 * t, 1 - e, e, 0 * t], axis=1)
    return np.stack([0 * t, 1 - t, t, 0 * t], axis=1)  # LINEAR


def _bezier_polyline(spline, resolution: int):
    """(points (n, 3), radii (n,)) of a Bezier spline at Blender's resolution: the radius as
    Blender interpolates it between control points (its radius interpolation)."""
    pts = spline.bezier_points
    n = len(pts)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0)
    if n == 1:
        return np.array([tuple(pts[0].co)]), np.array([float(pts[0].radius)])
    co = np.array([tuple(p.co) for p in pts])
    hl = np.array([tuple(p.handle_left) for p in pts])
    hr = np.array([tuple(p.handle_right) for p in pts])
    rad = np.array([float(p.radius) for p in pts])
    cyclic = bool(spline.use_cyclic_u)
    segs = list(range(n - 1)) + ([n - 1] if cyclic else [])
    t = np.linspace(0.0, 1.0, resolution + 1)[:-1]
    weights = _position_weights(t, getattr(spline, "radius_interpolation", "BSPLINE"))
    tt = t[:, None]
    out, radii = [], []
    for i in segs:
        j = (i + 1) % n
        p0, p1, p2, p3 = co[i], hr[i], hl[j], co[j]
        out.append((1 - tt) ** 3 * p0 + 3 * (1 - tt) ** 2 * tt * p1 + 3 * (1 - tt) * tt**2 * p2 + tt**3 * p3)
        prev = (i - 1) % n if cyclic or i > 0 else i  # the neighbours, the ends repeated on an open spline
        nxt = (j + 1) % n if cyclic or j < n - 1 else j
        radii.append(weights @ rad[[prev, i, j, nxt]])
    if not cyclic:
        out.append(co[-1:])
        radii.append(rad[-1:])
    return np.concatenate(out), np.concatenate(radii)


def _nurbs_knots(n: int, order: int, endpoint: bool, bezier: bool) -> np.ndarray:
    """Blender's open knot vectors (calcknots in BKE curve.cc) for n control points."""
    t = n + order
    knots = np.zeros(t)
    if endpoint:
        k = 0.0
        for a in range(1, t + 1):
            knots[a - 1] = k
            if order <= a <= n:
                k += 1.0
    elif bezier and order == 4:
        k = 0.34
        for a in range(t):
            knots[a] = math.floor(k)
            k += 1.0 / 3.0
    elif bezier and order == 3:
        k = 0.6
        for a in range(t):
            if order <= a <= n:
                k += 0.5
            knots[a] = math.floor(k)
    else:
        knots = np.arange(t, dtype=np.float64)
    return knots


def _nurbs_polyline(spline, resolution: int):
    """(points (n, 3), radii (n,)) of a NURBS spline: the radius through the same rational basis."""
    pts = np.array([(*tuple(p.co), float(p.radius)) for p in spline.points], dtype=np.float64)  # x, y, z, w, r
    n = len(pts)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0)
    order = max(2, min(int(spline.order_u), n))
    cyclic = bool(spline.use_cyclic_u) and n > 2
    if cyclic:
        pts = np.vstack([pts, pts[: order - 1]])
    nn = len(pts)
    if cyclic:  # periodic: uniform knots over the wrapped control points
        knots = np.arange(nn + order, dtype=np.float64)
        lo, hi = knots[order - 1], knots[order - 1] + n
    else:
        knots = _nurbs_knots(nn, order, spline.use_endpoint_u, spline.use_bezier_u)
        lo, hi = knots[order - 1], knots[nn]
    samples = max(2, resolution * (n if cyclic else max(n - 1, 1)) + (0 if cyclic else 1))
    u = np.linspace(lo, hi, samples, endpoint=not cyclic)
    w = pts[:, 3:4]
    hom = np.c_[pts[:, :3] * w, pts[:, 4:5] * w, w]
    out = np.empty((len(u), 4))
    for s, uu in enumerate(u):
        out[s] = _de_boor(hom, knots, order, min(uu, hi - 1e-9 * (hi - lo)))
    return out[:, :3], out[:, 3]


def _de_boor(ctrl, knots, order, u):
    p = order - 1
    k = int(np.searchsorted(knots, u, side="right") - 1)
    k = min(max(k, p), len(ctrl) - 1)
    d = [ctrl[j + k - p].copy() for j in range(p + 1)]
    for r in range(1, p + 1):
        for j in range(p, r - 1, -1):
            den = knots[j + 1 + k - r] - knots[j + k - p]
            a = 0.0 if den == 0 else (u - knots[j + k - p]) / den
            d[j] = (1.0 - a) * d[j - 1] + a * d[j]
    h = d[p]
    return h[:-1] / h[-1] if h[-1] != 0 else h[:-1]


def spline_polylines(curve, with_radius: bool = False):
    """(points (n, 3) in object space, cyclic) for every spline of an evaluated curve; with_radius:
    (points, cyclic, radii (n,)), each point's radius as Blender interpolates the control points'."""
    res_default = max(1, int(getattr(curve, "resolution_u", 12)))
    out = []
    for sp in curve.splines:
        res = max(1, int(getattr(sp, "resolution_u", 0)) or res_default)
        if sp.type == "BEZIER":
            pts, radii = _bezier_polyline(sp, res)
        elif sp.type == "NURBS":
            pts, radii = _nurbs_polyline(sp, res)
        else:  # POLY (and anything else: its control points)
            pts = np.array([tuple(p.co)[:3] for p in sp.points], dtype=np.float64).reshape(-1, 3)
            radii = np.array([float(p.radius) for p in sp.points], dtype=np.float64)
        cyclic = bool(sp.use_cyclic_u) and len(pts) > 2
        if len(pts):
            out.append((pts, cyclic, radii) if with_radius else (pts, cyclic))
    return out


def _taper(curve, radii_count: int) -> np.ndarray | None:
    """The taper object's factor at each of a spline's `radii_count` points: the taper curve's
    first spline as y against x (over 0..1), at the point's place in the spline (its index over
    the count less one), as Blender's taper takes it; None without a taper object."""
    taper = getattr(curve, "taper_object", None)
    if taper is None or taper.type != "CURVE" or not taper.data.splines:
        return None
    found = spline_polylines(taper.data)
    if not found:
        return None
    xy = found[0][0][:, :2]
    order = np.argsort(xy[:, 0], kind="stable")
    xs, ys = xy[order, 0], xy[order, 1]
    at = np.linspace(0.0, 1.0, radii_count) if radii_count > 1 else np.zeros(1)
    return np.interp(at, xs, ys)


def curve_radii(curve, radii: np.ndarray, blob_radius: float):
    """A line blob's surface radius along one spline, as Blender bevels the curve: the Bevel
    depth when set (else the blob's radius) times each point's radius, with the taper object in
    its taper radius mode. Returns (base radius, each point's factor on it)."""
    base = float(curve.bevel_depth) if getattr(curve, "bevel_depth", 0.0) > 0 else blob_radius
    r = np.asarray(radii, np.float64)
    taper = _taper(curve, len(r))
    if taper is not None:
        mode = getattr(curve, "taper_radius_mode", "OVERRIDE")
        r = r * taper if mode == "MULTIPLY" else r + taper if mode == "ADD" else taper
    return base, np.clip(np.abs(r), MIN_WIDTH, MAX_WIDTH)
