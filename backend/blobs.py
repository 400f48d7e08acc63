"""Blobs: a skeleton (one point, or a polyline with per-point width factors) and its parameters
(docs/math.md sections 1 and 8), one object each (`BlobObject`) or many points of one kind in
arrays (`PointBlobs`, for particles and instancing), each validated with messages that name it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .checks import (
    MAX_MAGNITUDE,
    MIN_LENGTH,
    SceneError,
    all_numbers,
    check_int,
    check_length,
    check_number,
    check_positive,
    check_unit,
    fmt_value,
    is_number,
    printable,
)
from .parameters import DEFAULT_COLOR, DUAL_DEFAULT_RIGID_RADIUS, DUAL_SLOPE_LIMIT, PARAMETERS, SINGLE_DEFAULT_WIDTH

MIN_WIDTH = 1e-3  # a tapered line's width factors (BlobObject.widths)
MAX_WIDTH = 1e3


def object_path(i: int, obj) -> str:
    """How messages name object i: its index, and its name when it has one."""
    return f"objects[{i}]" + (f" ({printable(obj.name)})" if obj.name else "")


class ObjectPath:
    """object_path(i, obj), formatted only when a message needs it (validate() names every
    object it checks, and formatting 10 000 names it never shows costs milliseconds)."""

    __slots__ = ("i", "obj")

    def __init__(self, i: int, obj):
        self.i, self.obj = i, obj

    def __str__(self) -> str:
        return object_path(self.i, self.obj)

    def __format__(self, spec: str) -> str:
        return format(str(self), spec)


PARAM_KEYS = frozenset({"radius", "width", "stiffness", "rigid_radius", "influence_radius"})
LENGTH_KEYS = frozenset({"radius", "width", "rigid_radius", "influence_radius"})


def check_param(path, key: str, value) -> float:
    """check_length (or check_positive, for the stiffness) of the object parameter `key`, the message's path
    formatted only on error."""
    if type(value) is float and MIN_LENGTH <= value <= MAX_MAGNITUDE:
        return value
    check = check_length if key in LENGTH_KEYS else check_positive
    return check(f"{path}.params.{key}", value)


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
    # Blender's ray visibility: seen by camera rays, and casting shadows (it deforms its
    # neighbours and is in the mesh either way)
    visible_camera: bool = True
    visible_shadow: bool = True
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
    # a textured material (docs/math.md 15): an index into Scene.programs (-1: none), the object's
    # world matrix whose space is its Object coordinates (None: the world's), and its texture
    # space in that space, (lo, size) for Generated coordinates (None: its bounds there)
    program: int = -1
    matrix_world: np.ndarray | None = None
    texspace: tuple | None = None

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
        for key in ("holdout", "visible_camera", "visible_shadow"):
            value = getattr(self, key)
            if not isinstance(value, (bool, np.bool_)):
                raise SceneError(f"{path}.{key}: expected true or false, got {fmt_value(value)}")
        if self.pass_index != 0:
            self.pass_index = check_int(f"{path}.pass_index", self.pass_index, 0, 2**31 - 1)
        if not (type(self.roughness) is float and 0.0 <= self.roughness <= 1.0 and type(self.metallic) is float
                and 0.0 <= self.metallic <= 1.0 and self.ior == 1.5 and self.specular == 0.5):
            self._validate_material(path)

    def _validate_material(self, path) -> None:
        self.roughness = check_unit(f"{path}.roughness", self.roughness)
        self.metallic = check_unit(f"{path}.metallic", self.metallic)
        self.ior = check_number(f"{path}.ior", self.ior)
        if not 1.0 <= self.ior <= 1000.0:
            raise SceneError(f"{path}.ior: must be between 1 and 1000, got {fmt_value(self.ior)}")
        self.specular = check_number(f"{path}.specular", self.specular)
        if not 0.0 <= self.specular <= MAX_MAGNITUDE:
            raise SceneError(f"{path}.specular: must be >= 0, got {fmt_value(self.specular)}")

    def _validate_points(self, path) -> None:
        if isinstance(self.points, (list, tuple)):
            if not self.points:
                raise SceneError(f"{path}.points: needs at least one point")
            for n, q in enumerate(self.points):
                if not (isinstance(q, (list, tuple, np.ndarray)) and len(q) == 3):
                    raise SceneError(f"{path}.points[{n}]: every point needs exactly 3 coordinates, got {fmt_value(q)}")
        try:
            if not all_numbers(self.points):
                raise SceneError(f"{path}.points: expected a list of [x, y, z] points of numbers")
            pts = np.asarray(self.points, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise SceneError(f"{path}.points: expected a list of [x, y, z] points") from None
        if pts.ndim != 2 or pts.shape[0] < 1 or pts.shape[1] != 3:
            raise SceneError(f"{path}.points: every point needs exactly 3 coordinates, got shape {pts.shape}")
        self.points = pts  # finiteness: checked for all objects at once by Scene.validate

    def _validate_widths(self, path) -> None:
        try:
            w = np.array(self.widths, dtype=np.float64) if all_numbers(self.widths) else None
        except (TypeError, ValueError, OverflowError):
            w = None
        if w is None or w.shape != (len(self.points),):
            raise SceneError(f"{path}.widths: expected one number per point ({len(self.points)}), "
                             f"got {fmt_value(self.widths)}")
        if not np.all(np.isfinite(w)) or w.min() < MIN_WIDTH or w.max() > MAX_WIDTH:
            bad = w[~(np.isfinite(w) & (w >= MIN_WIDTH) & (w <= MAX_WIDTH))][0]
            raise SceneError(f"{path}.widths: each must be between {MIN_WIDTH:g} and {MAX_WIDTH:g}, "
                             f"got {fmt_value(float(bad))}")
        self.widths = w

    def _validate_color(self, path) -> None:
        try:
            if isinstance(self.color, (str, bytes)) or not all(is_number(c) for c in self.color):
                raise TypeError
            col = tuple(float(c) for c in self.color)
        except (TypeError, ValueError, OverflowError):
            raise SceneError(f"{path}.color: expected [r, g, b], got {fmt_value(self.color)}") from None
        if len(col) not in (3, 4) or not all(math.isfinite(c) and 0.0 <= c <= MAX_MAGNITUDE for c in col):
            raise SceneError(f"{path}.color: expected 3 non-negative numbers of at most {MAX_MAGNITUDE:g}, "
                             f"got {fmt_value(col)}")
        self.color = col[:3]

    def check_finite(self, path: str) -> None:
        if not np.all(np.isfinite(self.points)):
            raise SceneError(f"{path}.points: contains NaN or infinite coordinates")
        if np.abs(self.points).max() > MAX_MAGNITUDE:
            raise SceneError(f"{path}.points: has a coordinate beyond {MAX_MAGNITUDE:g} "
                             "(the renderer works in single precision)")
        if not isinstance(self.params, dict):
            raise SceneError(f"{path}.params: expected an object, got {fmt_value(self.params)}")

    def field_params(self, model: str, iso: float, path: str = "object") -> dict:
        """Resolved, validated object parameters for `model` (docs/math.md sections 2 and 8)."""
        p = self.params
        if not isinstance(p, dict):
            raise SceneError(f"{path}.params: expected an object, got {fmt_value(p)}")
        known = PARAM_KEYS
        unknown = p.keys() - known
        if unknown:
            raise SceneError(f"{path}.params: unknown key {sorted(unknown)[0]!r} (known: {', '.join(sorted(known))})")
        if model == "dual_layer":
            if "rigid_radius" in p:
                r0 = check_param(path, "rigid_radius", p["rigid_radius"])
            elif "radius" in p:
                r0 = check_param(path, "radius", p["radius"])
            else:
                r0 = DUAL_DEFAULT_RIGID_RADIUS
            k = check_param(path, "stiffness", p.get("stiffness", PARAMETERS["stiffness"].default / r0))
            big_r = check_param(path, "influence_radius",
                                p.get("influence_radius", PARAMETERS["influence"].default * r0))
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
            k = check_param(path, "width", p["width"])
        elif "radius" in p:
            k = check_param(path, "radius", p["radius"]) * (iso + 1.0)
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
    visible_camera: bool = True
    visible_shadow: bool = True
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
            c = np.array(self.centres, dtype=np.float64) if all_numbers(self.centres) else None
            r = np.array(self.radii, dtype=np.float64).ravel() if all_numbers(self.radii) else None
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
                             f"got {fmt_value(float(r[k]))}")
        self.centres, self.radii = c, r
        if self.ids is not None:
            ids = np.asarray(self.ids)
            if ids.shape != (len(c),) or ids.dtype.kind not in "iu":
                raise SceneError(f"{path}.ids: expected one whole number per centre ({len(c)})")
            self.ids = ids
        one = BlobObject(self.name, c[:1] if len(c) else np.zeros((1, 3)), color=self.color,
                         pass_index=self.pass_index, holdout=self.holdout, roughness=self.roughness,
                         metallic=self.metallic, ior=self.ior, specular=self.specular,
                         visible_camera=self.visible_camera, visible_shadow=self.visible_shadow)
        one.validate(path)  # the shared settings, as an object's
        self.color, self.pass_index, self.holdout = one.color, one.pass_index, bool(one.holdout)
        self.visible_camera, self.visible_shadow = bool(one.visible_camera), bool(one.visible_shadow)
        self.roughness, self.metallic, self.ior, self.specular = one.roughness, one.metallic, one.ior, one.specular
        if model == "dual_layer":
            self.stiffness = check_positive(f"{path}.stiffness", self.stiffness)
            self.influence = check_number(f"{path}.influence", self.influence)
            if not self.influence > 1.0:
                raise SceneError(f"{path}.influence: must be greater than 1, got {fmt_value(self.influence)}")
            if self.stiffness * (self.influence - 1.0) > DUAL_SLOPE_LIMIT + 1e-9:
                raise SceneError(f"{path}.stiffness: stiffness * (influence - 1) must be <= {DUAL_SLOPE_LIMIT:g}, "
                                 f"got {fmt_value(self.stiffness)}")

    def columns(self, model: str, iso: float) -> np.ndarray:
        """(K, 4) the objects' PARAM_COLUMNS, as BlobObject.field_params resolves a blob of
        surface radius r (surface_radius_params)."""
        r = self.radii
        if model == "dual_layer":
            return np.column_stack([self.stiffness / r, r, self.influence * r, r])
        k = r * (iso + 1.0)
        return np.column_stack([k, np.zeros_like(k), k, k / (iso + 1.0)])
