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


def blob_uv(scene: ValidScene, blob: int, obj: np.ndarray, segments=None) -> np.ndarray:
    """(n, 2) the parametric UV of blob `blob` at object-space points obj (n, 3), as the
    kernels' blob_uv: a point's longitude and latitude, a line's arc length along its skeleton
    and its angle around the nearest segment."""
    a, e, arcs = (segments or _segments(scene))[blob]
    m = scene.to_local[blob]
    a = a @ m[:3, :3].T + m[:3, 3]
    e = e @ m[:3, :3].T
    len2 = (e * e).sum(axis=1)
    rel = obj[:, None, :] - a[None]
    t = np.where(len2 > 0.0, np.clip((rel * e).sum(axis=2) / np.where(len2 > 0.0, len2, 1.0), 0.0, 1.0), 0.0)
    foot = a[None] + e[None] * t[..., None]
    nearest = np.argmin(np.linalg.norm(obj[:, None, :] - foot, axis=2), axis=1)
    rows = np.arange(len(obj))
    rel = obj - foot[rows, nearest]
    if len(a) == 1 and len2[0] == 0.0:  # a point: longitude and latitude
        r = np.linalg.norm(rel, axis=1)
        lat = np.where(r > 0.0, 1.0 - np.arccos(np.clip(rel[:, 2] / np.where(r > 0.0, r, 1.0), -1.0, 1.0)) / np.pi,
                       0.5)
        return np.column_stack([np.arctan2(rel[:, 1], rel[:, 0]) / (2.0 * np.pi) + 0.5, lat])
    u = arcs[nearest, 0] + arcs[nearest, 1] * t[rows, nearest]
    axis = e[nearest] / np.sqrt(np.where(len2[nearest] > 0.0, len2[nearest], 1.0))[:, None]
    axis[len2[nearest] == 0.0] = (0.0, 0.0, 1.0)
    ref = np.where(np.abs(axis[:, 2:3]) > 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    e1 = np.cross(axis, ref)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(axis, e1)
    return np.column_stack([u, np.arctan2((rel * e2).sum(axis=1), (rel * e1).sum(axis=1)) / (2.0 * np.pi) + 0.5])


def _unwrap(uv: np.ndarray, column: int) -> None:
    """A periodic coordinate made continuous over each triangle (T, 3, 2): corners more than
    half a period below the triangle's largest are taken one period up, so that a triangle across
    the seam does not span the whole texture."""
    c = uv[:, :, column]
    top = c.max(axis=1, keepdims=True)
    c += np.where(top - c > 0.5, 1.0, 0.0)


def corner_coordinates(scene: ValidScene, vertices: np.ndarray, normals: np.ndarray, triangles: np.ndarray,
                       triangle_blob: np.ndarray) -> dict | None:
    """Each triangle corner's coordinates as its triangle's blob has them (a vertex on a contact
    is its own blob's for each side): `generated`, `object`, `normal` (object space) (T, 3, 3) and
    `uv` (T, 3, 2) float32, a point's longitude and a line's angle unwrapped over each triangle.
    None where no blob has a material program (the scene then holds no blob spaces)."""
    if scene.to_local is None:
        return None
    t = len(triangles)
    p = np.asarray(vertices, np.float64)[triangles.ravel()]
    n = np.asarray(normals, np.float64)[triangles.ravel()]
    blob = np.repeat(np.asarray(triangle_blob), 3)
    out = {k: np.zeros((3 * t, 3)) for k in ("generated", "object", "normal")}
    uv = np.zeros((3 * t, 2))
    segments = _segments(scene)
    for b in np.unique(blob):
        rows = np.flatnonzero(blob == b)
        m = scene.to_local[b]
        obj = p[rows] @ m[:3, :3].T + m[:3, 3]
        lo, size = scene.texspace[b]
        nrm = n[rows] @ np.linalg.inv(m[:3, :3])  # (the transpose of the object's matrix)
        out["object"][rows] = obj
        out["generated"][rows] = (obj - lo) / size
        out["normal"][rows] = nrm / np.maximum(np.linalg.norm(nrm, axis=1), 1e-30)[:, None]
        uv[rows] = blob_uv(scene, int(b), obj, segments)
    uv = uv.reshape(t, 3, 2)
    points = np.asarray(scene.point_counts)[np.asarray(triangle_blob)] == 1
    for column, which in ((0, points), (1, ~points)):  # a point's longitude, a line's angle
        part = uv[which]
        _unwrap(part, column)
        uv[which] = part
    result = {k: v.reshape(t, 3, 3).astype(np.float32) for k, v in out.items()}
    result["uv"] = uv.astype(np.float32)
    return result


__all__ = ["blob_uv", "corner_coordinates"]
