"""Motion: the skeletons (and the camera) at the shutter's time samples for motion blur, and
where a particle's point blob is at another time."""

from __future__ import annotations

import math

import numpy as np

from ...backend.blobs import PointBlobs
from ...backend.scene import MAX_MOTION_STEPS, MotionStep, shutter_times
from .scene import build_scene


def moved_centres(group: PointBlobs, there: PointBlobs | None) -> np.ndarray:
    """The centres of a frame's PointBlobs at another time: each blob's place in `there` (the same
    group gathered then), found by its id, or the frame's own where it is not there (a particle
    born or dead in between)."""
    centres = np.asarray(group.centres, np.float64)
    if there is None or not len(there.radii):
        return centres
    ids = np.arange(len(centres)) if group.ids is None else np.asarray(group.ids)
    then = np.arange(len(there.radii)) if there.ids is None else np.asarray(there.ids)
    order = np.argsort(then, kind="stable")
    pos = np.minimum(np.searchsorted(then[order], ids), len(then) - 1)
    found = then[order][pos] == ids
    out = centres.copy()
    out[found] = np.asarray(there.centres, np.float64)[order[pos[found]]]
    return out


def motion_steps(depsgraph, cam_ob, snap, width: int, height: int, samples: int, frame_set, check):
    """The skeletons (and the camera, and the scene's meshes where the frame has them) at the
    shutter's time samples, one per pixel sample up to MAX_MOTION_STEPS, gathered from the
    depsgraph evaluated at each sub-frame (motion blur, docs/math.md 9.3); then the frame again.
    An object whose skeleton another time gives other points (a curve's resolution changed) or
    none keeps the frame's. frame_set(frame,
    subframe) moves the scene (the RenderEngine's); check() runs before each sample, and raises to
    stop."""
    scene = depsgraph.scene
    r = scene.render
    curve = None
    try:
        mapping = r.motion_blur_shutter_curve
        mapping.initialize()
        curve = [mapping.evaluate(mapping.curves[0], x) for x in np.linspace(0.0, 1.0, 65)]
    except (AttributeError, IndexError, RuntimeError):
        pass
    times = shutter_times(r.motion_blur_shutter, r.motion_blur_position, curve,
                          min(samples, MAX_MOTION_STEPS))
    frame, subframe = scene.frame_current, scene.frame_subframe
    steps = []
    try:
        for t in times:
            check()
            f = frame + subframe + t
            frame_set(int(math.floor(f)), f - math.floor(f))
            there = build_scene(depsgraph, snap.camera, width, height, samples,
                                with_meshes=bool(snap.mesh_instances))
            moved = {o.name: o.points for o in there.objects}  # (names are unique: instances are numbered)
            points = [moved[o.name] if moved.get(o.name, o.points).shape == o.points.shape else o.points
                      for o in snap.objects]
            # particles in bulk: each blob where the same particle is then
            bulk = {g.name: g for g in there.point_blobs}
            points += [moved_centres(g, bulk.get(g.name)) for g in snap.point_blobs]
            steps.append(MotionStep(time=t, points=np.concatenate(points),
                                    camera_matrix=np.array(cam_ob.evaluated_get(depsgraph).matrix_world),
                                    meshes=(there.meshes, there.mesh_instances) if snap.mesh_instances else None))
    finally:
        frame_set(frame, subframe)
    return steps
