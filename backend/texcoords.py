"""A blob's texture coordinates at points, in float64 numpy (docs/math.md 15): the kernels'
blob_hit (kernels/shaders.py) for points the kernels do not shade, the deformed blobs' mesh
corners, so that a mesh of the blobs carries the coordinates its material reads on the blob."""

from __future__ import annotations

import numpy as np

from .lighting import segment_arcs
from .scene import ValidScene


def _segments(scene: ValidScene):
    """Per blob: (starts (S, 3), directions (S, 3), arcs (S, 2)) in world space, in the
    preparation's order (a closed line's closing segment last; one zero segment for a point)."""
    arcs = segment_arcs(scene).astype(np.float64)
    out, k = [], 0
    for pts, cyclic in zip(scene.object_points(), scene.cyclic):
        if len(pts) == 1:
            a, e = pts, np.zeros((1, 3))
        else:
            ends = np.vstack([pts, pts[:1]]) if cyclic and len(pts) >= 3 else pts
            a, e = ends[:-1], np.diff(ends, axis=0)
        out.append((a, e, arcs[k:k + len(a)]))
        k += len(a)
    return out


def blob_uv(scene: ValidScene, blob: int, obj: np.ndarray, segments=None, chunk: int = 65536) -> np.ndarray:
    """(n, 2) the parametric UV of blob `blob` at object-space points obj (n, 3), as the
    kernels' blob_uv: a point's longitude and latitude, a line's arc length along its skeleton
    and its angle around the nearest segment (points `chunk` at a time against the segments)."""
    a, e, arcs = (segments or _segments(scene))[blob]
    m = scene.to_local[blob]
    a = a @ m[:3, :3].T + m[:3, 3]
    e = e @ m[:3, :3].T
    len2 = (e * e).sum(axis=1)
    if len(a) == 1 and len2[0] == 0.0:  # a point: longitude and latitude
        rel = obj - a[0]
        r = np.linalg.norm(rel, axis=1)
        lat = np.where(r > 0.0, 1.0 - np.arccos(np.clip(rel[:, 2] / np.where(r > 0.0, r, 1.0), -1.0, 1.0)) / np.pi,
                       0.5)
        return np.column_stack([np.arctan2(rel[:, 1], rel[:, 0]) / (2.0 * np.pi) + 0.5, lat])
    out = np.empty((len(obj), 2))
    safe = np.where(len2 > 0.0, len2, 1.0)
    for k in range(0, len(obj), chunk):
        q = obj[k:k + chunk]
        t = np.where(len2 > 0.0, np.clip(((q[:, None, :] - a[None]) * e[None]).sum(axis=2) / safe, 0.0, 1.0), 0.0)
        foot = a[None] + e[None] * t[..., None]
        nearest = np.argmin(((q[:, None, :] - foot) ** 2).sum(axis=2), axis=1)
        rows = np.arange(len(q))
        rel = q - foot[rows, nearest]
        axis = e[nearest] / np.sqrt(safe[nearest])[:, None]
        axis[len2[nearest] == 0.0] = (0.0, 0.0, 1.0)
        ref = np.where(np.abs(axis[:, 2:3]) > 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
        e1 = np.cross(axis, ref)
        e1 /= np.linalg.norm(e1, axis=1)[:, None]
        e2 = np.cross(axis, e1)
        out[k:k + chunk, 0] = arcs[nearest, 0] + arcs[nearest, 1] * t[rows, nearest]
        out[k:k + chunk, 1] = np.arctan2((rel * e2).sum(axis=1), (rel * e1).sum(axis=1)) / (2.0 * np.pi) + 0.5
    return out


KEYS = ("generated", "object", "normal", "uv")


def _at_points(scene: ValidScene, p: np.ndarray, n: np.ndarray, blob: np.ndarray, segments, keys) -> dict:
    """The coordinates `keys` (of KEYS) at points p (normals n) as blob[i] has them."""
    gen, obj, nrm, uv = np.zeros((len(p), 3)), np.zeros((len(p), 3)), np.zeros((len(p), 3)), np.zeros((len(p), 2))
    order = np.argsort(blob, kind="stable")
    bounds = np.searchsorted(blob[order], np.arange(scene.num_objects + 1))
    for b in range(scene.num_objects):
        rows = order[bounds[b]:bounds[b + 1]]
        if not len(rows):
            continue
        m = scene.to_local[b]
        local = p[rows] @ m[:3, :3].T + m[:3, 3]
        lo, size = scene.texspace[b]
        obj[rows] = local
        gen[rows] = (local - lo) / size
        if "normal" in keys:
            normal = n[rows] @ np.linalg.inv(m[:3, :3])  # (the transpose of the object's matrix)
            nrm[rows] = normal / np.maximum(np.linalg.norm(normal, axis=1), 1e-30)[:, None]
        if "uv" in keys:
            uv[rows] = blob_uv(scene, b, local, segments)
    every = {"generated": gen, "object": obj, "normal": nrm, "uv": uv}
    return {k: every[k] for k in keys}


def _unwrap(c: np.ndarray, which: np.ndarray) -> None:
    """A periodic coordinate c (T, 3) made continuous over each triangle where `which` (T,): its
    corners more than half a period below the triangle's largest are taken one period up, so that
    a triangle across the seam does not span the whole texture."""
    top = c.max(axis=1, keepdims=True)
    c += ((top - c > 0.5) & which[:, None]).astype(c.dtype)


def corner_coordinates(scene: ValidScene, vertices: np.ndarray, normals: np.ndarray, triangles: np.ndarray,
                       triangle_blob: np.ndarray, vertex_blob: np.ndarray, keys=KEYS) -> dict | None:
    """Each triangle corner's coordinates `keys` as its triangle's blob has them (a vertex on a
    contact is its own blob's for each side): `generated`, `object`, `normal` (object space)
    (T, 3, 3) and `uv` (T, 3, 2) float32, a point's longitude and a line's angle unwrapped over
    each triangle.
    Computed once a vertex, as its blob (vertex_blob) has it, and again only at the corners whose
    triangle is another blob's. None where no blob has a material program (the scene then holds
    no blob spaces)."""
    if scene.to_local is None:
        return None
    t = len(triangles)
    tri = np.asarray(triangles).ravel()
    corner_blob = np.repeat(np.asarray(triangle_blob), 3)
    owner = np.clip(np.asarray(vertex_blob), 0, max(scene.num_objects - 1, 0))
    p, n = np.asarray(vertices, np.float64), np.asarray(normals, np.float64)
    segments = _segments(scene)
    keys = tuple(k for k in KEYS if k in keys)
    at_vertex = {k: v.astype(np.float32) for k, v in _at_points(scene, p, n, owner, segments, keys).items()}
    out = {k: np.take(v, tri, axis=0) for k, v in at_vertex.items()}
    other = np.flatnonzero(owner[tri] != corner_blob)  # a contact's corners, seen from the other side
    if len(other):
        for k, fix in _at_points(scene, p[tri[other]], n[tri[other]], corner_blob[other], segments, keys).items():
            out[k][other] = fix
    out = {k: v.reshape(t, 3, -1) for k, v in out.items()}
    if "uv" in out:
        points = np.asarray(scene.point_counts)[np.asarray(triangle_blob)] == 1
        _unwrap(out["uv"][:, :, 0], points)  # a point's longitude
        _unwrap(out["uv"][:, :, 1], ~points)  # a line's angle around it
    return out


__all__ = ["KEYS", "blob_uv", "corner_coordinates"]
