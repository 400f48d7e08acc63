"""Each blob's volume: the part of the union it owns (docs/math.md 5.1), integrated on the
renderer's Warp device by stratified sampling of the blob's bound box, and its rest volume (the
same integral with no contact). Used by the `preserve_volume` deformation setting and reported
by `Renderer.blob_volumes` (VolumeSolver)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .scene import ValidScene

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
                   holdout=scene.holdout[one], params=scene.params[one],
                   hidden=None if scene.hidden is None else scene.hidden[one], widths=widths, motion=(),
                   material=None if scene.material is None else scene.material[one])


class VolumeSolver:
    """Blob volumes on one renderer's device: the volumes under contact, the rest volumes
    (cached by a blob's shape, not its place) and the frame whose bulges preserve them."""

    PRESERVE_TOLERANCE = 0.004  # relative: the solve stops when every touched blob is this close
    PRESERVE_STEPS = 16
    PRESERVE_SAMPLES = 32  # cells along each axis of a blob's box while rendering (blob_volumes: its samples)
    PRESERVE_MAX_AMPLITUDE = 8.0

    def __init__(self, renderer):
        self.renderer = renderer
        self._rest = {}  # rest volumes by blob shape

    def rest_volumes(self, scene: ValidScene, samples: int = DEFAULT_SAMPLES, which=None) -> np.ndarray:
        """Each blob's volume with no contact, cached by its shape (not its place); which: only
        these blobs (NaN for the others)."""
        out = np.full(scene.num_objects, np.nan)
        wanted = None if which is None else set(np.asarray(which).tolist())
        for i, (pts, widths) in enumerate(zip(scene.object_points(), scene.object_widths())):
            if wanted is not None and i not in wanted:
                continue
            key = (scene.model, scene.deformation.iso, samples, scene.params[i].tobytes(),
                   (pts - pts[0]).tobytes(), bool(scene.cyclic[i]), b"" if widths is None else widths.tobytes())
            if key not in self._rest:
                one = alone(scene, i)
                frame = self.renderer.prepare(one)
                self._rest[key] = float(frame_volumes(self.renderer, frame, self.renderer.upload(frame), samples)[0])
            out[i] = self._rest[key]
        return out

    def blob_volumes(self, scene: ValidScene, samples: int = DEFAULT_SAMPLES):
        """(volume, rest volume) of every blob: the part of the union it owns (docs/math.md 5.1),
        integrated on this renderer's device, and the same with no contact."""
        if scene.deformation.preserve_volume:
            frame, sd = self.preserving(scene, samples)
        else:
            frame = self.renderer.prepare(scene)
            sd = self.renderer.upload(frame)
        return frame_volumes(self.renderer, frame, sd, samples, seed=1), self.rest_volumes(scene, samples)

    def preserving(self, scene: ValidScene, samples: int = DEFAULT_SAMPLES):
        """The frame whose bulges keep every touched blob at its rest volume: a factor per blob on
        its bulges (prepare's amplitude), found by regula falsi (Illinois) on the volumes
        integrated on this device. Returns (frame, uploaded frame)."""
        n = scene.num_objects
        frame = self.renderer.prepare(scene)
        touched = np.zeros(n, bool)
        touched[np.asarray(frame.pairs, np.int64).ravel()] = True
        sd = self.renderer.upload(frame)
        which = np.flatnonzero(touched)
        if not touched.any():  # no contact, nothing to keep
            return frame, sd
        v = frame_volumes(self.renderer, frame, sd, samples, which=which)
        rest = self.rest_volumes(scene, samples, which)
        s = np.ones(n)
        lo, hi = np.zeros(n), np.full(n, self.PRESERVE_MAX_AMPLITUDE)
        e_lo, e_hi = np.full(n, np.nan), np.full(n, np.nan)
        side = np.zeros(n)  # Illinois: which end moved last
        for _ in range(self.PRESERVE_STEPS):
            err = np.where(touched, v / rest - 1.0, 0.0)
            if np.all(np.abs(err) <= self.PRESERVE_TOLERANCE):
                break
            over = err > 0
            hi, e_hi = np.where(over, s, hi), np.where(over, err, e_hi)
            lo, e_lo = np.where(over, lo, s), np.where(over, e_lo, err)
            e_lo = np.where(over & (side > 0), e_lo * 0.5, e_lo)  # the end that stayed twice is halved
            e_hi = np.where(~over & (side < 0), e_hi * 0.5, e_hi)
            side = np.where(over, 1.0, -1.0)
            both = np.isfinite(e_lo) & np.isfinite(e_hi)
            falsi = lo + (hi - lo) * np.divide(e_lo, e_lo - e_hi, out=np.full(n, 0.5), where=both & (e_lo != e_hi))
            # unbracketed: too much volume tries no bulge at all (lo is 0 until an undershoot), too
            # little doubles the bulge
            guess = np.where(over, lo, np.minimum(2.0 * s, self.PRESERVE_MAX_AMPLITUDE))
            s = np.where(touched, np.where(both, falsi, guess), 1.0)
            frame = self.renderer.prepare(scene, amplitude=s)
            sd = self.renderer.upload(frame)
            v = frame_volumes(self.renderer, frame, sd, samples, which=which)
        return frame, sd
