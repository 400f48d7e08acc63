"""Scene model: plain data, no bpy, validated against docs/math.md section 8.

A `Scene` is the snapshot the add-on (or a JSON file) hands to the renderer: objects with a
point or polyline skeleton, the scene's deformation model and parameters, a camera with
Blender's conventions and the render settings. `Scene.validate()` checks every value, with
messages that name the offending field and value, and returns a `ValidScene`: the renderer's
input, a snapshot in plain arrays that later edits of the `Scene` do not reach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from itertools import chain
from operator import itemgetter

import numpy as np

# The scene's model names. A model's index here is its id in the kernels (kernels.data's
# DUAL_LAYER, SINGLE_LAYER, SCALED_SINGLE_LAYER) and in prepared frames.
MODELS = ("dual_layer", "single_layer", "single_layer_scaled")
MODEL_ID = {name: i for i, name in enumerate(MODELS)}
CAMERA_TYPES = ("PERSP", "ORTHO", "PANO", "MATRIX")
SENSOR_FITS = ("AUTO", "HORIZONTAL", "VERTICAL")
# Blender's panoramic projections (Camera.panorama_type); a type's index is its id in the kernels
PANORAMA_TYPES = ("EQUIRECTANGULAR", "EQUIANGULAR_CUBEMAP_FACE", "MIRRORBALL", "FISHEYE_EQUIDISTANT",
                  "FISHEYE_EQUISOLID", "FISHEYE_LENS_POLYNOMIAL", "CENTRAL_CYLINDRICAL")

LIGHT_TYPES = ("POINT", "SPOT", "SUN", "AREA")  # Blender's, numbered so for the kernels
AREA_SHAPES = ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")
LIGHTING_MODES = ("STUDIO", "SCENE")  # the fixed key and fill light, or the scene's lights and world
MAX_LIGHTS = 256  # each pixel sample evaluates every light


@dataclass(frozen=True)
class Parameter:
    """A model parameter's default and the range a user is offered (the add-on's properties read
    these). Validation enforces the mathematical limits of docs/math.md section 8; `minimum` is
    inside them."""

    default: float
    minimum: float
    soft_max: float
    maximum: float | None = None


PARAMETERS = {
    # deformation, the paper's values (docs/math.md section 8)
    "c": Parameter(0.4, 1e-4, 2.3),
    "m": Parameter(1.3, 1e-4, 2.3),
    "h": Parameter(0.5, 0.0, 3.0),
    "iso": Parameter(2.3, 1e-3, 10.0),
    "kappa": Parameter(0.5, 1e-3, 1.0),
    "a": Parameter(0.3, 0.0, 2.0),
    "w_ratio": Parameter(2.0, 0.01, 10.0),  # dual layer: w = w_ratio r0 of the deformed object
    # objects, as an artist sets them: the surface radius, and the dual layer's ratios k r0 and R / r0
    "radius": Parameter(0.5, 1e-4, 10.0),
    "stiffness": Parameter(2.5, 0.01, 3.0, maximum=3.0),
    "influence": Parameter(2.0, 1.01, 5.0),
}
# A JSON object with no size at all takes the paper's own (docs/math.md section 8).
DUAL_DEFAULT_RIGID_RADIUS = 5.0
SINGLE_DEFAULT_WIDTH = 1.0
# The dual layer's field decreases only while k (R - r0) <= 3 (docs/math.md section 2.1).
DUAL_SLOPE_LIMIT = 3.0
DEFAULT_COLOR = (0.8, 0.8, 0.8)

# Every number of a scene stays within +-MAX_MAGNITUDE, and every length within
# [MIN_LENGTH, MAX_MAGNITUDE]: the kernels work in float32 (docs/math.md section 10), where a
# squared distance must stay finite and a marching step must not round to zero.
MAX_MAGNITUDE = 1e12
MIN_LENGTH = 1e-6

MAX_RESOLUTION = 16384
MAX_PIXELS = 16384 * 16384 // 4
MAX_SAMPLES = 256
MAX_STEPS_PER_BLOB = 1e5  # lattice samples across the largest blob's diameter (see _check_step)
# the resolved object parameters, the columns of ValidScene.params
PARAM_COLUMNS = ("k", "r0", "support", "rho")


def dual_stiffness_limit(influence: float) -> float:
    """The largest k r0 whose field still decreases, for R = influence r0: 3 / (influence - 1)."""
    return DUAL_SLOPE_LIMIT / (influence - 1.0)


class SceneError(ValueError):
    """Invalid scene data. The message names the field and the offending value."""


def _object_path(i: int, obj) -> str:
    """How messages name object i: its index, and its name when it has one."""
    return f"objects[{i}]" + (f" ({printable(obj.name)})" if obj.name else "")


class _ObjectPath:
    """_object_path(i, obj), formatted only when a message needs it (validate() names every
    object it checks, and formatting 10 000 names it never shows costs milliseconds)."""

    __slots__ = ("i", "obj")

    def __init__(self, i: int, obj):
        self.i, self.obj = i, obj

    def __str__(self) -> str:
        return _object_path(self.i, self.obj)

    def __format__(self, spec: str) -> str:
        return format(str(self), spec)


_PARAM_KEYS = frozenset({"radius", "width", "stiffness", "rigid_radius", "influence_radius"})


def printable(text, limit: int = 80) -> str:
    """Text as messages show it: control characters (newlines, terminal escapes) escaped, and
    at most `limit` characters."""
    text = str(text)
    if text.isprintable() and len(text) <= limit:
        return text
    shown = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return shown if len(shown) <= limit else shown[:limit - 3] + "..."


def _fmt(value) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, np.ndarray):
        return np.array2string(value, precision=4, separator=", ")
    if isinstance(value, str):
        return repr(printable(value))
    return printable(repr(value))


def _is_number(value) -> bool:
    """A real number, not a bool and not a string that looks like one."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _finite(path: str, value) -> float:
    if not _is_number(value):
        raise SceneError(f"{path}: expected a number, got {_fmt(value)}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond float64
        raise SceneError(f"{path}: must be at most {MAX_MAGNITUDE:g} in magnitude") from None
    if not math.isfinite(v):
        raise SceneError(f"{path}: must be a finite number, got {_fmt(value)}")
    if abs(v) > MAX_MAGNITUDE:
        raise SceneError(f"{path}: must be at most {MAX_MAGNITUDE:g} in magnitude "
                         f"(the renderer works in single precision), got {_fmt(v)}")
    return v


def _positive(path: str, value) -> float:
    v = _finite(path, value)
    if v <= 0.0:
        raise SceneError(f"{path}: must be > 0, got {_fmt(v)}")
    return v


def _unit(path: str, value) -> float:
    """A number in [0, 1]."""
    v = _finite(path, value)
    if not 0.0 <= v <= 1.0:
        raise SceneError(f"{path}: must be between 0 and 1, got {_fmt(v)}")
    return v


def _flag(path: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise SceneError(f"{path}: expected true or false, got {_fmt(value)}")
    return bool(value)


def _rgb(path: str, value) -> tuple:
    """Three non-negative numbers (a linear colour, unbounded)."""
    try:
        if isinstance(value, (str, bytes)) or not all(_is_number(c) for c in value):
            raise TypeError
        col = tuple(float(c) for c in value)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{path}: expected [r, g, b], got {_fmt(value)}") from None
    if len(col) != 3 or not all(math.isfinite(c) and 0.0 <= c <= MAX_MAGNITUDE for c in col):
        raise SceneError(f"{path}: expected 3 non-negative numbers of at most {MAX_MAGNITUDE:g}, got {_fmt(col)}")
    return col


def _length(path: str, value) -> float:
    """A positive length: at least MIN_LENGTH, at most MAX_MAGNITUDE."""
    v = _positive(path, value)
    if v < MIN_LENGTH:
        raise SceneError(f"{path}: must be at least {MIN_LENGTH:g}, got {_fmt(v)}")
    return v


_LENGTH_KEYS = frozenset({"radius", "width", "rigid_radius", "influence_radius"})


def _param(path, key: str, value) -> float:
    """_length (or _positive, for the stiffness) of the object parameter `key`, the message's path
    formatted only on error."""
    if type(value) is float and MIN_LENGTH <= value <= MAX_MAGNITUDE:
        return value
    check = _length if key in _LENGTH_KEYS else _positive
    return check(f"{path}.params.{key}", value)


def _int_in(path: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, float)):
        raise SceneError(f"{path}: expected a whole number, got {_fmt(value)}")
    if isinstance(value, float) and (not math.isfinite(value) or value != int(value)):
        raise SceneError(f"{path}: expected a whole number, got {_fmt(value)}")
    v = int(value)
    if not lo <= v <= hi:
        raise SceneError(f"{path}: must be between {lo} and {hi}, got {v}")
    return v


def _choice(path: str, value, choices) -> str:
    if value not in choices:
        raise SceneError(f"{path}: must be one of {', '.join(choices)}, got {_fmt(value)}")
    return value


def _numbers(value) -> bool:
    """Whether nested lists (or an array) hold only real numbers (no bools, no strings)."""
    kind = np.asarray(value, dtype=object if isinstance(value, (list, tuple)) else None).dtype.kind
    if kind in "iuf":
        return True
    if kind != "O":
        return False
    flat = np.asarray(value, dtype=object).ravel()
    return all(_is_number(v) for v in flat)


def _matrix4(path: str, value) -> np.ndarray:
    try:
        if not _numbers(value):
            raise SceneError(f"{path}: expected 4 rows of 4 numbers")
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{path}: expected 4 rows of 4 numbers") from None
    if m.shape != (4, 4):
        raise SceneError(f"{path}: expected 4 rows of 4 numbers, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise SceneError(f"{path}: contains NaN or infinite values")
    if np.abs(m).max() > MAX_MAGNITUDE:
        raise SceneError(f"{path}: has an entry beyond {MAX_MAGNITUDE:g} (the renderer works in single precision)")
    return m


def orthonormalize(m: np.ndarray, path: str = "camera.matrix_world") -> np.ndarray:
    """Rigid part of a 4x4 transform (Blender ignores a camera's scale and shear)."""
    rot = m[:3, :3]
    if abs(np.linalg.det(rot)) < 1e-12 or np.min(np.linalg.norm(rot, axis=0)) < 1e-9:
        raise SceneError(f"{path}: the rotation part is singular (zero scale on some axis)")
    # Gram-Schmidt in Blender's priority: keep -Z (view axis) and +Y (up) as far as possible.
    z = rot[:, 2] / np.linalg.norm(rot[:, 2])
    y = rot[:, 1] - z * np.dot(z, rot[:, 1])
    ny = np.linalg.norm(y)
    if ny < 1e-9:
        raise SceneError(f"{path}: the Y and Z axes are parallel")
    y /= ny
    x = np.cross(y, z)
    if np.dot(x, rot[:, 0]) < 0.0:  # mirrored camera: keep a right-handed frame
        x = -x
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2] = x, y, z
    out[:3, 3] = m[:3, 3]
    return out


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
        _choice(f"{path}.type", self.type, PANORAMA_TYPES)
        for name in self.__dataclass_fields__:
            if name != "type":
                setattr(self, name, _finite(f"{path}.{name}", getattr(self, name)))
        for name in ("fisheye_fov", "fisheye_lens", "central_cylindrical_radius"):
            _positive(f"{path}.{name}", getattr(self, name))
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
        self.focus_distance = _finite(f"{path}.focus_distance", self.focus_distance)
        if self.focus_distance < 0.0:
            raise SceneError(f"{path}.focus_distance: must be >= 0, got {_fmt(self.focus_distance)}")
        self.aperture_fstop = _positive(f"{path}.aperture_fstop", self.aperture_fstop)
        self.aperture_blades = _int_in(f"{path}.aperture_blades", self.aperture_blades, 0, 16)
        self.aperture_rotation = _finite(f"{path}.aperture_rotation", self.aperture_rotation)
        self.aperture_ratio = _positive(f"{path}.aperture_ratio", self.aperture_ratio)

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
        _choice(f"{path}.type", self.type, CAMERA_TYPES)
        if self.type == "MATRIX":  # an orthographic viewport clips from behind the view origin
            self.clip_start = _finite(f"{path}.clip_start", self.clip_start)
        else:
            self.clip_start = _positive(f"{path}.clip_start", self.clip_start)
        self.clip_end = _finite(f"{path}.clip_end", self.clip_end)
        if self.clip_end <= self.clip_start:
            raise SceneError(
                f"{path}.clip_end: must be greater than clip_start ({self.clip_start!r}), got {self.clip_end!r}"
            )
        if self.dof is not None:
            if not isinstance(self.dof, DepthOfField):
                raise SceneError(f"{path}.dof: expected a depth of field, got {_fmt(self.dof)}")
            self.dof.validate(f"{path}.dof")
        if self.type == "MATRIX":
            if self.view_matrix is None or self.projection_matrix is None:
                raise SceneError(f"{path}: type MATRIX needs view_matrix and projection_matrix")
            self.view_matrix = _matrix4(f"{path}.view_matrix", self.view_matrix)
            self.projection_matrix = _matrix4(f"{path}.projection_matrix", self.projection_matrix)
            if abs(np.linalg.det(self.view_matrix[:3, :3])) < 1e-12:
                raise SceneError(f"{path}.view_matrix: is singular")
            if abs(np.linalg.det(self.projection_matrix)) < 1e-12:
                raise SceneError(f"{path}.projection_matrix: is singular")
            persp = abs(self.projection_matrix[3, 2]) > 1e-9
            if persp and self.clip_start <= 0:
                raise SceneError(f"{path}.clip_start: must be > 0 for a perspective view, got {self.clip_start!r}")
            return
        self.matrix_world = _matrix4(f"{path}.matrix_world", self.matrix_world)
        orthonormalize(self.matrix_world, f"{path}.matrix_world")
        _choice(f"{path}.sensor_fit", self.sensor_fit, SENSOR_FITS)
        self.shift_x = _finite(f"{path}.shift_x", self.shift_x)
        self.shift_y = _finite(f"{path}.shift_y", self.shift_y)
        if self.type in ("PERSP", "PANO"):  # (a panorama's aperture follows the lens, as in Cycles)
            self.lens = _positive(f"{path}.lens", self.lens)
            self.sensor_width = _positive(f"{path}.sensor_width", self.sensor_width)
            self.sensor_height = _positive(f"{path}.sensor_height", self.sensor_height)
        else:
            self.ortho_scale = _positive(f"{path}.ortho_scale", self.ortho_scale)
        if self.type == "PANO":
            if self.panorama is None:
                self.panorama = Panorama()
            if not isinstance(self.panorama, Panorama):
                raise SceneError(f"{path}.panorama: expected a panorama, got {_fmt(self.panorama)}")
            self.panorama.validate(f"{path}.panorama")
            if self.view_window is not None:
                try:
                    win = tuple(_finite(f"{path}.view_window", v) for v in self.view_window)
                except TypeError:
                    win = ()
                if len(win) != 4 or not (win[0] < win[1] and win[2] < win[3]):
                    raise SceneError(f"{path}.view_window: expected left < right and bottom < top, "
                                     f"got {_fmt(self.view_window)}")
                self.view_window = win


@dataclass
class BlobObject:
    """One skeleton: a point (one point) or a polyline (two or more, open or closed).

    `params` holds the model's object parameters under the JSON names: `width` (single
    layers) or `stiffness`, `rigid_radius`, `influence_radius` (dual layer); `radius`, the
    surface radius, may stand for all of them (the ratios of docs/math.md section 8). Omitted
    values take the paper's defaults.
    """

    name: str
    points: np.ndarray
    cyclic: bool = False
    params: dict = field(default_factory=dict)
    color: tuple = DEFAULT_COLOR
    pass_index: int = 0
    holdout: bool = False  # hides what is behind it, and adds no colour or alpha (Blender's holdout)
    # a factor on the surface radius at each point, linear along each segment (a tapered line,
    # docs/math.md 1.1); None: 1 everywhere
    widths: np.ndarray | None = None
    # the surface's material (lit by the scene's lights, docs/math.md 12): `color` is its base
    # colour; Blender's Principled BSDF roughness, metallic, IOR and Specular IOR Level (0: no
    # specular layer, 0.5: the IOR's own reflectance)
    roughness: float = 0.5
    metallic: float = 0.0
    ior: float = 1.5
    specular: float = 0.5

    def validate(self, path: str) -> None:
        pts = self.points
        if not (type(pts) is np.ndarray and pts.dtype == np.float64 and pts.ndim == 2 and pts.shape[1] == 3
                and len(pts) >= 1):  # else: what validate() has not yet made of them
            self._validate_points(path)
        if self.widths is not None:
            self._validate_widths(path)
        col = self.color
        if not (type(col) is tuple and len(col) == 3 and type(col[0]) is float and type(col[1]) is float
                and type(col[2]) is float and 0.0 <= col[0] <= MAX_MAGNITUDE and 0.0 <= col[1] <= MAX_MAGNITUDE
                and 0.0 <= col[2] <= MAX_MAGNITUDE):  # else: not yet three floats in range
            self._validate_color(path)
        self.cyclic = bool(self.cyclic)
        if not isinstance(self.holdout, (bool, np.bool_)):
            raise SceneError(f"{path}.holdout: expected true or false, got {_fmt(self.holdout)}")
        if self.pass_index != 0:
            self.pass_index = _int_in(f"{path}.pass_index", self.pass_index, 0, 2**31 - 1)
        if not (type(self.roughness) is float and 0.0 <= self.roughness <= 1.0 and type(self.metallic) is float
                and 0.0 <= self.metallic <= 1.0 and self.ior == 1.5 and self.specular == 0.5):
            self._validate_material(path)

    def _validate_material(self, path) -> None:
        self.roughness = _unit(f"{path}.roughness", self.roughness)
        self.metallic = _unit(f"{path}.metallic", self.metallic)
        self.ior = _finite(f"{path}.ior", self.ior)
        if not 1.0 <= self.ior <= 1000.0:
            raise SceneError(f"{path}.ior: must be between 1 and 1000, got {_fmt(self.ior)}")
        self.specular = _finite(f"{path}.specular", self.specular)
        if not 0.0 <= self.specular <= MAX_MAGNITUDE:
            raise SceneError(f"{path}.specular: must be >= 0, got {_fmt(self.specular)}")

    def _validate_points(self, path) -> None:
        if isinstance(self.points, (list, tuple)):
            if not self.points:
                raise SceneError(f"{path}.points: needs at least one point")
            for n, q in enumerate(self.points):
                if not (isinstance(q, (list, tuple, np.ndarray)) and len(q) == 3):
                    raise SceneError(f"{path}.points[{n}]: every point needs exactly 3 coordinates, got {_fmt(q)}")
        try:
            if not _numbers(self.points):
                raise SceneError(f"{path}.points: expected a list of [x, y, z] points of numbers")
            pts = np.asarray(self.points, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise SceneError(f"{path}.points: expected a list of [x, y, z] points") from None
        if pts.ndim != 2 or pts.shape[0] < 1 or pts.shape[1] != 3:
            raise SceneError(f"{path}.points: every point needs exactly 3 coordinates, got shape {pts.shape}")
        self.points = pts  # finiteness: checked for all objects at once by Scene.validate

    def _validate_widths(self, path) -> None:
        try:
            w = np.array(self.widths, dtype=np.float64) if _numbers(self.widths) else None
        except (TypeError, ValueError, OverflowError):
            w = None
        if w is None or w.shape != (len(self.points),):
            raise SceneError(f"{path}.widths: expected one number per point ({len(self.points)}), "
                             f"got {_fmt(self.widths)}")
        if not np.all(np.isfinite(w)) or w.min() < MIN_WIDTH or w.max() > MAX_WIDTH:
            bad = w[~(np.isfinite(w) & (w >= MIN_WIDTH) & (w <= MAX_WIDTH))][0]
            raise SceneError(f"{path}.widths: each must be between {MIN_WIDTH:g} and {MAX_WIDTH:g}, "
                             f"got {_fmt(float(bad))}")
        self.widths = w

    def _validate_color(self, path) -> None:
        try:
            if isinstance(self.color, (str, bytes)) or not all(_is_number(c) for c in self.color):
                raise TypeError
            col = tuple(float(c) for c in self.color)
        except (TypeError, ValueError, OverflowError):
            raise SceneError(f"{path}.color: expected [r, g, b], got {_fmt(self.color)}") from None
        if len(col) not in (3, 4) or not all(math.isfinite(c) and 0.0 <= c <= MAX_MAGNITUDE for c in col):
            raise SceneError(f"{path}.color: expected 3 non-negative numbers of at most {MAX_MAGNITUDE:g}, "
                             f"got {_fmt(col)}")
        self.color = col[:3]

    def check_finite(self, path: str) -> None:
        if not np.all(np.isfinite(self.points)):
            raise SceneError(f"{path}.points: contains NaN or infinite coordinates")
        if np.abs(self.points).max() > MAX_MAGNITUDE:
            raise SceneError(f"{path}.points: has a coordinate beyond {MAX_MAGNITUDE:g} "
                             "(the renderer works in single precision)")
        if not isinstance(self.params, dict):
            raise SceneError(f"{path}.params: expected an object, got {_fmt(self.params)}")

    def field_params(self, model: str, iso: float, path: str = "object") -> dict:
        """Resolved, validated object parameters for `model` (docs/math.md sections 2 and 8)."""
        p = self.params
        if not isinstance(p, dict):
            raise SceneError(f"{path}.params: expected an object, got {_fmt(p)}")
        known = _PARAM_KEYS
        unknown = p.keys() - known
        if unknown:
            raise SceneError(f"{path}.params: unknown key {sorted(unknown)[0]!r} (known: {', '.join(sorted(known))})")
        if model == "dual_layer":
            if "rigid_radius" in p:
                r0 = _param(path, "rigid_radius", p["rigid_radius"])
            elif "radius" in p:
                r0 = _param(path, "radius", p["radius"])
            else:
                r0 = DUAL_DEFAULT_RIGID_RADIUS
            k = _param(path, "stiffness", p.get("stiffness", PARAMETERS["stiffness"].default / r0))
            big_r = _param(path, "influence_radius", p.get("influence_radius", PARAMETERS["influence"].default * r0))
            if big_r <= r0:
                raise SceneError(f"{path}.params.influence_radius: must be greater than rigid_radius ({r0!r}), "
                                 f"got {big_r!r}")
            if k * (big_r - r0) > DUAL_SLOPE_LIMIT + 1e-9:
                raise SceneError(
                    f"{path}.params.stiffness: stiffness * (influence_radius - rigid_radius) "
                    f"must be <= {DUAL_SLOPE_LIMIT:g} "
                    f"(the field would dip below 0), got {k!r} * ({big_r!r} - {r0!r}) = {k * (big_r - r0)!r}"
                )
            return {"k": k, "r0": r0, "R": big_r, "rho": r0, "support": big_r}
        if "width" in p:
            k = _param(path, "width", p["width"])
        elif "radius" in p:
            k = _param(path, "radius", p["radius"]) * (iso + 1.0)
        else:
            k = SINGLE_DEFAULT_WIDTH
        return {"k": k, "r0": 0.0, "R": k, "rho": k / (iso + 1.0), "support": k}


@dataclass
class PointBlobs:
    """Many point skeletons as arrays (a particle system's blobs): blob k at `centres[k]` with
    surface radius `radii[k]`, named "name [id]" (its id, else k), all alike otherwise: one colour, material, pass
    index and holdout, and for the dual layer one stiffness (k r0) and influence (R / r0). The
    scene takes them after its `objects`, as if each were a BlobObject of one point."""

    name: str
    centres: np.ndarray
    radii: np.ndarray
    color: tuple = DEFAULT_COLOR
    pass_index: int = 0
    holdout: bool = False
    roughness: float = 0.5
    metallic: float = 0.0
    ior: float = 1.5
    specular: float = 0.5
    stiffness: float = PARAMETERS["stiffness"].default
    influence: float = PARAMETERS["influence"].default
    # what each blob is in its source (a particle's index), so that a motion blur step finds the
    # same blob among its own; None: the rows themselves
    ids: np.ndarray | None = None

    def validate(self, path: str, model: str) -> None:
        try:
            c = np.array(self.centres, dtype=np.float64) if _numbers(self.centres) else None
            r = np.array(self.radii, dtype=np.float64).ravel() if _numbers(self.radii) else None
        except (TypeError, ValueError, OverflowError):
            c = r = None
        if c is None or c.ndim != 2 or c.shape[1] != 3:
            raise SceneError(f"{path}.centres: expected rows of x, y, z")
        if r is None or len(r) != len(c):
            raise SceneError(f"{path}.radii: expected one radius per centre ({len(c)})")
        if not np.all(np.isfinite(c)) or (len(c) and np.abs(c).max() > MAX_MAGNITUDE):
            k = int(np.flatnonzero(~(np.isfinite(c) & (np.abs(c) <= MAX_MAGNITUDE)).any(axis=1))[0])
            raise SceneError(f"{path}.centres[{k}]: must be finite numbers of at most {MAX_MAGNITUDE:g} in magnitude")
        bad = ~(np.isfinite(r) & (r >= MIN_LENGTH) & (r <= MAX_MAGNITUDE))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise SceneError(f"{path}.radii[{k}]: must be between {MIN_LENGTH:g} and {MAX_MAGNITUDE:g}, "
                             f"got {_fmt(float(r[k]))}")
        self.centres, self.radii = c, r
        if self.ids is not None:
            ids = np.asarray(self.ids)
            if ids.shape != (len(c),) or ids.dtype.kind not in "iu":
                raise SceneError(f"{path}.ids: expected one whole number per centre ({len(c)})")
            self.ids = ids
        one = BlobObject(self.name, c[:1] if len(c) else np.zeros((1, 3)), color=self.color,
                         pass_index=self.pass_index, holdout=self.holdout, roughness=self.roughness,
                         metallic=self.metallic, ior=self.ior, specular=self.specular)
        one.validate(path)  # the shared settings, as an object's
        self.color, self.pass_index, self.holdout = one.color, one.pass_index, bool(one.holdout)
        self.roughness, self.metallic, self.ior, self.specular = one.roughness, one.metallic, one.ior, one.specular
        if model == "dual_layer":
            self.stiffness = _positive(f"{path}.stiffness", self.stiffness)
            self.influence = _finite(f"{path}.influence", self.influence)
            if not self.influence > 1.0:
                raise SceneError(f"{path}.influence: must be greater than 1, got {_fmt(self.influence)}")
            if self.stiffness * (self.influence - 1.0) > DUAL_SLOPE_LIMIT + 1e-9:
                raise SceneError(f"{path}.stiffness: stiffness * (influence - 1) must be <= {DUAL_SLOPE_LIMIT:g}, "
                                 f"got {_fmt(self.stiffness)}")

    def columns(self, model: str, iso: float) -> np.ndarray:
        """(K, 4) the objects' PARAM_COLUMNS, as BlobObject.field_params resolves a blob of
        surface radius r (surface_radius_params)."""
        r = self.radii
        if model == "dual_layer":
            return np.column_stack([self.stiffness / r, r, self.influence * r, r])
        k = r * (iso + 1.0)
        return np.column_stack([k, np.zeros_like(k), k, k / (iso + 1.0)])


@dataclass
class Deformation:
    c: float = PARAMETERS["c"].default
    m: float = PARAMETERS["m"].default
    h: float = PARAMETERS["h"].default
    iso: float = PARAMETERS["iso"].default
    kappa: float = PARAMETERS["kappa"].default
    w: float | None = None  # dual layer bulge width; None: w_ratio * r0 of the deformed object
    a: float = PARAMETERS["a"].default
    w_ratio: float = PARAMETERS["w_ratio"].default
    preserve_volume: bool = False  # scale each blob's bulges so that it keeps its rest volume (docs/math.md 4.6)

    def validate(self, model: str, path: str = "deformation") -> None:
        self.c = _finite(f"{path}.c", self.c)
        self.m = _finite(f"{path}.m", self.m)
        self.h = _finite(f"{path}.h", self.h)
        self.iso = _finite(f"{path}.iso", self.iso)
        self.kappa = _positive(f"{path}.kappa", self.kappa)
        self.a = _finite(f"{path}.a", self.a)
        if self.w is not None:
            self.w = _positive(f"{path}.w", self.w)
        self.w_ratio = _positive(f"{path}.w_ratio", self.w_ratio)
        if not isinstance(self.preserve_volume, (bool, np.bool_)):
            raise SceneError(f"{path}.preserve_volume: expected true or false, got {_fmt(self.preserve_volume)}")
        if self.a < 0:
            raise SceneError(f"{path}.a: must be >= 0, got {self.a!r}")
        if model == "dual_layer":
            return
        if self.h < 0:
            raise SceneError(f"{path}.h: must be >= 0, got {self.h!r}")
        if not self.c > 0:
            raise SceneError(f"{path}.c: must be > 0, got {self.c!r}")
        if not self.m > self.c:
            raise SceneError(f"{path}.m: must be greater than c ({self.c!r}), got {self.m!r}")
        if not self.iso > self.m:
            raise SceneError(f"{path}.iso: must be greater than m ({self.m!r}), got {self.iso!r}")


@dataclass
class Light:
    """A Blender light as Cycles lights with it (docs/math.md 12.1): its type, where it is and
    which way it faces (matrix_world: position, emission along -Z, an area light's size along X
    and Y times the object's scale), and its power: `color` times `energy`, in watts (a sun: its
    strength, irradiance in W/m^2). A point or spot light is a sphere of `radius` (seen as a disc
    facing the lit point with Blender's Soft Falloff), a spot a cone of `spot_size` (full angle)
    softened over `spot_blend`, a sun a cone of directions `angle` across, an area light a one-sided
    square, rectangle, disc or ellipse of `size` (and `size_y`) whose power `normalize` spreads
    over its area (else `energy` is per square metre). `cast_shadow`: Blender's Cast Shadow;
    `diffuse`, `specular`: the light object's Diffuse and Glossy ray visibility."""

    name: str = "Light"
    type: str = "POINT"
    matrix_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    color: tuple = (1.0, 1.0, 1.0)
    energy: float = 10.0
    radius: float = 0.1
    soft_falloff: bool = True
    spot_size: float = math.radians(45.0)
    spot_blend: float = 0.15
    angle: float = math.radians(0.526)
    shape: str = "SQUARE"
    size: float = 0.25
    size_y: float = 0.25
    normalize: bool = True
    cast_shadow: bool = True
    diffuse: bool = True
    specular: bool = True

    def validate(self, path: str) -> None:
        if not isinstance(self.name, str):
            raise SceneError(f"{path}.name: expected a string, got {_fmt(self.name)}")
        _choice(f"{path}.type", self.type, LIGHT_TYPES)
        self.matrix_world = _matrix4(f"{path}.matrix_world", self.matrix_world)
        self.color = _rgb(f"{path}.color", self.color)
        self.energy = _finite(f"{path}.energy", self.energy)
        if self.energy < 0.0:
            raise SceneError(f"{path}.energy: must be >= 0, got {_fmt(self.energy)}")
        self.radius = _finite(f"{path}.radius", self.radius)
        if self.radius < 0.0:
            raise SceneError(f"{path}.radius: must be >= 0, got {_fmt(self.radius)}")
        self.spot_size = _finite(f"{path}.spot_size", self.spot_size)
        if not 0.0 < self.spot_size <= math.pi:
            raise SceneError(f"{path}.spot_size: must be more than 0 and at most pi (180 degrees), "
                             f"got {_fmt(self.spot_size)}")
        self.spot_blend = _unit(f"{path}.spot_blend", self.spot_blend)
        self.angle = _finite(f"{path}.angle", self.angle)
        if not 0.0 <= self.angle <= math.pi:
            raise SceneError(f"{path}.angle: must be between 0 and pi (180 degrees), got {_fmt(self.angle)}")
        _choice(f"{path}.shape", self.shape, AREA_SHAPES)
        self.size = _finite(f"{path}.size", self.size)
        self.size_y = _finite(f"{path}.size_y", self.size_y)
        if self.size < 0.0 or self.size_y < 0.0:
            raise SceneError(f"{path}.size: must be >= 0, got {_fmt(min(self.size, self.size_y))}")
        for name in ("soft_falloff", "normalize", "cast_shadow", "diffuse", "specular"):
            setattr(self, name, _flag(f"{path}.{name}", getattr(self, name)))

    def copy(self) -> "Light":
        return replace(self, matrix_world=np.array(self.matrix_world))


@dataclass
class World:
    """The world as a uniform environment (docs/math.md 12.3): its colour times its strength,
    lighting the blobs from every direction, shadowed by the blobs when `occlusion` is on (one
    ambient occlusion ray per sample)."""

    color: tuple = (0.0, 0.0, 0.0)
    occlusion: bool = True

    def validate(self, path: str = "world") -> None:
        self.color = _rgb(f"{path}.color", self.color)
        self.occlusion = _flag(f"{path}.occlusion", self.occlusion)


@dataclass
class RenderSettings:
    width: int = 256
    height: int = 256
    samples: int = 4
    step: float | None = None  # docs/math.md section 6: default min rho / 8
    tol: float | None = None  # docs/math.md section 6: default min rho * 1e-4

    def marching_step(self, rho_min: float) -> float:
        """dt: `step`, or the default of docs/math.md section 6 for a smallest radius rho_min."""
        return self.step if self.step is not None else rho_min / 8.0

    def bisection_tol(self, rho_min: float) -> float:
        """tol: `tol`, or the default of docs/math.md section 6 for a smallest radius rho_min."""
        return self.tol if self.tol is not None else rho_min * 1e-4

    def validate(self, path: str = "render") -> None:
        self.width = _int_in(f"{path}.width", self.width, 1, MAX_RESOLUTION)
        self.height = _int_in(f"{path}.height", self.height, 1, MAX_RESOLUTION)
        if self.width * self.height > MAX_PIXELS:
            raise SceneError(f"{path}: {self.width}x{self.height} is more than {MAX_PIXELS} pixels")
        self.samples = _int_in(f"{path}.samples", self.samples, 1, MAX_SAMPLES)
        if self.step is not None:
            self.step = _positive(f"{path}.step", self.step)  # bounded by _check_step
        if self.tol is not None:
            self.tol = _positive(f"{path}.tol", self.tol)


MIN_WIDTH, MAX_WIDTH = 1e-3, 1e3  # a tapered line's width factors (BlobObject.widths)
SHUTTER_POSITIONS = ("START", "CENTER", "END")
MAX_MOTION_STEPS = 64  # time samples of one frame's motion blur (each its own collision state)


def shutter_times(shutter: float, position: str = "CENTER", curve=None, steps: int = 1) -> list:
    """The times, in frames from the frame's own, at which `steps` samples of the shutter are
    taken (docs/math.md 9.3): stratified over the shutter's opening, which Blender's shutter curve
    (values over the shutter's [0, 1], evenly spaced; None: open all along) weights, and where
    the shutter opens at the frame (START), around it (CENTER) or up to it (END)."""
    _choice("render.motion_blur_position", position, SHUTTER_POSITIONS)
    shutter = _positive("render.motion_blur_shutter", shutter)
    n = max(1, int(steps))
    u = (np.arange(n) + 0.5) / n
    if curve is not None and len(curve) >= 2:
        w = np.clip(np.asarray(curve, np.float64), 0.0, None)
        x = np.linspace(0.0, 1.0, len(w))
        cdf = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(x))])
        if cdf[-1] > 0:
            # the inverse of the piecewise-linear weight's integral (linear between the knots)
            u = np.interp(u * cdf[-1], cdf, x)
    start = {"START": 0.0, "CENTER": -0.5 * shutter, "END": -shutter}[position]
    return (start + shutter * u).tolist()


@dataclass
class MotionStep:
    """The skeletons at one time sample of the shutter (motion blur, docs/math.md 9.3): every
    object's points there, in the scene's layout (object after object, as many points each), and
    the camera's matrix_world then (None: the frame's)."""

    time: float
    points: np.ndarray
    camera_matrix: np.ndarray | None = None


@dataclass
class Scene:
    model: str = "single_layer_scaled"
    deformation: Deformation = field(default_factory=Deformation)
    camera: Camera = field(default_factory=Camera)
    render: RenderSettings = field(default_factory=RenderSettings)
    objects: list = field(default_factory=list)
    # motion blur: the skeletons at the shutter's time samples, each sample of a pixel taking one
    # (empty: no motion blur)
    motion: list = field(default_factory=list)
    # STUDIO: the fixed key and fill light; SCENE: `lights` and `world` (docs/math.md 12)
    lighting: str = "STUDIO"
    lights: list = field(default_factory=list)
    world: World = field(default_factory=World)
    # point skeletons in bulk (particles), after `objects`
    point_blobs: list = field(default_factory=list)

    def validate(self) -> "ValidScene":
        """Check every value (SceneError names the first bad one) and return the snapshot the
        renderer takes. Values are normalised in place (lists become arrays, and so on)."""
        _choice("model", self.model, MODELS)
        self.deformation.validate(self.model)
        self.camera.validate()
        self.render.validate()
        params = []
        for i, obj in enumerate(self.objects):
            path = _ObjectPath(i, obj)
            obj.validate(path)
            params.append(obj.field_params(self.model, self.deformation.iso, path))
        n = len(self.objects)
        points = np.concatenate([o.points for o in self.objects]) if n else np.zeros((0, 3))
        if not (np.all(np.isfinite(points)) and (not len(points) or np.abs(points).max() <= MAX_MAGNITUDE)):
            for i, obj in enumerate(self.objects):  # name the first offending object
                obj.check_finite(_object_path(i, obj))
        _check_camera_precision(self.camera, self.render.width, self.render.height)
        names = tuple(o.name for o in self.objects)
        columns = _rows((itemgetter(*PARAM_COLUMNS)(p) for p in params), len(PARAM_COLUMNS), n)
        widths = None
        if any(o.widths is not None for o in self.objects):
            widths = np.concatenate([o.widths if o.widths is not None else np.ones(len(o.points))
                                     for o in self.objects])
            widths = None if np.all(widths == 1.0) else _frozen(widths)
        thin, thick = _radius_range(columns[:, 3], widths, self.objects)
        _choice("lighting", self.lighting, LIGHTING_MODES)
        if not isinstance(self.lights, (list, tuple)):
            raise SceneError(f"lights: expected a list, got {_fmt(self.lights)}")
        if len(self.lights) > MAX_LIGHTS:
            raise SceneError(f"lights: at most {MAX_LIGHTS} lights, got {len(self.lights)}")
        for i, light in enumerate(self.lights):
            if not isinstance(light, Light):
                raise SceneError(f"lights[{i}]: expected a light, got {_fmt(light)}")
            light.validate(f"lights[{i}]")
        if not isinstance(self.world, World):
            raise SceneError(f"world: expected a world, got {_fmt(self.world)}")
        self.world.validate()
        material = _rows(((o.roughness, o.metallic, o.ior, o.specular) for o in self.objects), 4, n)
        arrays = {"point_counts": np.fromiter(map(len, (o.points for o in self.objects)), np.int64, n),
                  "cyclic": np.fromiter((o.cyclic for o in self.objects), bool, n),
                  "color": _rows((o.color for o in self.objects), 3, n),
                  "pass_index": np.fromiter((o.pass_index for o in self.objects), np.int64, n),
                  "holdout": np.fromiter((o.holdout for o in self.objects), bool, n),
                  "material": material, "params": columns, "points": points}
        if self.point_blobs:
            names, widths, arrays, thin, thick = self._with_point_blobs(names, widths, arrays, thin, thick)
        _check_step(self.render, thin, thick, names)
        motion = _valid_motion(self.motion, arrays["points"], self.camera)
        return ValidScene(motion=motion, widths=widths, lighting=self.lighting,
            lights=tuple(light.copy() for light in self.lights), world=replace(self.world),
            model=self.model, deformation=replace(self.deformation), camera=self.camera.copy(),
            render=replace(self.render), names=names, **{k: _frozen(v) for k, v in arrays.items()})

    def _with_point_blobs(self, names, widths, arrays, thin, thick):
        """The scene's arrays, names and radius ranges with its point_blobs after its objects,
        checked as the objects are."""
        groups = self.point_blobs
        if not isinstance(groups, (list, tuple)) or not all(isinstance(g, PointBlobs) for g in groups):
            raise SceneError("point_blobs: expected a list of point blobs")
        parts = {k: [v] for k, v in arrays.items()}
        names = list(names)
        iso = self.deformation.iso
        for i, g in enumerate(self.point_blobs):
            g.validate(f"point_blobs[{i}] ({printable(g.name)})", self.model)
            k = len(g.centres)
            names += [f"{g.name} [{j}]" for j in (range(k) if g.ids is None else g.ids.tolist())]
            cols = g.columns(self.model, iso)
            for key, value in (("point_counts", np.ones(k, np.int64)), ("cyclic", np.zeros(k, bool)),
                               ("color", np.tile(np.asarray(g.color, np.float64), (k, 1))),
                               ("pass_index", np.full(k, g.pass_index, np.int64)), ("holdout", np.full(k, g.holdout)),
                               ("material", np.tile([g.roughness, g.metallic, g.ior, g.specular], (k, 1))),
                               ("params", cols), ("points", g.centres)):
                parts[key].append(value)
            thin = np.r_[thin, cols[:, 3]]
            thick = np.r_[thick, cols[:, 3]]
        names = tuple(names)
        if widths is not None:
            widths = np.r_[widths, np.ones(len(names) - len(self.objects))]
        return names, widths, {k: np.concatenate(v) for k, v in parts.items()}, thin, thick


def _valid_motion(steps, points: np.ndarray, camera: Camera) -> tuple:
    """The motion steps checked against the frame's points: as many, finite, and the camera's
    matrices rigid enough to orthonormalise."""
    if not isinstance(steps, (list, tuple)):
        raise SceneError(f"motion: expected a list of time steps, got {_fmt(steps)}")
    if len(steps) > MAX_MOTION_STEPS:
        raise SceneError(f"motion: at most {MAX_MOTION_STEPS} time steps, got {len(steps)}")
    out = []
    for k, step in enumerate(steps):
        path = f"motion[{k}]"
        if not isinstance(step, MotionStep):
            raise SceneError(f"{path}: expected a time step, got {_fmt(step)}")
        time = _finite(f"{path}.time", step.time)
        try:
            p = np.array(step.points, dtype=np.float64) if _numbers(step.points) else None
        except (TypeError, ValueError, OverflowError):
            p = None
        if p is None or p.shape != points.shape:
            raise SceneError(f"{path}.points: expected every object's points ({len(points)} rows of x, y, z), "
                             f"got shape {getattr(p, 'shape', None)}")
        if not np.all(np.isfinite(p)) or (len(p) and np.abs(p).max() > MAX_MAGNITUDE):
            raise SceneError(f"{path}.points: must be finite numbers of at most {MAX_MAGNITUDE:g} in magnitude")
        cam = None
        if step.camera_matrix is not None:
            if camera.type == "MATRIX":
                raise SceneError(f"{path}.camera_matrix: a MATRIX camera does not move")
            cam = _matrix4(f"{path}.camera_matrix", step.camera_matrix)
            orthonormalize(cam, f"{path}.camera_matrix")
            cam = _frozen(cam)
        out.append(MotionStep(time, _frozen(p), cam))
    return tuple(out)


def _check_camera_precision(camera: Camera, width: int, height: int) -> None:
    """The camera's inverse view and projection, which the kernels unproject pixels with, must be
    finite in float32 (a lens of 1e-308 passes every range check, yet its projection has no inverse)."""
    from .camera import camera_matrices

    with np.errstate(all="ignore"):
        try:
            m = camera_matrices(camera, width, height)
            inverses = (m.inv_view, m.inv_projection)
        except (np.linalg.LinAlgError, ZeroDivisionError, FloatingPointError):
            inverses = None
        ok = inverses is not None and all(np.all(np.isfinite(a.astype(np.float32))) for a in inverses)
    if not ok:
        what = ("lens, sensor, clipping and shift" if camera.type == "PERSP" else
                "ortho_scale, clipping and shift" if camera.type == "ORTHO" else "view_matrix and projection_matrix")
        raise SceneError(f"camera: its projection cannot be inverted in single precision at {width}x{height}; "
                         f"check its {what}")


def _rows(tuples, width: int, n: int) -> np.ndarray:
    """(n, width) float64 from n tuples of `width` numbers (np.fromiter: twice np.array's speed)."""
    return np.fromiter(chain.from_iterable(tuples), np.float64, n * width).reshape(n, width)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _object_name(i: int, names) -> str:
    return f"objects[{i}]" + (f" ({printable(names[i])})" if names[i] else "")


TAPER_STEP_FLOOR = 1.0 / 16.0  # a tapered line's step follows its thinnest part, down to this of its widest


def _radius_range(rho: np.ndarray, widths, objects=None, point_counts=None):
    """Each object's thinnest and thickest surface radius, as the marching step and the mesh's
    voxel take them: rho times its smallest and largest width factor (rho itself without
    widths), the smallest no less than TAPER_STEP_FLOOR of the largest (a line tapered to a
    point would otherwise make every ray crawl; its last sliver may be missed)."""
    if widths is None:
        return rho, rho
    counts = point_counts if point_counts is not None else np.fromiter((len(o.points) for o in objects), np.int64)
    starts = np.cumsum(counts) - counts
    wmin, wmax = np.minimum.reduceat(widths, starts), np.maximum.reduceat(widths, starts)
    return rho * np.maximum(wmin, TAPER_STEP_FLOOR * wmax), rho * wmax


def _check_step(render: "RenderSettings", thin: np.ndarray, thick: np.ndarray, names) -> None:
    """The marching step must not be absurdly fine for the largest blob: a ray through it
    takes 2 rho_max / dt lattice samples, and past MAX_STEPS_PER_BLOB a frame never ends
    (thin, thick: each object's smallest and largest surface radius)."""
    if not len(thin):
        return
    big, small = int(np.argmax(thick)), int(np.argmin(thin))
    dt = render.marching_step(float(thin[small]))
    steps = 2.0 * thick[big] / dt
    if steps > MAX_STEPS_PER_BLOB:
        big_name, small_name = _object_name(big, names), _object_name(small, names)
        cause = (f"render.step = {_fmt(float(dt))}" if render.step is not None else
                 f"the default step (the smallest radius / 8), set by {small_name} of radius "
                 f"{_fmt(float(thin[small]))}")
        raise SceneError(f"{cause} takes {steps:.3g} steps across {big_name} of radius {_fmt(float(thick[big]))}; "
                         f"at most {MAX_STEPS_PER_BLOB:.0e} are allowed: "
                         + ("set render.step larger (in Blender: Step Scale)" if render.step is not None
                            else f"enlarge or hide {small_name}, or set render.step"))


@dataclass(frozen=True, eq=False)
class ValidScene:
    """A scene as `Scene.validate()` checked it: what the renderer, the preparation and the
    references read. Its arrays are read-only copies, so an edit of the `Scene` after validation
    does not reach it: validate again. `with_camera` and `with_render` validate just the part
    they replace."""

    model: str
    deformation: Deformation
    camera: Camera
    render: RenderSettings
    names: tuple
    points: np.ndarray  # (P, 3) float64: every skeleton's points, object after object
    point_counts: np.ndarray  # (N,) int64
    cyclic: np.ndarray  # (N,) bool, as given (only polylines of three or more points close)
    color: np.ndarray  # (N, 3) float64
    pass_index: np.ndarray  # (N,) int64
    holdout: np.ndarray  # (N,) bool
    params: np.ndarray  # (N, 4) float64: PARAM_COLUMNS, the object parameters resolved
    motion: tuple = ()  # MotionStep: the shutter's time samples (motion blur), validated
    widths: np.ndarray | None = None  # (P,) float64: each point's width factor; None: all 1
    lighting: str = "STUDIO"
    lights: tuple = ()  # Light, validated
    world: World = field(default_factory=World)
    material: np.ndarray | None = None  # (N, 4) float64: roughness, metallic, IOR, Specular IOR Level

    @property
    def lit(self) -> bool:
        """Whether the scene's lights and world light it (else the studio key and fill)."""
        return self.lighting == "SCENE"

    @property
    def num_objects(self) -> int:
        return len(self.names)

    @property
    def rho(self) -> np.ndarray:
        """Each object's surface radius."""
        return self.params[:, 3]

    @property
    def iso(self) -> float:
        """The surface's field value: 1 for the dual layer, `deformation.iso` for the single layers."""
        return 1.0 if self.model == "dual_layer" else self.deformation.iso

    def radius_range(self):
        """(N,) each object's thinnest and thickest surface radius (rho times its width factors)."""
        return _radius_range(self.rho, self.widths, point_counts=self.point_counts)

    def object_points(self) -> list:
        """Each object's points, (k, 3) views of `points`."""
        return np.split(self.points, np.cumsum(self.point_counts)[:-1]) if self.num_objects else []

    def object_widths(self) -> list:
        """Each object's width factors, (k,) views of `widths`; None for every object without them."""
        if self.widths is None:
            return [None] * self.num_objects
        return np.split(self.widths, np.cumsum(self.point_counts)[:-1])

    def with_camera(self, camera: Camera) -> "ValidScene":
        camera.validate()
        return replace(self, camera=camera.copy())

    def at_step(self, k: int) -> "ValidScene":
        """The scene at motion step k: its points there, and its camera there if it moves; no
        motion of its own."""
        step = self.motion[k]
        camera = self.camera
        if step.camera_matrix is not None:
            camera = self.camera.copy()
            camera.matrix_world = np.array(step.camera_matrix)
        return replace(self, points=step.points, camera=camera, motion=())

    def with_render(self, width: int | None = None, height: int | None = None,
                    samples: int | None = None) -> "ValidScene":
        """This scene with other image settings (None keeps a value), validated."""
        r = self.render
        render = RenderSettings(width or r.width, height or r.height, samples or r.samples, r.step, r.tol)
        render.validate()
        _check_step(render, *self.radius_range(), self.names)
        return replace(self, render=render)


def valid_scene(scene: "Scene | ValidScene") -> ValidScene:
    """`scene` as a ValidScene: validated if it is a Scene, as it is if it already is one."""
    return scene if isinstance(scene, ValidScene) else scene.validate()


def surface_radius_params(model: str, radius: float, iso: float = PARAMETERS["iso"].default,
                          stiffness: float = PARAMETERS["stiffness"].default,
                          influence: float = PARAMETERS["influence"].default) -> dict:
    """Object parameters (JSON names) that give surface radius `radius` (docs/math.md section 8):
    for the dual layer, k r0 = stiffness and R = influence r0; for the single layers k = radius (iso + 1)."""
    if model == "dual_layer":
        return {"rigid_radius": radius, "stiffness": stiffness / radius, "influence_radius": influence * radius}
    return {"width": radius * (iso + 1.0)}
