"""Helpers the backend tests share: random and clustered scenes, the command line in-process,
and mesh checks. Fixtures live in conftest.py; bpy helpers in helpers_blender.py."""

import copy
import json

import numpy as np

from skeleton_blobs.cli import main


def random_blobs(seed, n=12, lines=0.3, box=2.0):
    r = np.random.default_rng(seed)
    blobs = []
    for _ in range(n):
        p = r.uniform(-box, box, 3)
        if r.random() < lines:
            pts = np.array([p, p + r.normal(scale=0.8, size=3), p + r.normal(scale=0.8, size=3)])
            blobs.append((pts, r.uniform(0.25, 0.5), {"cyclic": bool(r.random() < 0.3)}))
        else:
            blobs.append((p, r.uniform(0.3, 0.8)))
    return blobs


def cluster_blobs(n=60, seed=4, far=()):
    """n blobs touching in a small box, plus one blob of the same size at each point of `far`."""
    r = np.random.default_rng(seed)
    blobs = [(r.uniform(-2.5, 2.5, 3), 0.5) for _ in range(n)]
    return blobs + [(np.asarray(p, float), 0.5) for p in far]


GOOD = {
    "version": 1,
    "model": "single_layer_scaled",
    "deformation": {"c": 0.4, "m": 1.3, "h": 0.5, "iso": 2.3, "kappa": 0.5},
    "camera": {"type": "ORTHO", "matrix_world": [[1, 0, 0, 0], [0, 0, -1, -10], [0, 1, 0, 0], [0, 0, 0, 1]],
               "ortho_scale": 6, "clip_start": 0.1, "clip_end": 100},
    "render": {"width": 40, "height": 24, "samples": 2},
    "objects": [
        {"name": "top", "points": [[0, 0, 1.6]], "params": {"width": 2.31}, "color": [0.8, 0.3, 0.2]},
        {"name": "low", "points": [[-1, 0, -1], [1, 0, -1]], "params": {"width": 1.6}, "color": [0.2, 0.3, 0.8]},
    ],
}


def write(tmp_path, data, name="scene.json"):
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(p)


def run_cli(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def mutate(fn):
    d = copy.deepcopy(GOOD)
    fn(d)
    return d


def edges_of(tri):
    return np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])


def assert_closed_and_wound(mesh):
    """Every edge of every shell is used by two triangles, in opposite directions."""
    for b in mesh.blobs() if mesh.separate else [None]:
        tri = mesh.triangles if b is None else mesh.triangles[mesh.triangle_blob == b]
        directed = edges_of(tri)
        _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
        assert np.all(counts == 2), f"{int((counts != 2).sum())} edges not shared by exactly two triangles"
        _, dcounts = np.unique(directed, axis=0, return_counts=True)
        assert np.all(dcounts == 1), "triangles disagree on the winding"


def surface_distance(renderer, scene, points):
    """How far each point is from the surface the ray caster finds: |G| over the gradient of the
    blob that owns it, or, where a bound rho+ cuts the surface, the distance to that bound."""
    g, owner = renderer.evaluate(scene, points)
    dist = np.full(len(g), np.inf)
    for b in np.unique(owner[owner >= 0]):
        rows = owner == b
        grad = renderer.object_gradient(scene, int(b), points[rows])
        dist[rows] = np.abs(g[rows]) / np.maximum(np.linalg.norm(grad, axis=1), 1e-12)
    frame = renderer.prepare(scene)
    for b in range(frame.num_objects):
        dist = np.minimum(dist, np.abs(skeleton_distance(frame, b, points) - frame.obj_bound[b]))
    return dist


def skeleton_distance(frame, b, points):
    first, count = frame.obj_seg[b]
    best = np.full(len(points), np.inf)
    for s in range(first, first + count):
        a, ab = frame.seg_a[s].astype(np.float64), (frame.seg_b[s] - frame.seg_a[s]).astype(np.float64)
        den = ab @ ab
        t = np.clip((points - a) @ ab / den, 0, 1) if den > 0 else np.zeros(len(points))
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return best


def nearest(a, b, chunk=512):
    """Each point of a's distance to the nearest point of b."""
    out = np.empty(len(a))
    bb = (b.astype(np.float64) ** 2).sum(axis=1)
    for i in range(0, len(a), chunk):
        q = a[i:i + chunk].astype(np.float64)
        d2 = (q ** 2).sum(axis=1)[:, None] - 2 * q @ b.T.astype(np.float64) + bb[None, :]
        out[i:i + chunk] = np.sqrt(np.maximum(d2.min(axis=1), 0))
    return out


def signed_volume(mesh, tri=None):
    tri = mesh.triangles if tri is None else tri
    v = mesh.vertices.astype(np.float64)
    return np.einsum("ij,ij->i", v[tri[:, 0]], np.cross(v[tri[:, 1]], v[tri[:, 2]])).sum() / 6.0

