"""Scene model: plain data, no bpy, validated against docs/math.md section 8.

A `Scene` is the snapshot the add-on (or a JSON file) hands to the renderer: objects with a
point or polyline skeleton (blobs.py), the scene's deformation model and parameters, a camera
with Blender's conventions (camera.py), lights, the world, the render settings and the motion
of the shutter. `Scene.validate()` checks every value (checks.py), with messages that name the
offending field and value, and returns a `ValidScene`: the renderer's input, a snapshot in plain
arrays that later edits of the `Scene` do not reach.

The scene model's names stay importable from here (`from skeleton_blobs.backend.scene import
Camera, BlobObject, SceneError`), whichever room defines them (docs/api.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from itertools import chain
from operator import itemgetter

import numpy as np

from .blobs import BlobObject, ObjectPath, PointBlobs, object_path
from .camera import Camera, DepthOfField, Panorama
from .checks import (
    MAX_MAGNITUDE,
    SceneError,
    all_numbers,
    check_choice,
    check_flag,
    check_int,
    check_matrix4,
    check_number,
    check_positive,
    check_rgb,
    check_unit,
    fmt_value,
    orthonormalize,
    printable,
)
from .parameters import MODEL_ID, MODELS, PARAM_COLUMNS, PARAMETERS, surface_radius_params
from .scenemeshes import ValidMeshes, validate_meshes
from .shaders import ValidPrograms, validate_programs

__all__ = ["AREA_SHAPES", "LIGHT_TYPES", "LIGHTING_MODES", "MAX_LIGHTS", "MAX_MOTION_STEPS", "MAX_PIXELS",
           "MAX_RESOLUTION", "MAX_SAMPLES", "MODEL_ID", "MODELS", "PARAMETERS", "SHUTTER_POSITIONS", "BlobObject",
           "Camera", "Deformation", "DepthOfField", "Light", "MotionStep", "Panorama", "PointBlobs",
           "RenderSettings", "Scene", "SceneError", "ValidScene", "World", "printable", "shutter_times",
           "surface_radius_params", "valid_scene"]

LIGHT_TYPES = ("POINT", "SPOT", "SUN", "AREA")  # Blender's, numbered so for the kernels
AREA_SHAPES = ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")
LIGHTING_MODES = ("STUDIO", "SCENE")  # the fixed key and fill light, or the scene's lights and world
MAX_LIGHTS = 256  # each pixel sample evaluates every light


MAX_RESOLUTION = 16384
MAX_PIXELS = 16384 * 16384 // 4
MAX_SAMPLES = 256
# ValidScene.hidden's bits (Blender's ray visibility, BlobObject.visible_camera / visible_shadow);
# prepared frames carry them in obj_flags beside the holdout bit (docs/math.md 6.4)
HIDDEN_FROM_CAMERA = 1
HIDDEN_FROM_SHADOWS = 2
STEP_SCALE_RANGE = (0.05, 4.0)  # RenderSettings.step_scale, as Blender's Step Scale offers it
MAX_STEPS_PER_BLOB = 1e5  # lattice samples across the largest blob's diameter (see _check_step)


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
        self.c = check_number(f"{path}.c", self.c)
        self.m = check_number(f"{path}.m", self.m)
        self.h = check_number(f"{path}.h", self.h)
        self.iso = check_number(f"{path}.iso", self.iso)
        self.kappa = check_positive(f"{path}.kappa", self.kappa)
        self.a = check_number(f"{path}.a", self.a)
        if self.w is not None:
            self.w = check_positive(f"{path}.w", self.w)
        self.w_ratio = check_positive(f"{path}.w_ratio", self.w_ratio)
        if not isinstance(self.preserve_volume, (bool, np.bool_)):
            raise SceneError(f"{path}.preserve_volume: expected true or false, got {fmt_value(self.preserve_volume)}")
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
            raise SceneError(f"{path}.name: expected a string, got {fmt_value(self.name)}")
        check_choice(f"{path}.type", self.type, LIGHT_TYPES)
        self.matrix_world = check_matrix4(f"{path}.matrix_world", self.matrix_world)
        self.color = check_rgb(f"{path}.color", self.color)
        self.energy = check_number(f"{path}.energy", self.energy)
        if self.energy < 0.0:
            raise SceneError(f"{path}.energy: must be >= 0, got {fmt_value(self.energy)}")
        self.radius = check_number(f"{path}.radius", self.radius)
        if self.radius < 0.0:
            raise SceneError(f"{path}.radius: must be >= 0, got {fmt_value(self.radius)}")
        self.spot_size = check_number(f"{path}.spot_size", self.spot_size)
        if not 0.0 < self.spot_size <= math.pi:
            raise SceneError(f"{path}.spot_size: must be more than 0 and at most pi (180 degrees), "
                             f"got {fmt_value(self.spot_size)}")
        self.spot_blend = check_unit(f"{path}.spot_blend", self.spot_blend)
        self.angle = check_number(f"{path}.angle", self.angle)
        if not 0.0 <= self.angle <= math.pi:
            raise SceneError(f"{path}.angle: must be between 0 and pi (180 degrees), got {fmt_value(self.angle)}")
        check_choice(f"{path}.shape", self.shape, AREA_SHAPES)
        self.size = check_number(f"{path}.size", self.size)
        self.size_y = check_number(f"{path}.size_y", self.size_y)
        if self.size < 0.0 or self.size_y < 0.0:
            raise SceneError(f"{path}.size: must be >= 0, got {fmt_value(min(self.size, self.size_y))}")
        for name in ("soft_falloff", "normalize", "cast_shadow", "diffuse", "specular"):
            setattr(self, name, check_flag(f"{path}.{name}", getattr(self, name)))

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
        self.color = check_rgb(f"{path}.color", self.color)
        self.occlusion = check_flag(f"{path}.occlusion", self.occlusion)


@dataclass
class RenderSettings:
    width: int = 256
    height: int = 256
    samples: int = 4
    step: float | None = None  # docs/math.md section 6: default min rho / 8
    tol: float | None = None  # docs/math.md section 6: default min rho * 1e-4
    step_scale: float = 1.0  # the default step's multiple (Blender's Step Scale); `step` overrides both
    marching: str = "PAPER"  # MARCHING_MODES: the paper's fixed step, or exact steps (docs/math.md 6.5)
    film_transparent: bool = True  # Blender's Film > Transparent; off: film_color behind the blobs
    film_color: tuple = (0.0, 0.0, 0.0)  # the world's colour, scene linear, behind the blobs of an opaque film

    @property
    def background(self) -> tuple:
        """The premultiplied RGBA behind the blobs (Renderer.render's background)."""
        return (0.0, 0.0, 0.0, 0.0) if self.film_transparent else (*self.film_color, 1.0)

    def marching_step(self, rho_min: float) -> float:
        """dt: `step`, or the default of docs/math.md section 6 for a smallest radius rho_min,
        times step_scale. The one step rule: ValidScene.marching_step applies it to the thinnest
        tube of the scene, and every consumer reads that."""
        return self.step if self.step is not None else rho_min / 8.0 * self.step_scale

    def bisection_tol(self, rho_min: float) -> float:
        """tol: `tol`, or the default of docs/math.md section 6 for a smallest radius rho_min."""
        return self.tol if self.tol is not None else rho_min * 1e-4

    def validate(self, path: str = "render") -> None:
        self.width = check_int(f"{path}.width", self.width, 1, MAX_RESOLUTION)
        self.height = check_int(f"{path}.height", self.height, 1, MAX_RESOLUTION)
        if self.width * self.height > MAX_PIXELS:
            raise SceneError(f"{path}: {self.width}x{self.height} is more than {MAX_PIXELS} pixels")
        self.samples = check_int(f"{path}.samples", self.samples, 1, MAX_SAMPLES)
        if self.step is not None:
            self.step = check_positive(f"{path}.step", self.step)  # bounded by _check_step
        if self.tol is not None:
            self.tol = check_positive(f"{path}.tol", self.tol)
        self.step_scale = check_positive(f"{path}.step_scale", self.step_scale)
        self.marching = check_choice(f"{path}.marching", self.marching, MARCHING_MODES)
        self.film_transparent = check_flag(f"{path}.film_transparent", self.film_transparent)
        self.film_color = check_rgb(f"{path}.film_color", self.film_color)
        if not STEP_SCALE_RANGE[0] <= self.step_scale <= STEP_SCALE_RANGE[1]:
            raise SceneError(f"{path}.step_scale: must be between {STEP_SCALE_RANGE[0]:g} and "
                             f"{STEP_SCALE_RANGE[1]:g}, got {fmt_value(self.step_scale)}")


MARCHING_MODES = ("PAPER", "EXACT")  # RenderSettings.marching
EXACT_FEATURE = 1e-3  # exact marching steps over nothing thicker than this fraction of the thinnest radius
SHUTTER_POSITIONS = ("START", "CENTER", "END")
MAX_MOTION_STEPS = 64  # time samples of one frame's motion blur (each its own collision state)


def shutter_times(shutter: float, position: str = "CENTER", curve=None, steps: int = 1) -> list:
    """The times, in frames from the frame's own, at which `steps` samples of the shutter are
    taken (docs/math.md 9.3): stratified over the shutter's opening, which Blender's shutter curve
    (values over the shutter's [0, 1], evenly spaced; None: open all along) weights, and where
    the shutter opens at the frame (START), around it (CENTER) or up to it (END)."""
    check_choice("render.motion_blur_position", position, SHUTTER_POSITIONS)
    shutter = check_positive("render.motion_blur_shutter", shutter)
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
    object's points there, in the scene's layout (object after object, as many points each), the
    camera's matrix_world then (None: the frame's), and the scene's meshes then (a pair of
    lists as Scene.meshes and Scene.mesh_instances; None: the frame's)."""

    time: float
    points: np.ndarray
    camera_matrix: np.ndarray | None = None
    meshes: tuple | None = None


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
    # the scene's meshes beside the blobs (scenemeshes.SceneMesh) and their instances
    # (scenemeshes.MeshInstance, each placing one with its looks; docs/math.md 14)
    meshes: list = field(default_factory=list)
    mesh_instances: list = field(default_factory=list)
    # textured materials (shaders.Program), which objects and mesh looks name by index
    programs: list = field(default_factory=list)

    def validate(self) -> "ValidScene":
        """Check every value (SceneError names the first bad one) and return the snapshot the
        renderer takes. Values are normalised in place (lists become arrays, and so on)."""
        check_choice("model", self.model, MODELS)
        self.deformation.validate(self.model)
        self.camera.validate()
        self.render.validate()
        params = []
        for i, obj in enumerate(self.objects):
            path = ObjectPath(i, obj)
            obj.validate(path)
            params.append(obj.field_params(self.model, self.deformation.iso, path))
        n = len(self.objects)
        points = np.concatenate([o.points for o in self.objects]) if n else np.zeros((0, 3))
        if not (np.all(np.isfinite(points)) and (not len(points) or np.abs(points).max() <= MAX_MAGNITUDE)):
            for i, obj in enumerate(self.objects):  # name the first offending object
                obj.check_finite(object_path(i, obj))
        _check_camera_precision(self.camera, self.render.width, self.render.height)
        names = tuple(o.name for o in self.objects)
        columns = _rows((itemgetter(*PARAM_COLUMNS)(p) for p in params), len(PARAM_COLUMNS), n)
        widths = None
        if any(o.widths is not None for o in self.objects):
            widths = np.concatenate([o.widths if o.widths is not None else np.ones(len(o.points))
                                     for o in self.objects])
            widths = None if np.all(widths == 1.0) else _frozen(widths)
        thin, thick = _radius_range(columns[:, 3], widths, self.objects)
        check_choice("lighting", self.lighting, LIGHTING_MODES)
        if not isinstance(self.lights, (list, tuple)):
            raise SceneError(f"lights: expected a list, got {fmt_value(self.lights)}")
        if len(self.lights) > MAX_LIGHTS:
            raise SceneError(f"lights: at most {MAX_LIGHTS} lights, got {len(self.lights)}")
        for i, light in enumerate(self.lights):
            if not isinstance(light, Light):
                raise SceneError(f"lights[{i}]: expected a light, got {fmt_value(light)}")
            light.validate(f"lights[{i}]")
        if not isinstance(self.world, World):
            raise SceneError(f"world: expected a world, got {fmt_value(self.world)}")
        self.world.validate()
        material = _rows(((o.roughness, o.metallic, o.ior, o.specular) for o in self.objects), 4, n)
        arrays = {"point_counts": np.fromiter(map(len, (o.points for o in self.objects)), np.int64, n),
                  "cyclic": np.fromiter((o.cyclic for o in self.objects), bool, n),
                  "color": _rows((o.color for o in self.objects), 3, n),
                  "pass_index": np.fromiter((o.pass_index for o in self.objects), np.int64, n),
                  "holdout": np.fromiter((o.holdout for o in self.objects), bool, n),
                  "hidden": np.fromiter((HIDDEN_FROM_CAMERA * (not o.visible_camera)
                                         + HIDDEN_FROM_SHADOWS * (not o.visible_shadow) for o in self.objects),
                                        np.int8, n),
                  "material": material, "params": columns, "points": points}
        if self.point_blobs:
            names, widths, arrays, thin, thick = self._with_point_blobs(names, widths, arrays, thin, thick)
        _check_step(self.render, thin, thick, names)
        motion = _valid_motion(self.motion, arrays["points"], self.camera)
        meshes = validate_meshes(self.meshes, self.mesh_instances)
        programs = validate_programs(self.programs)
        textures = _textures(self.objects, programs, len(names), meshes, columns[:, 3])
        return ValidScene(motion=motion, widths=widths, lighting=self.lighting, meshes=meshes, programs=programs,
                          **textures,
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
                               ("hidden", np.full(k, HIDDEN_FROM_CAMERA * (not g.visible_camera)
                                                  + HIDDEN_FROM_SHADOWS * (not g.visible_shadow), np.int8)),
                               ("material", np.tile([g.roughness, g.metallic, g.ior, g.specular], (k, 1))),
                               ("params", cols), ("points", g.centres)):
                parts[key].append(value)
            thin = np.r_[thin, cols[:, 3]]
            thick = np.r_[thick, cols[:, 3]]
        names = tuple(names)
        if widths is not None:
            widths = np.r_[widths, np.ones(len(names) - len(self.objects))]
        return names, widths, {k: np.concatenate(v) for k, v in parts.items()}, thin, thick


def _textures(objects, programs, n: int, meshes, rho: np.ndarray) -> dict:
    """ValidScene's program, to_local and texspace of the blobs (docs/math.md 15), or nothing
    where no blob has a program; each program index checked, the meshes' looks' too."""
    count = 0 if programs is None else programs.count
    if meshes is not None and len(meshes.program) and (meshes.program.max() >= count):
        raise SceneError(f"mesh_instances: a look's program is beyond the scene's {count} programs")
    if not any(o.program >= 0 for o in objects):
        return {}
    program = np.full(n, -1, np.int32)
    to_local = np.tile(np.eye(4), (n, 1, 1))
    texspace = np.zeros((n, 2, 3))
    texspace[:, 1] = 1.0
    for i, o in enumerate(objects):
        if not isinstance(o.program, (int, np.integer)) or not -1 <= o.program < count:
            raise SceneError(f"objects[{i}].program: expected -1 or one of the scene's {count} programs, "
                             f"got {o.program!r}")
        program[i] = o.program
        if o.program < 0:
            continue
        m = np.eye(4) if o.matrix_world is None else check_matrix4(f"objects[{i}].matrix_world", o.matrix_world)
        if abs(np.linalg.det(m[:3, :3])) < 1e-30:
            raise SceneError(f"objects[{i}].matrix_world: zero scale")
        inv = np.linalg.inv(m)
        to_local[i] = inv
        if o.texspace is not None:
            lo, size = (np.asarray(v, np.float64) for v in o.texspace)
            if lo.shape != (3,) or size.shape != (3,) or not np.all(np.isfinite(np.r_[lo, size])):
                raise SceneError(f"objects[{i}].texspace: expected (lo, size), three numbers each")
        else:  # the skeleton's bounds grown by its radius, in its object space
            local = o.points @ inv[:3, :3].T + inv[:3, 3]
            grow = rho[i] * float(np.linalg.norm(inv[:3, :3], 2))  # (the radius in object units, at most)
            lo, size = local.min(axis=0) - grow, np.ptp(local, axis=0) + 2.0 * grow
        texspace[i] = lo, np.where(np.abs(size) > 1e-12, size, 1.0)
    return {"program": _frozen(program), "to_local": _frozen(to_local), "texspace": _frozen(texspace)}


def _valid_motion(steps, points: np.ndarray, camera: Camera) -> tuple:
    """The motion steps checked against the frame's points: as many, finite, and the camera's
    matrices rigid enough to orthonormalise."""
    if not isinstance(steps, (list, tuple)):
        raise SceneError(f"motion: expected a list of time steps, got {fmt_value(steps)}")
    if len(steps) > MAX_MOTION_STEPS:
        raise SceneError(f"motion: at most {MAX_MOTION_STEPS} time steps, got {len(steps)}")
    out = []
    for k, step in enumerate(steps):
        path = f"motion[{k}]"
        if not isinstance(step, MotionStep):
            raise SceneError(f"{path}: expected a time step, got {fmt_value(step)}")
        time = check_number(f"{path}.time", step.time)
        try:
            p = np.array(step.points, dtype=np.float64) if all_numbers(step.points) else None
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
            cam = check_matrix4(f"{path}.camera_matrix", step.camera_matrix)
            orthonormalize(cam, f"{path}.camera_matrix")
            cam = _frozen(cam)
        meshes = None
        if step.meshes is not None:
            if not isinstance(step.meshes, (list, tuple)) or len(step.meshes) != 2:
                raise SceneError(f"{path}.meshes: expected (meshes, mesh instances)")
            meshes = validate_meshes(*step.meshes)
        out.append(MotionStep(time, _frozen(p), cam, meshes))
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
        cause = (f"render.step = {fmt_value(float(dt))}" if render.step is not None else
                 f"the default step (the smallest radius / 8), set by {small_name} of radius "
                 f"{fmt_value(float(thin[small]))}")
        raise SceneError(f"{cause} takes {steps:.3g} steps across {big_name} of radius {fmt_value(float(thick[big]))}; "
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
    hidden: np.ndarray | None = None  # (N,) int8: HIDDEN_FROM_CAMERA | HIDDEN_FROM_SHADOWS bits; None: none
    motion: tuple = ()  # MotionStep: the shutter's time samples (motion blur), validated
    widths: np.ndarray | None = None  # (P,) float64: each point's width factor; None: all 1
    lighting: str = "STUDIO"
    lights: tuple = ()  # Light, validated
    world: World = field(default_factory=World)
    material: np.ndarray | None = None  # (N, 4) float64: roughness, metallic, IOR, Specular IOR Level
    meshes: ValidMeshes | None = None  # the scene's meshes and their instances; None: none
    programs: ValidPrograms | None = None  # textured materials (docs/math.md 15); None: none
    program: np.ndarray | None = None  # (N,) int32: each blob's program, -1 for none (None: no blob has one)
    to_local: np.ndarray | None = None  # (N, 4, 4) float64: world -> each blob's object space
    texspace: np.ndarray | None = None  # (N, 2, 3) float64: lo and size of each blob's texture space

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

    @property
    def thinnest(self) -> float:
        """The scene's thinnest surface radius (a tapered line's narrowest part, floored), 1 for
        a scene without blobs: what the default step and tolerance follow."""
        return float(self.radius_range()[0].min()) if self.num_objects else 1.0

    @property
    def marching_step(self) -> float:
        """dt, the marching step of every ray (docs/math.md section 6): render.step, or the
        thinnest radius / 8 times render.step_scale. The host and device preparations, the mesh
        and the add-on read this, never a formula of their own."""
        return self.render.marching_step(self.thinnest)

    @property
    def exact_min_step(self) -> float:
        """Exact marching's shortest step (docs/math.md 6.5): EXACT_FEATURE of the thinnest radius, so
        that no stretch of blob thicker than that along a ray is stepped over."""
        return EXACT_FEATURE * self.thinnest

    @property
    def bisection_tol(self) -> float:
        """The bisection's tolerance: render.tol, or the thinnest radius * 1e-4."""
        return self.render.bisection_tol(self.thinnest)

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
        meshes = self.meshes if step.meshes is None else step.meshes
        return replace(self, points=step.points, camera=camera, motion=(), meshes=meshes)

    def with_render(self, width: int | None = None, height: int | None = None,
                    samples: int | None = None) -> "ValidScene":
        """This scene with other image settings (None keeps a value), validated."""
        r = self.render
        render = replace(r, width=width or r.width, height=height or r.height, samples=samples or r.samples)
        render.validate()
        _check_step(render, *self.radius_range(), self.names)
        return replace(self, render=render)


def valid_scene(scene: "Scene | ValidScene") -> ValidScene:
    """`scene` as a ValidScene: validated if it is a Scene, as it is if it already is one."""
    return scene if isinstance(scene, ValidScene) else scene.validate()


