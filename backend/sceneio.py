"""JSON scene files, version 3; versions 1 and 2 are read too (docs/scene-format.md)."""

from __future__ import annotations

import json

import numpy as np

from .blobs import BlobObject
from .camera import Camera, DepthOfField, Panorama
from .checks import SceneError, printable
from .files import atomic_write
from .parameters import DEFAULT_COLOR
from .scene import (
    HIDDEN_FROM_CAMERA,
    HIDDEN_FROM_SHADOWS,
    Deformation,
    Light,
    MotionStep,
    RenderSettings,
    Scene,
    ValidScene,
    World,
)

VERSION = 3  # 2: panoramic cameras, depth of field, motion blur, tapered lines (camera.panorama, camera.dof,
#                motion, objects[].widths); 3: lights, world and materials (lighting, lights, world,
#                objects[].roughness, metallic, ior, specular)
_TOP_KEYS = {"version", "model", "deformation", "camera", "render", "objects"}
_TOP_KEYS_2 = _TOP_KEYS | {"motion"}
_TOP_KEYS_3 = _TOP_KEYS_2 | {"lighting", "lights", "world"}
_MOTION_KEYS = {"time", "points", "camera_matrix"}
_CAMERA_KEYS = {"type", "matrix_world", "lens", "sensor_width", "sensor_height", "sensor_fit", "shift_x",
                "shift_y", "ortho_scale", "clip_start", "clip_end", "view_matrix", "projection_matrix"}
_CAMERA_KEYS_2 = _CAMERA_KEYS | {"panorama", "dof", "view_window"}
_RENDER_KEYS = {"width", "height", "samples", "step", "tol", "step_scale", "marching", "film_transparent", "film_color"}
_OBJECT_KEYS = {"name", "points", "cyclic", "params", "color", "pass_index", "holdout"}
_OBJECT_KEYS_2 = _OBJECT_KEYS | {"widths"}
_OBJECT_KEYS_3 = _OBJECT_KEYS_2 | {"roughness", "metallic", "ior", "specular", "visible_camera", "visible_shadow"}
_MATERIAL_KEYS = ("roughness", "metallic", "ior", "specular")
_LIGHT_KEYS = set(Light.__dataclass_fields__)
_WORLD_KEYS = set(World.__dataclass_fields__)


def _check_keys(path: str, data, allowed: set):
    if not isinstance(data, dict):
        raise SceneError(f"{path}: expected an object, got {type(data).__name__}")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise SceneError(f"{path}: unknown key {unknown[0]!r} (known: {', '.join(sorted(allowed))})")


def scene_from_dict(data) -> ValidScene:
    """Build and validate a scene from parsed JSON; omitted values take the defaults of
    docs/math.md section 8, and an omitted camera frames the objects."""
    _check_keys("scene", data, _TOP_KEYS_3)
    version = data.get("version")
    if version is None:
        raise SceneError(f"version: missing (this is scene format version {VERSION})")
    if not isinstance(version, int) or isinstance(version, bool):
        raise SceneError(f"version: expected a whole number, got {printable(repr(version))}")
    if version > VERSION:
        raise SceneError(f"version: the file is scene format {version}, newer than this Skeleton Blobs reads "
                         f"({VERSION}); update the add-on")
    if version < 1:
        raise SceneError(f"version: must be 1 to {VERSION}, got {version!r}")
    if version < 3:
        _check_keys("scene", data, _TOP_KEYS_2 if version == 2 else _TOP_KEYS)  # (names the key the version lacks)

    scene = Scene()
    if "model" in data:
        scene.model = data["model"]
    dfm = data.get("deformation", {})
    _check_keys("deformation", dfm, set(Deformation.__dataclass_fields__))
    scene.deformation = Deformation(**dfm)

    cam = data.get("camera")
    if cam is not None:
        _check_keys("camera", cam, _CAMERA_KEYS_2 if version >= 2 else _CAMERA_KEYS)
        cam = dict(cam)
        if "panorama" in cam:
            _check_keys("camera.panorama", cam["panorama"], set(Panorama.__dataclass_fields__))
            cam["panorama"] = Panorama(**cam["panorama"])
        if "dof" in cam:
            _check_keys("camera.dof", cam["dof"], set(DepthOfField.__dataclass_fields__))
            cam["dof"] = DepthOfField(**cam["dof"])
        scene.camera = Camera(**cam)
    render = data.get("render", {})
    _check_keys("render", render, _RENDER_KEYS)
    scene.render = RenderSettings(**render)

    objects = data.get("objects", [])
    if not isinstance(objects, list):
        raise SceneError(f"objects: expected a list, got {type(objects).__name__}")
    for i, o in enumerate(objects):
        _check_keys(f"objects[{i}]", o, _OBJECT_KEYS_3 if version >= 3 else _OBJECT_KEYS_2 if version == 2
                    else _OBJECT_KEYS)
        if "points" not in o:
            raise SceneError(f"objects[{i}].points: missing")
        scene.objects.append(BlobObject(
            name=str(o.get("name", f"object{i}")), points=o["points"], cyclic=o.get("cyclic", False),
            params=o.get("params", {}), color=o.get("color", DEFAULT_COLOR), pass_index=o.get("pass_index", 0),
            holdout=o.get("holdout", False), widths=o.get("widths"), **{k: o[k] for k in _MATERIAL_KEYS if k in o},
            visible_camera=o.get("visible_camera", True), visible_shadow=o.get("visible_shadow", True),
        ))
    if "lighting" in data:
        scene.lighting = data["lighting"]
    lights = data.get("lights", [])
    if not isinstance(lights, list):
        raise SceneError(f"lights: expected a list, got {type(lights).__name__}")
    for i, li in enumerate(lights):
        _check_keys(f"lights[{i}]", li, _LIGHT_KEYS)
        scene.lights.append(Light(**li))
    if "world" in data:
        _check_keys("world", data["world"], _WORLD_KEYS)
        scene.world = World(**data["world"])
    motion = data.get("motion", [])
    if not isinstance(motion, list):
        raise SceneError(f"motion: expected a list of time steps, got {type(motion).__name__}")
    for k, step in enumerate(motion):
        _check_keys(f"motion[{k}]", step, _MOTION_KEYS)
        for key in ("time", "points"):
            if key not in step:
                raise SceneError(f"motion[{k}].{key}: missing")
        scene.motion.append(MotionStep(time=step["time"], points=step["points"],
                                       camera_matrix=step.get("camera_matrix")))
    valid = scene.validate()
    if cam is None and valid.num_objects:
        from .camera import frame_bounds  # an omitted camera frames the objects

        pad = max(float(valid.rho.max()), 1e-3) * 1.5
        valid = valid.with_camera(frame_bounds(valid.points.min(0) - pad, valid.points.max(0) + pad,
                                               width=valid.render.width, height=valid.render.height))
    return valid


def _reject_constant(name):
    raise SceneError(f"scene file: {name} is not a valid JSON number")


def load_scene(path: str) -> ValidScene:
    """Read and validate a JSON scene file, version 1 to 3 (SceneError on any problem)."""
    try:
        with open(path, "r", encoding="utf-8") as fh:
            text = fh.read()
    except OSError as exc:
        raise SceneError(f"{path}: cannot read the scene file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise SceneError(f"{path}: not a text (UTF-8) file") from None
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise SceneError(f"{path}: malformed JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise SceneError(f"{path}: nested too deeply to be a scene file") from None
    except ValueError as exc:  # an integer of thousands of digits
        raise SceneError(f"{path}: not a valid scene file ({exc})") from None
    try:
        return scene_from_dict(data)
    except TypeError as exc:  # a dataclass given a wrong shape of value
        raise SceneError(f"{path}: {exc}") from None
    except RecursionError:  # deeply nested values inside a valid structure
        raise SceneError(f"{path}: nested too deeply to be a scene file") from None


def _json_params(model: str, k: float, r0: float, support: float) -> dict:
    """A resolved object's parameters under their JSON names."""
    if model == "dual_layer":
        return {"rigid_radius": r0, "stiffness": k, "influence_radius": support}
    return {"width": k}


_MATERIAL_DEFAULTS = tuple(BlobObject.__dataclass_fields__[k].default for k in _MATERIAL_KEYS)


def _json_material(scene: ValidScene, i: int) -> dict:
    """Object i's material keys, when it is not the default material."""
    if scene.material is None or tuple(scene.material[i].tolist()) == _MATERIAL_DEFAULTS:
        return {}
    return dict(zip(_MATERIAL_KEYS, scene.material[i].tolist()))


def _json_visibility(scene, i: int) -> dict:
    """An object's ray visibility keys, where they are not the default (visible)."""
    bits = 0 if scene.hidden is None else int(scene.hidden[i])
    return {**({"visible_camera": False} if bits & HIDDEN_FROM_CAMERA else {}),
            **({"visible_shadow": False} if bits & HIDDEN_FROM_SHADOWS else {})}


def scene_to_dict(scene: Scene | ValidScene) -> dict:
    """A scene as JSON data of the current version (a Scene is validated first). Object parameters are written
    as resolved, so the file renders the same whatever defaults a later version has."""
    if not isinstance(scene, ValidScene):
        scene = scene.validate()
    cam = scene.camera
    camd = {"type": cam.type, "clip_start": cam.clip_start, "clip_end": cam.clip_end}
    if cam.type == "MATRIX":
        camd["view_matrix"] = np.asarray(cam.view_matrix, float).tolist()
        camd["projection_matrix"] = np.asarray(cam.projection_matrix, float).tolist()
    else:
        camd.update(matrix_world=np.asarray(cam.matrix_world, float).tolist(), sensor_fit=cam.sensor_fit,
                    shift_x=cam.shift_x, shift_y=cam.shift_y)
        if cam.type in ("PERSP", "PANO"):
            camd.update(lens=cam.lens, sensor_width=cam.sensor_width, sensor_height=cam.sensor_height)
        else:
            camd["ortho_scale"] = cam.ortho_scale
        if cam.type == "PANO":
            camd["panorama"] = dict(vars(cam.panorama))
            if cam.view_window is not None:
                camd["view_window"] = list(cam.view_window)
    if cam.dof is not None:
        camd["dof"] = dict(vars(cam.dof))
        if cam.type == "MATRIX":  # (its aperture follows the lens)
            camd["lens"] = cam.lens
    d = scene.deformation
    dfm = {"c": d.c, "m": d.m, "h": d.h, "iso": d.iso, "kappa": d.kappa, "a": d.a, "w_ratio": d.w_ratio}
    if d.w is not None:
        dfm["w"] = d.w
    if d.preserve_volume:
        dfm["preserve_volume"] = True
    render = {"width": scene.render.width, "height": scene.render.height, "samples": scene.render.samples}
    if scene.render.step is not None:
        render["step"] = scene.render.step
    if scene.render.tol is not None:
        render["tol"] = scene.render.tol
    if scene.render.step_scale != 1.0:
        render["step_scale"] = scene.render.step_scale
    if scene.render.marching != "PAPER":
        render["marching"] = scene.render.marching
    if not scene.render.film_transparent:
        render["film_transparent"] = False
        render["film_color"] = list(scene.render.film_color)
    widths = scene.object_widths()
    objects = [{"name": scene.names[i], "points": pts.tolist(), "cyclic": bool(scene.cyclic[i]),
                "params": _json_params(scene.model, *scene.params[i, :3].tolist()),
                "color": scene.color[i].tolist(), "pass_index": int(scene.pass_index[i]),
                **({"holdout": True} if scene.holdout[i] else {}),
                **_json_visibility(scene, i),
                **({"widths": widths[i].tolist()} if widths[i] is not None and np.any(widths[i] != 1.0) else {}),
                **_json_material(scene, i)}
               for i, pts in enumerate(scene.object_points())]
    out = {"version": VERSION, "model": scene.model, "deformation": dfm, "camera": camd, "render": render,
           "objects": objects}
    if scene.lit:
        out["lighting"] = scene.lighting
        out["lights"] = [{**vars(li), "matrix_world": np.asarray(li.matrix_world, float).tolist(),
                          "color": list(li.color)} for li in scene.lights]
        out["world"] = {"color": list(scene.world.color), "occlusion": scene.world.occlusion}
    if scene.motion:
        out["motion"] = [{"time": m.time, "points": m.points.tolist(),
                          **({} if m.camera_matrix is None else {"camera_matrix": m.camera_matrix.tolist()})}
                         for m in scene.motion]
    return out


def save_scene(scene: Scene | ValidScene, path: str) -> None:
    data = scene_to_dict(scene)

    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=1)
            fh.write("\n")

    atomic_write(path, write)
