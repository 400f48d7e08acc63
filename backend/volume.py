"""Each blob's volume: the part of the union it owns (docs/math.md 5.1), integrated on the
renderer's Warp device by stratified sampling of the blob's bound box, and its rest volume (the
same integral with no contact). Used by the `preserve_volume` deformation setting and reported
by `Renderer.blob_volumes`."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

DEFAULT_SAMPLES = 48  # cells along each axis of a blob's box (48^3 = 110 592 points)


def blob_boxes(frame):
    """(N, 3) lo and size of each blob's box: its segments grown by its bound rho+."""
    n = frame.num_objects
    owner = np.repeat(np.arange(n), frame.obj_seg[:, 1].astype(np.int64))
    a, b = frame.seg_a.astype(np.float64), frame.seg_b.astype(np.float64)
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    np.minimum.at(lo, owner, np.minimum(a, b))
    np.maximum.at(hi, owner, np.maximum(a, b))
    w = np.abs(frame.seg_w.astype(np.float64)[:, :1]) + np.maximum(frame.seg_w.astype(np.float64)[:, 1:], 0.0)
    wmax = np.zeros(n)
    np.maximum.at(wmax, owner, w[:, 0])  # a tapered line's widest end (1 otherwise)
    grow = (frame.obj_bound.astype(np.float64) * wmax)[:, None] * 1.001
    return lo - grow, (hi - lo) + 2 * grow


def frame_volumes(renderer, frame, sd, samples: int = DEFAULT_SAMPLES, seed: int = 0, which=None) -> np.ndarray:
    """The volume of every blob of a prepared and uploaded frame (NaN for those not in `which`,
    when given: the blobs to integrate)."""
    wp = renderer.wp
    n = frame.num_objects
    if n == 0:
        return np.zeros(0)
    lo, size = blob_boxes(frame)
    blobs = np.arange(n) if which is None else np.asarray(which, np.int64)
    out = np.full(n, np.nan)
    if len(blobs) == 0:
        return out
    dev = renderer.device
    counts = wp.zeros(len(blobs), dtype=int, device=dev)
    wp.launch(renderer.kernels.volume_kernel, dim=len(blobs) * samples ** 3, device=dev,
              inputs=[sd, wp.array(blobs.astype(np.int32), dtype=int, device=dev),
                      wp.array(lo[blobs].astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(size[blobs].astype(np.float32), dtype=wp.vec3, device=dev), samples, seed, counts])
    out[blobs] = counts.numpy().astype(np.float64) / samples ** 3 * np.prod(size[blobs], axis=1)
    return out


def alone(scene, i: int):
    """Blob i of a ValidScene as a scene of its own (no contact: its rest shape)."""
    first = int(scene.point_counts[:i].sum())
    pts = scene.points[first:first + int(scene.point_counts[i])]
    one = slice(i, i + 1)
    widths = scene.object_widths()[i]
    if widths is not None and np.all(widths == 1.0):
        widths = None
    return replace(scene, names=scene.names[one], points=pts, point_counts=scene.point_counts[one],
                   cyclic=scene.cyclic[one], color=scene.color[one], pass_index=scene.pass_index[one],
                   holdout=scene.holdout[one], params=scene.params[one], widths=widths, motion=(),
                   material=None if scene.material is None else scene.material[one])
