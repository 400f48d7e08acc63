"""Cameras with Blender's conventions (docs/math.md section 9): the camera, its panorama and its
depth of field as plain data, and the matrices the kernels take.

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

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .checks import (
    SceneError,
    check_choice,
    check_int,
    check_matrix4,
    check_number,
    check_positive,
    fmt_value,
    orthonormalize,
)

CAMERA_TYPES = ("PERSP", "ORTHO", "PANO", "MATRIX")
SENSOR_FITS = ("AUTO", "HORIZONTAL", "VERTICAL")


# Blender's panoramic projections (Camera.panorama_type); a type's index is its id in the kernels
PANORAMA_TYPES = ("EQUIRECTANGULAR", "EQUIANGULAR_CUBEMAP_FACE", "MIRRORBALL", "FISHEYE_EQUIDISTANT",
                  "FISHEYE_EQUISOLID", "FISHEYE_LENS_POLYNOMIAL", "CENTRAL_CYLINDRICAL")


@dataclass
class Panorama:
    """A panoramic camera's projection, with Blender's names, units (radians, millimetres) and
    defaults (docs/math.md section 9.1)."""

    type: str = "FISHEYE_EQUISOLID"
    fisheye_fov: float = math.pi
    fisheye_lens: float = 10.5
    latitude_min: float = -0.5 * math.pi
    latitude_max: float = 0.5 * math.pi
    longitude_min: float = -math.pi
    longitude_max: float = math.pi
    fisheye_polynomial_k0: float = -1.1735143712967577e-05
    fisheye_polynomial_k1: float = -0.019988736426830292
    fisheye_polynomial_k2: float = -3.3769246634172345e-06
    fisheye_polynomial_k3: float = 3.099018106350757e-08
    fisheye_polynomial_k4: float = -2.6077341170797503e-11
    central_cylindrical_range_u_min: float = -math.pi
    central_cylindrical_range_u_max: float = math.pi
    central_cylindrical_range_v_min: float = -1.0
    central_cylindrical_range_v_max: float = 1.0
    central_cylindrical_radius: float = 1.0

    def validate(self, path: str) -> None:
        check_choice(f"{path}.type", self.type, PANORAMA_TYPES)
        for name in self.__dataclass_fields__:
            if name != "type":
                setattr(self, name, check_number(f"{path}.{name}", getattr(self, name)))
        for name in ("fisheye_fov", "fisheye_lens", "central_cylindrical_radius"):
            check_positive(f"{path}.{name}", getattr(self, name))
        if self.type == "FISHEYE_LENS_POLYNOMIAL" and self.fisheye_polynomial_k1 == 0.0:
            raise SceneError(f"{path}.fisheye_polynomial_k1: must not be 0 (the lens maps no radius to an angle)")


@dataclass
class DepthOfField:
    """A thin lens as Cycles has it: the aperture's f-stop (with the camera's lens; an
    orthographic camera's aperture is 1 / (2 fstop) scene units across), the distance in focus,
    and the aperture's blades (fewer than 3: a disc), their rotation (radians) and the
    anamorphic ratio (docs/math.md section 9.2)."""

    focus_distance: float = 10.0
    aperture_fstop: float = 2.8
    aperture_blades: int = 0
    aperture_rotation: float = 0.0
    aperture_ratio: float = 1.0

    def validate(self, path: str) -> None:
        self.focus_distance = check_number(f"{path}.focus_distance", self.focus_distance)
        if self.focus_distance < 0.0:
            raise SceneError(f"{path}.focus_distance: must be >= 0, got {fmt_value(self.focus_distance)}")
        self.aperture_fstop = check_positive(f"{path}.aperture_fstop", self.aperture_fstop)
        self.aperture_blades = check_int(f"{path}.aperture_blades", self.aperture_blades, 0, 16)
        self.aperture_rotation = check_number(f"{path}.aperture_rotation", self.aperture_rotation)
        self.aperture_ratio = check_positive(f"{path}.aperture_ratio", self.aperture_ratio)

    def aperture_radius(self, camera_type: str, lens: float) -> float:
        """The aperture's radius in scene units, as Cycles computes it (lens in millimetres)."""
        fstop = max(self.aperture_fstop, 1e-5)
        return 1.0 / (2.0 * fstop) if camera_type == "ORTHO" else lens * 1e-3 / (2.0 * fstop)


@dataclass
class Camera:
    """Blender's camera conventions (docs/math.md section 9)."""

    type: str = "PERSP"
    matrix_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    lens: float = 50.0
    sensor_width: float = 36.0
    sensor_height: float = 24.0
    sensor_fit: str = "AUTO"
    shift_x: float = 0.0
    shift_y: float = 0.0
    ortho_scale: float = 6.0
    clip_start: float = 0.1
    clip_end: float = 100.0
    # type MATRIX: a 3D viewport's region_3d.view_matrix and window_matrix.
    view_matrix: np.ndarray | None = None
    projection_matrix: np.ndarray | None = None
    # type PANO: the projection (a default Panorama when None)
    panorama: Panorama | None = None
    # depth of field (None: a pinhole)
    dof: DepthOfField | None = None
    # type PANO: the image's window in the panorama's [0, 1]^2 (left, right, bottom, top) in place
    # of the shift's: a 3D viewport looking through the camera sees this part of its frame
    view_window: tuple | None = None

    def copy(self) -> "Camera":
        """A copy that shares no array or part with this camera."""
        own = lambda m: None if m is None else np.array(m, dtype=np.float64)  # noqa: E731
        return replace(self, matrix_world=own(self.matrix_world), view_matrix=own(self.view_matrix),
                       projection_matrix=own(self.projection_matrix),
                       panorama=None if self.panorama is None else replace(self.panorama),
                       dof=None if self.dof is None else replace(self.dof))

    def validate(self, path: str = "camera") -> None:
        check_choice(f"{path}.type", self.type, CAMERA_TYPES)
        if self.type == "MATRIX":  # an orthographic viewport clips from behind the view origin
            self.clip_start = check_number(f"{path}.clip_start", self.clip_start)
        else:
            self.clip_start = check_positive(f"{path}.clip_start", self.clip_start)
        self.clip_end = check_number(f"{path}.clip_end", self.clip_end)
        if self.clip_end <= self.clip_start:
            raise SceneError(
                f"{path}.clip_end: must be greater than clip_start ({self.clip_start!r}), got {self.clip_end!r}"
            )
        if self.dof is not None:
            if not isinstance(self.dof, DepthOfField):
                raise SceneError(f"{path}.dof: expected a depth of field, got {fmt_value(self.dof)}")
            self.dof.validate(f"{path}.dof")
        if self.type == "MATRIX":
            if self.view_matrix is None or self.projection_matrix is None:
                raise SceneError(f"{path}: type MATRIX needs view_matrix and projection_matrix")
            self.view_matrix = check_matrix4(f"{path}.view_matrix", self.view_matrix)
            self.projection_matrix = check_matrix4(f"{path}.projection_matrix", self.projection_matrix)
            if abs(np.linalg.det(self.view_matrix[:3, :3])) < 1e-12:
                raise SceneError(f"{path}.view_matrix: is singular")
            if abs(np.linalg.det(self.projection_matrix)) < 1e-12:
                raise SceneError(f"{path}.projection_matrix: is singular")
            persp = abs(self.projection_matrix[3, 2]) > 1e-9
            if persp and self.clip_start <= 0:
                raise SceneError(f"{path}.clip_start: must be > 0 for a perspective view, got {self.clip_start!r}")
            return
        self.matrix_world = check_matrix4(f"{path}.matrix_world", self.matrix_world)
        orthonormalize(self.matrix_world, f"{path}.matrix_world")
        check_choice(f"{path}.sensor_fit", self.sensor_fit, SENSOR_FITS)
        self.shift_x = check_number(f"{path}.shift_x", self.shift_x)
        self.shift_y = check_number(f"{path}.shift_y", self.shift_y)
        if self.type in ("PERSP", "PANO"):  # (a panorama's aperture follows the lens, as in Cycles)
            self.lens = check_positive(f"{path}.lens", self.lens)
            self.sensor_width = check_positive(f"{path}.sensor_width", self.sensor_width)
            self.sensor_height = check_positive(f"{path}.sensor_height", self.sensor_height)
        else:
            self.ortho_scale = check_positive(f"{path}.ortho_scale", self.ortho_scale)
        if self.type == "PANO":
            if self.panorama is None:
                self.panorama = Panorama()
            if not isinstance(self.panorama, Panorama):
                raise SceneError(f"{path}.panorama: expected a panorama, got {fmt_value(self.panorama)}")
            self.panorama.validate(f"{path}.panorama")
            if self.view_window is not None:
                try:
                    win = tuple(check_number(f"{path}.view_window", v) for v in self.view_window)
                except TypeError:
                    win = ()
                if len(win) != 4 or not (win[0] < win[1] and win[2] < win[3]):
                    raise SceneError(f"{path}.view_window: expected left < right and bottom < top, "
                                     f"got {fmt_value(self.view_window)}")
                self.view_window = win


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
