"""Point queries of a scene's fields with the kernels' own code, on a renderer's device: the
scene function G and its owner, one blob's deformed field, and its analytic gradient. The
references, the mesh's checks and the tests compare against these."""

from __future__ import annotations

import numpy as np

from .scene import Scene, valid_scene


def point_query(renderer, kernel, scene: Scene, points: np.ndarray, extra: list, out_dtypes: list):
    """Launch `kernel(sd, *extra, points, *outputs)` over points; the outputs as numpy arrays."""
    wp = renderer.wp
    sd = renderer.upload(renderer.prepare(valid_scene(scene)))
    pts = wp.array(np.asarray(points, np.float32).reshape(-1, 3), dtype=wp.vec3, device=renderer.device)
    outs = [wp.empty(len(pts), dtype=dt, device=renderer.device) for dt in out_dtypes]
    wp.launch(kernel, dim=len(pts), inputs=[sd, *extra, pts, *outs], device=renderer.device)
    return [o.numpy() for o in outs]


def evaluate(renderer, scene: Scene, points: np.ndarray):
    """G(p) and owner (-1 outside all bounds) at points."""
    g, owner = point_query(renderer, renderer.kernels.field_kernel, scene, points, [], [float, int])
    return g, owner


def object_field(renderer, scene: Scene, obj: int, points: np.ndarray) -> np.ndarray:
    """The deformed field g_obj at points."""
    return point_query(renderer, renderer.kernels.object_field_kernel, scene, points, [obj], [float])[0]


def object_gradient(renderer, scene: Scene, obj: int, points: np.ndarray) -> np.ndarray:
    """The analytic gradient of g_obj at points."""
    return point_query(renderer, renderer.kernels.gradient_kernel, scene, points, [obj], [renderer.wp.vec3])[0]
