"""The camera as Blender defines it: lens, sensor, shift, clipping, the panorama's projection and
the depth of field, and the render size."""

from __future__ import annotations

import numpy as np

from ...backend.camera import PANORAMA_TYPES, Camera, DepthOfField, Panorama
from .common import to_matrix


def _panorama(cam) -> Panorama:
    """A Blender camera's panoramic projection (properties a Blender version lacks keep Cycles' defaults)."""
    pano = Panorama(type=cam.panorama_type if cam.panorama_type in PANORAMA_TYPES else "FISHEYE_EQUISOLID")
    for name in Panorama.__dataclass_fields__:
        if name != "type" and hasattr(cam, name):
            setattr(pano, name, float(getattr(cam, name)))
    return pano


def _depth_of_field(cam_ob, cam) -> DepthOfField | None:
    """A camera's thin lens when its Depth of Field is on; the focus object's distance along the
    camera's axis, as Cycles measures it."""
    dof = cam.dof
    if not dof.use_dof:
        return None
    distance = dof.focus_distance
    target = dof.focus_object
    if target is not None:
        m = to_matrix(target.matrix_world)
        if target.pose is not None and dof.focus_subtarget and dof.focus_subtarget in target.pose.bones:
            m = m @ to_matrix(target.pose.bones[dof.focus_subtarget].matrix)
        c = to_matrix(cam_ob.matrix_world)
        axis = c[:3, 2] / max(np.linalg.norm(c[:3, 2]), 1e-30)
        distance = abs(float(np.dot(axis, c[:3, 3] - m[:3, 3])))
    return DepthOfField(focus_distance=distance, aperture_fstop=dof.aperture_fstop,
                        aperture_blades=dof.aperture_blades, aperture_rotation=dof.aperture_rotation,
                        aperture_ratio=dof.aperture_ratio)


def camera_from_object(cam_ob) -> Camera:
    """Backend camera of an (evaluated) Blender camera object: perspective, orthographic or
    panoramic, with its depth of field (a custom OSL camera renders as perspective)."""
    cam = cam_ob.data
    kind = cam.type if cam.type in ("ORTHO", "PANO") else "PERSP"
    return Camera(type=kind, matrix_world=to_matrix(cam_ob.matrix_world), lens=cam.lens, sensor_width=cam.sensor_width,
                  sensor_height=cam.sensor_height, sensor_fit=cam.sensor_fit, shift_x=cam.shift_x,
                  shift_y=cam.shift_y, ortho_scale=cam.ortho_scale, clip_start=cam.clip_start, clip_end=cam.clip_end,
                  panorama=_panorama(cam) if kind == "PANO" else None, dof=_depth_of_field(cam_ob, cam))


def render_size(scene):
    r = scene.render
    pct = r.resolution_percentage / 100.0
    return max(1, int(r.resolution_x * pct)), max(1, int(r.resolution_y * pct))


def scene_camera(depsgraph) -> Camera:
    scene = depsgraph.scene
    if scene.camera is None:
        raise ValueError("the scene has no camera")
    return camera_from_object(scene.camera.evaluated_get(depsgraph))
