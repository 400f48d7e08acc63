"""Camera maths with Blender's conventions (docs/math.md section 9).

Every camera becomes a view matrix (world -> camera, rigid) and an OpenGL-style projection
matrix (camera -> clip space), exactly what a 3D viewport supplies as `region_3d.view_matrix`
and `window_matrix`. The kernels unproject pixel centres through their inverses. A panoramic
camera keeps its view matrix and hands the kernels its projection's parameters instead (the
kernels map each pixel to a direction as Cycles does); a thin lens is its aperture and focus.

The image window follows Blender's `BKE_camera_params_compute_viewplane`: the sensor (or
ortho scale) spans the sensor-fit dimension, and the shift is measured in that same
dimension (for AUTO fit, the larger one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Camera, Panorama, orthonormalize


@dataclass
class CameraMatrices:
    view: np.ndarray  # world -> camera (rigid)
    projection: np.ndarray  # camera -> clip (the identity for a panorama)
    is_ortho: bool
    clip_start: float
    clip_end: float
    # a panoramic camera: its projection, the image's window in its [0, 1]^2 coordinates (left,
    # right, bottom, top: the camera's shift moves it) and the sensor as Cycles fits it to the
    # image (millimetres: the equisolid and polynomial fisheyes read it)
    panorama: Panorama | None = None
    viewplane: tuple = (0.0, 1.0, 0.0, 1.0)
    sensor: tuple = (36.0, 24.0)
    # a thin lens: the aperture's radius in scene units (0: a pinhole), the distance in focus,
    # blades (0: a disc), their rotation and the anamorphic ratio
    aperture: float = 0.0
    focus_distance: float = 10.0
    blades: int = 0
    blade_rotation: float = 0.0
    aperture_ratio: float = 1.0

    @property
    def inv_view(self) -> np.ndarray:
        return np.linalg.inv(self.view)

    @property
    def inv_projection(self) -> np.ndarray:
        return np.linalg.inv(self.projection)

    def world_to_ndc(self, points: np.ndarray) -> np.ndarray:
        """World points (n, 3) -> NDC (n, 3): x right, y up, both in [-1, 1] inside the image
        (perspective and orthographic cameras)."""
        p = np.c_[np.asarray(points, np.float64), np.ones(len(points))]
        clip = (self.projection @ self.view @ p.T).T
        return clip[:, :3] / clip[:, 3:4]

    def world_to_pixel(self, points: np.ndarray, width: int, height: int) -> np.ndarray:
        """World points -> (x, y) pixel coordinates, rows from the top, pixel centres at +0.5."""
        ndc = self.world_to_ndc(points)
        return np.c_[(ndc[:, 0] + 1.0) * 0.5 * width, (1.0 - ndc[:, 1]) * 0.5 * height]

    def view_depth(self, points: np.ndarray) -> np.ndarray:
        p = np.c_[np.asarray(points, np.float64), np.ones(len(points))]
        return -(self.view @ p.T)[2]

    def pixel_rays(self, width: int, height: int, jitter=(0.5, 0.5)):
        """Ray origins, unit directions and [t0, t1] for every pixel (rows from the top), numpy.

        The same construction as the kernels' `camera_ray`; used by tests and tools.
        """
        xs = (np.arange(width) + jitter[0]) / width * 2.0 - 1.0
        ys = 1.0 - (np.arange(height) + jitter[1]) / height * 2.0
        nx, ny = np.meshgrid(xs, ys)
        ndc = np.stack([nx, ny, -np.ones_like(nx), np.ones_like(nx)], axis=-1)
        q = ndc @ self.inv_projection.T
        q = q[..., :3] / q[..., 3:4]
        if self.is_ortho:
            o_v = np.concatenate([q[..., :2], np.zeros_like(q[..., :1])], axis=-1)
            d_v = np.broadcast_to(np.array([0.0, 0.0, -1.0]), q.shape)
        else:
            o_v = np.zeros_like(q)
            d_v = q / np.linalg.norm(q, axis=-1, keepdims=True)
        cos = -d_v[..., 2]
        inv_v = self.inv_view
        origins = o_v @ inv_v[:3, :3].T + inv_v[:3, 3]
        dirs = d_v @ inv_v[:3, :3].T
        return origins, dirs, self.clip_start / cos, self.clip_end / cos


def _window(cam: Camera, width: int, height: int):
    """Image window (xmin, xmax, ymin, ymax) at unit distance (perspective) or in view units."""
    fit = cam.sensor_fit
    if fit == "AUTO":
        viewfac = max(width, height)
        sensor = cam.sensor_width
    elif fit == "HORIZONTAL":
        viewfac = width
        sensor = cam.sensor_width
    else:
        viewfac = height
        sensor = cam.sensor_height
    size = cam.ortho_scale if cam.type == "ORTHO" else sensor / cam.lens
    pix = size / viewfac
    dx = cam.shift_x * viewfac
    dy = cam.shift_y * viewfac
    return ((-0.5 * width + dx) * pix, (0.5 * width + dx) * pix,
            (-0.5 * height + dy) * pix, (0.5 * height + dy) * pix)


def frustum(left, r, b, t, n, f) -> np.ndarray:
    return np.array([
        [2 * n / (r - left), 0, (r + left) / (r - left), 0],
        [0, 2 * n / (t - b), (t + b) / (t - b), 0],
        [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)],
        [0, 0, -1, 0],
    ], dtype=np.float64)


def ortho(left, r, b, t, n, f) -> np.ndarray:
    return np.array([
        [2 / (r - left), 0, 0, -(r + left) / (r - left)],
        [0, 2 / (t - b), 0, -(t + b) / (t - b)],
        [0, 0, -2 / (f - n), -(f + n) / (f - n)],
        [0, 0, 0, 1],
    ], dtype=np.float64)


def camera_matrices(cam: Camera, width: int, height: int) -> CameraMatrices:
    """View and projection matrices of a validated camera for a width x height image."""
    def lens(kind):
        if cam.dof is None:
            return {}
        d = cam.dof
        return dict(aperture=d.aperture_radius(kind, cam.lens), focus_distance=max(d.focus_distance, 1e-5),
                    blades=d.aperture_blades if d.aperture_blades >= 3 else 0, blade_rotation=d.aperture_rotation,
                    aperture_ratio=d.aperture_ratio)

    if cam.type == "MATRIX":  # (a viewport looking through a camera with a lens: its lens and f-stop)
        proj = np.array(cam.projection_matrix, np.float64)
        # A rigid view: a viewport's view matrix is one; strip any scale defensively.
        inv = orthonormalize(np.linalg.inv(np.array(cam.view_matrix, np.float64)), "camera.view_matrix")
        is_ortho = abs(proj[3, 3] - 1.0) < 1e-9 and abs(proj[3, 2]) < 1e-9
        return CameraMatrices(np.linalg.inv(inv), proj, is_ortho, cam.clip_start, cam.clip_end,
                              **lens("ORTHO" if is_ortho else "PERSP"))
    world = orthonormalize(np.array(cam.matrix_world, np.float64))
    view = np.linalg.inv(world)
    n, f = cam.clip_start, cam.clip_end
    if cam.type == "PANO":
        # Cycles' panoramic window is [0, 1]^2, moved by the shift; its fisheye sensor keeps the
        # fitted dimension and takes the image's aspect for the other
        sx = width > height if cam.sensor_fit == "AUTO" else cam.sensor_fit == "HORIZONTAL"
        size = cam.sensor_height if cam.sensor_fit == "VERTICAL" else cam.sensor_width
        sensor = (size, size * height / width) if sx else (size * width / height, size)
        viewplane = cam.view_window or (cam.shift_x, 1.0 + cam.shift_x, cam.shift_y, 1.0 + cam.shift_y)
        return CameraMatrices(view, np.eye(4), False, n, f, panorama=cam.panorama, viewplane=viewplane,
                              sensor=sensor, **lens(cam.type))
    xmin, xmax, ymin, ymax = _window(cam, width, height)
    if cam.type == "ORTHO":
        proj = ortho(xmin, xmax, ymin, ymax, n, f)
    else:
        proj = frustum(xmin * n, xmax * n, ymin * n, ymax * n, n, f)
    return CameraMatrices(view, proj, cam.type == "ORTHO", n, f, **lens(cam.type))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """A Blender-style camera matrix_world at `eye` looking at `target` (-Z forward, +Y up)."""
    eye = np.asarray(eye, np.float64)
    fwd = np.asarray(target, np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    up = np.asarray(up, np.float64)
    if abs(np.dot(fwd, up)) > 0.999:
        up = np.array([0.0, 1.0, 0.0]) if abs(fwd[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(fwd, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, -fwd, eye
    return m


def frame_bounds(lo, hi, direction=(0.55, -1.0, 0.45), lens=50.0, sensor=36.0, width=256, height=256,
                 margin=1.08) -> Camera:
    """A perspective camera that frames the box [lo, hi] from `direction`, clip range around it."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
    d = np.asarray(direction, np.float64)
    d /= np.linalg.norm(d)
    half = 0.5 * sensor / lens * min(width, height) / max(width, height)
    dist = radius * margin / np.sin(np.arctan(half))
    eye = centre - d * dist
    return Camera(type="PERSP", matrix_world=look_at(eye, centre), lens=lens, sensor_width=sensor,
                  sensor_fit="AUTO", clip_start=max(dist - radius * 1.5, dist * 1e-3),
                  clip_end=dist + radius * 1.5)
