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


def taper_profile(curve):
    """The taper object's first spline as Blender evaluates it, (x, y) in its own space in the
    spline's order, or None without a taper object."""
    taper = getattr(curve, "taper_object", None)
    if taper is None or taper.type != "CURVE" or not taper.data.splines:
        return None
    found = spline_polylines(taper.data)
    return found[0][0][:, :2] if found else None


def taper_at(profile: np.ndarray, fac: np.ndarray) -> np.ndarray:
    """The taper's factor at places `fac` (0 at the spline's start, 1 at its end), as Blender's
    displist_calc_taper reads a taper curve: x from its first point to its last maps to 0..1, in
    the points' order (a curve whose last point is not right of its first gives 1), and y is the
    factor, linear between points, the last point's beyond."""
    fac = np.asarray(fac, np.float64)
    x, y = profile[:, 0], profile[:, 1]
    dx = x[-1] - x[0]
    if not dx > 0.0:
        return np.ones_like(fac)
    u = (x - x[0]) / dx
    out = np.full(fac.shape, y[-1])
    for k in range(len(fac)):  # the first point at or past fac, with its predecessor
        hit = np.flatnonzero(u >= fac[k])
        if not len(hit):
            continue
        a = int(hit[0])
        if a > 0 and u[a - 1] != u[a]:
            f1, f2 = u[a - 1], u[a]
            out[k] = y[a] * (f1 - fac[k]) / (f1 - f2) + y[a - 1] * (fac[k] - f2) / (f1 - f2)
        else:
            out[k] = y[a]
    return out


def control_segment_points(spline, n: int) -> int:
    """How many of a spline's n evaluated points one control segment makes (its resolution for
    a Bezier spline; evenly spread otherwise)."""
    if spline is None:
        return 1
    count = len(spline.bezier_points) if spline.type == "BEZIER" else len(spline.points)
    return max(1, (n - 1) // max(count - 1, 1)) if count > 1 else 1


def _cumulative(pts: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def bevel_places(curve, pts: np.ndarray, per_segment: int) -> np.ndarray:
    """Each evaluated point's place along the spline in [0, 1] as Bevel Start & End map it:
    RESOLUTION by the evaluated points, SPLINE by length, SEGMENTS by control segment (of
    `per_segment` evaluated points each) and by length within one. Returns (start map, end map)."""
    n = len(pts)
    index = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    length = _cumulative(pts)
    by_length = length / length[-1] if n > 1 and length[-1] > 0 else index
    seg = np.minimum(np.arange(n) // max(per_segment, 1), max((n - 2) // max(per_segment, 1), 0))
    n_seg = max(int(seg.max()) + 1, 1) if n > 1 else 1
    within = np.zeros(n)
    for k in range(n_seg):
        rows = np.flatnonzero(seg == k)
        rows = np.append(rows, min(rows[-1] + 1, n - 1)) if len(rows) else rows
        span = length[rows[-1]] - length[rows[0]] if len(rows) else 0.0
        if len(rows) and span > 0:
            within[rows[:-1]] = (length[rows[:-1]] - length[rows[0]]) / span
    by_segment = np.where(np.arange(n) == n - 1, 1.0, (seg + within) / n_seg) if n > 1 else index
    maps = {"RESOLUTION": index, "SPLINE": by_length, "SEGMENTS": by_segment}
    return (maps.get(getattr(curve, "bevel_factor_mapping_start", "RESOLUTION"), index),
            maps.get(getattr(curve, "bevel_factor_mapping_end", "RESOLUTION"), index))


def _interp_rows(places: np.ndarray, at: float, values: np.ndarray) -> np.ndarray:
    """values (n, k) linearly between the rows around place `at` (places increasing)."""
    k = int(np.clip(np.searchsorted(places, at, side="right") - 1, 0, len(places) - 2))
    span = places[k + 1] - places[k]
    t = 0.0 if span <= 0 else (at - places[k]) / span
    return values[k] * (1.0 - t) + values[k + 1] * t


def bevel_range(curve, pts: np.ndarray, radii: np.ndarray, per_segment: int):
    """The part of an open spline Bevel Start & End keep: (points, radii, each kept point's place
    along the whole spline for the taper, each one's place along the kept part). Unchanged for a
    closed spline or the whole range (start 0, end 1)."""
    start = float(getattr(curve, "bevel_factor_start", 0.0))
    end = float(getattr(curve, "bevel_factor_end", 1.0))
    n = len(pts)
    whole = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    if n < 2 or (start <= 0.0 and end >= 1.0) or end <= start:
        return pts, radii, whole, whole
    smap, emap = bevel_places(curve, pts, per_segment)
    values = np.column_stack([pts, radii, whole])
    inside = np.flatnonzero((smap > start) & (emap < end))
    rows = [_interp_rows(smap, start, values)] + [values[i] for i in inside] + [_interp_rows(emap, end, values)]
    kept = np.array(rows)
    kept_places = np.linspace(0.0, 1.0, len(kept))
    return kept[:, :3], kept[:, 3], kept[:, 4], kept_places


def pull_back(pts: np.ndarray, widths: np.ndarray, start: float, end: float):
    """The polyline shortened by `start` at its first end and `end` at its last (lengths along
    it): where Bevel Start & End cut Blender's tube flat, a blob's round end then reaches the cut
    instead of passing it by its radius. (points, widths); a part shorter than both keeps its
    middle."""
    length = _cumulative(pts)
    total = length[-1]
    if len(pts) < 2 or total <= 0.0 or (start <= 0.0 and end <= 0.0):
        return pts, widths
    a, b = min(start, total / 2), max(total - end, total / 2)
    if b - a <= 1e-9 * total:
        mid = np.array([[np.interp(total / 2, length, pts[:, k]) for k in range(3)]])
        return mid, np.array([np.interp(total / 2, length, widths)])
    keep = np.flatnonzero((length > a) & (length < b))
    at = np.concatenate([[a], length[keep], [b]])
    out = np.column_stack([np.interp(at, length, pts[:, k]) for k in range(3)])
    return out, np.interp(at, length, widths)


def _cross_axes(matrix: np.ndarray, pts: np.ndarray):
    """At each point of an object-space polyline, the two axes a circle across the line becomes."""
    lin = np.asarray(matrix, np.float64)[:3, :3]
    d = np.gradient(pts, axis=0)
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    d = np.where(norm > 0, d / np.maximum(norm, 1e-300), [[1.0, 0.0, 0.0]])
    helper = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(d, u)
    return u @ lin.T, v @ lin.T


def elliptic_cross_section(matrix: np.ndarray, pts: np.ndarray) -> bool:
    """Whether the object's scale makes the round cross-section an ellipse somewhere (a scale
    that differs across the line), which a line blob draws round (cross_scale)."""
    if len(pts) < 2:
        return False
    mu, mv = _cross_axes(matrix, pts)
    # an ellipse: the images of the circle's directions differ in length (u, v and their diagonal)
    lu, lv, ld = (np.linalg.norm(x, axis=1) for x in (mu, mv, (mu + mv) / np.sqrt(2.0)))
    ref = np.maximum(lu, 1e-300)
    return bool(np.any(np.abs(lv - lu) > 1e-4 * ref) or np.any(np.abs(ld - lu) > 1e-4 * ref))


def cross_scale(matrix: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """At each point of an object-space polyline, how much the object's matrix scales a circle
    across the line there (the bevel's cross-section): the geometric mean of the two axes the
    circle's plane becomes, exact where the scale across the line is uniform. A curve scaled
    along its length keeps its thickness, as Blender bevels it before the object's transform."""
    lin = np.asarray(matrix, np.float64)[:3, :3]
    n = len(pts)
    if n < 2:
        return np.full(max(n, 1), float(np.linalg.norm(lin, axis=0).max()))
    mu, mv = _cross_axes(matrix, pts)
    area = np.linalg.norm(np.cross(mu, mv), axis=1)  # the circle's area grows by this
    return np.sqrt(area)


def curve_radii(curve, radii: np.ndarray, blob_radius: float, places=None):
    """A line blob's surface radius along one spline, as Blender bevels the curve: the Bevel
    depth when set (else the blob's radius) times each point's radius, with the taper object in
    its taper radius mode, read at `places` (each point's place along the spline, 0..1; by index
    when None). Returns (base radius, each point's factor on it)."""
    base = float(curve.bevel_depth) if getattr(curve, "bevel_depth", 0.0) > 0 else blob_radius
    r = np.asarray(radii, np.float64)
    profile = taper_profile(curve)
    taper = None
    if profile is not None:
        at = places if places is not None else (np.linspace(0.0, 1.0, len(r)) if len(r) > 1 else np.zeros(1))
        taper = taper_at(profile, at)
    if taper is not None:
        mode = getattr(curve, "taper_radius_mode", "OVERRIDE")
        r = r * taper if mode == "MULTIPLY" else r + taper if mode == "ADD" else taper
    return base, np.clip(np.abs(r), MIN_WIDTH, MAX_WIDTH)
