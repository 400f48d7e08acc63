"""The scene's meshes beside the blobs (docs/math.md 14): triangle meshes in their own space,
shared by the instances that place them in the world with a look per material slot. Plain
arrays; `meshtrace.py` puts them on the device."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .checks import MAX_MAGNITUDE, SceneError, check_flag, check_int, check_matrix4, check_rgb, check_unit, printable

MAX_TRIANGLES = 50_000_000  # a scene's triangles, all meshes together (each instance shares its mesh's)
MAX_INSTANCES = 10_000_000


def _frozen(a: np.ndarray) -> np.ndarray:
    """A read-only copy (a validated mesh's arrays are its own: the renderer may keep them)."""
    a = np.array(a)
    a.setflags(write=False)
    return a


@dataclass
class Look:
    """A material slot as the engine reads it: Blender's Principled BSDF colour, roughness,
    metallic, IOR and Specular IOR Level (as a blob's, BlobObject)."""

    color: tuple = (0.8, 0.8, 0.8)
    roughness: float = 0.5
    metallic: float = 0.0
    ior: float = 1.5
    specular: float = 0.5
    program: int = -1  # a textured material: an index into Scene.programs (-1: none)

    def validate(self, path: str) -> None:
        self.color = check_rgb(f"{path}.color", self.color)
        self.roughness = check_unit(f"{path}.roughness", self.roughness)
        self.metallic = check_unit(f"{path}.metallic", self.metallic)
        self.ior = float(self.ior)
        if not 1.0 <= self.ior <= 1000.0:
            raise SceneError(f"{path}.ior: expected 1 to 1000, got {self.ior:g}")
        self.specular = float(self.specular)
        if not 0.0 <= self.specular <= MAX_MAGNITUDE:
            raise SceneError(f"{path}.specular: expected a number >= 0, got {self.specular:g}")
        self.program = check_int(f"{path}.program", self.program, -1, 2 ** 31 - 1)


@dataclass
class SceneMesh:
    """One mesh: vertices (V, 3) and triangles (T, 3) in its own space, each triangle corner's
    normal (T, 3, 3; None: every triangle flat) as Blender has them (custom normals included),
    which triangles are smooth (T,; None: all where there are normals), and each triangle's
    material slot (T,; None: slot 0). A flat triangle shades with its own normal, as Cycles
    does. `key` names it for the renderer's BVH cache (the datablock): the same key with the
    same triangles is refitted, not rebuilt, when its vertices move."""

    key: str
    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray | None = None
    smooth: np.ndarray | None = None
    slots: np.ndarray | None = None
    uvs: np.ndarray | None = None  # (T, 3, 2): each corner's UV (the active render UV map), for UV coordinates
    _checked: tuple | None = field(default=None, init=False, repr=False, compare=False)

    def _arrays(self) -> tuple:
        return self.vertices, self.triangles, self.normals, self.smooth, self.slots, self.uvs

    def validate(self, path: str) -> None:
        """Check and freeze the arrays (read-only copies); a mesh validated before whose arrays
        are still those copies is not checked again (a viewport's mesh kept from frame to frame)."""
        if self._checked is not None and all(a is b for a, b in zip(self._checked, self._arrays())):
            return
        if not isinstance(self.key, str):
            raise SceneError(f"{path}.key: expected a string")
        v = np.asarray(self.vertices, np.float64)
        t = np.asarray(self.triangles)
        if v.ndim != 2 or v.shape[1] != 3:
            raise SceneError(f"{path}.vertices: expected (V, 3) numbers, got shape {v.shape}")
        if t.ndim != 2 or t.shape[1] != 3 or not np.issubdtype(t.dtype, np.integer):
            raise SceneError(f"{path}.triangles: expected (T, 3) integers, got shape {t.shape}")
        if len(t) and (t.min() < 0 or t.max() >= len(v)):
            raise SceneError(f"{path}.triangles: a vertex index is outside 0..{len(v) - 1}")
        if not (np.all(np.isfinite(v)) and (not len(v) or np.abs(v).max() <= MAX_MAGNITUDE)):
            raise SceneError(f"{path}.vertices: a vertex is not finite or beyond {MAX_MAGNITUDE:g}")
        self.vertices = _frozen(v)
        self.triangles = _frozen(np.ascontiguousarray(t, np.int32))
        if self.normals is not None:
            n = np.asarray(self.normals, np.float64)
            if n.shape != (len(t), 3, 3):
                raise SceneError(f"{path}.normals: expected (T, 3, 3) corner normals, got shape {n.shape}")
            self.normals = _frozen(np.where(np.isfinite(n), n, 0.0))  # a broken normal: the face's (kernel)
        if self.smooth is not None:
            sm = np.asarray(self.smooth)
            if sm.shape != (len(t),):
                raise SceneError(f"{path}.smooth: expected one flag per triangle")
            self.smooth = _frozen(sm.astype(bool))
        if self.slots is not None:
            s = np.asarray(self.slots)
            if s.shape != (len(t),) or not np.issubdtype(s.dtype, np.integer):
                raise SceneError(f"{path}.slots: expected one material slot per triangle")
            self.slots = _frozen(np.maximum(s, 0).astype(np.int32))
        if self.uvs is not None:
            uv = np.asarray(self.uvs, np.float64)
            if uv.shape != (len(t), 3, 2):
                raise SceneError(f"{path}.uvs: expected (T, 3, 2) corner UVs, got shape {uv.shape}")
            self.uvs = _frozen(np.where(np.isfinite(uv), uv, 0.0))
        self._checked = self._arrays()


@dataclass
class MeshInstance:
    """One placement of scene mesh `mesh` (an index into Scene.meshes): its world matrix, its
    looks (a Look per material slot; a slot past the last takes the last), and Blender's
    object settings the engine honours."""

    name: str
    mesh: int
    matrix_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    looks: list = field(default_factory=lambda: [Look()])
    pass_index: int = 0
    holdout: bool = False
    visible_camera: bool = True
    visible_shadow: bool = True

    def validate(self, path: str, n_meshes: int) -> None:
        self.mesh = check_int(f"{path}.mesh", self.mesh, 0, max(n_meshes - 1, 0))
        if n_meshes == 0:
            raise SceneError(f"{path}.mesh: the scene has no meshes")
        self.matrix_world = check_matrix4(f"{path}.matrix_world", self.matrix_world)
        if abs(np.linalg.det(self.matrix_world[:3, :3])) < 1e-30:
            raise SceneError(f"{path}: its matrix has zero scale")
        if not isinstance(self.looks, (list, tuple)) or not self.looks:
            raise SceneError(f"{path}.looks: expected one look or more")
        for k, look in enumerate(self.looks):
            if not isinstance(look, Look):
                raise SceneError(f"{path}.looks[{k}]: expected a look")
            look.validate(f"{path}.looks[{k}]")
        self.pass_index = check_int(f"{path}.pass_index", self.pass_index, 0, 2 ** 31 - 1)
        self.holdout = check_flag(f"{path}.holdout", self.holdout)
        self.visible_camera = check_flag(f"{path}.visible_camera", self.visible_camera)
        self.visible_shadow = check_flag(f"{path}.visible_shadow", self.visible_shadow)


# ValidMeshes.flags' bits, as kernels.data's MESH_* read them
HOLDOUT = 1
NO_CAMERA = 2
NO_SHADOW = 4


@dataclass(frozen=True, eq=False)
class ValidMeshes:
    """The scene's meshes and instances as validate_meshes checked them, in arrays."""

    meshes: tuple  # SceneMesh, validated
    names: tuple  # each instance's name
    mesh: np.ndarray  # (I,) int32: the instance's mesh
    matrix: np.ndarray  # (I, 4, 4) float64: its world matrix
    flags: np.ndarray  # (I,) int32: HOLDOUT | NO_CAMERA | NO_SHADOW
    pass_index: np.ndarray  # (I,) int64
    look_start: np.ndarray  # (I,) int32: its first row of the looks
    look_count: np.ndarray  # (I,) int32
    color: np.ndarray  # (L, 3) float64: every look's colour
    material: np.ndarray  # (L, 4) float64: roughness, metallic, IOR, Specular IOR Level
    program: np.ndarray  # (L,) int32: every look's program (-1: none)

    @property
    def count(self) -> int:
        return len(self.names)

    def world_vertices(self, i: int) -> np.ndarray:
        """Instance i's vertices in the world."""
        m = self.matrix[i]
        return self.meshes[self.mesh[i]].vertices @ m[:3, :3].T + m[:3, 3]


def validate_meshes(meshes, instances) -> ValidMeshes | None:
    """Scene.meshes and Scene.mesh_instances checked (SceneError names the first bad value), or
    None where there are no instances."""
    if not isinstance(meshes, (list, tuple)) or not isinstance(instances, (list, tuple)):
        raise SceneError("meshes, mesh_instances: expected lists")
    for k, m in enumerate(meshes):
        if not isinstance(m, SceneMesh):
            raise SceneError(f"meshes[{k}]: expected a scene mesh")
        m.validate(f"meshes[{k}] ({printable(m.key)})")
    if sum(len(m.triangles) for m in meshes) > MAX_TRIANGLES:
        raise SceneError(f"meshes: more than {MAX_TRIANGLES:,} triangles")
    if len(instances) > MAX_INSTANCES:
        raise SceneError(f"mesh_instances: more than {MAX_INSTANCES:,} instances")
    if not instances:
        return None
    for k, inst in enumerate(instances):
        if not isinstance(inst, MeshInstance):
            raise SceneError(f"mesh_instances[{k}]: expected a mesh instance")
        inst.validate(f"mesh_instances[{k}] ({printable(str(inst.name))})", len(meshes))
    looks = [look for inst in instances for look in inst.looks]
    counts = np.array([len(inst.looks) for inst in instances], np.int32)
    return ValidMeshes(
        meshes=tuple(meshes), names=tuple(str(inst.name) for inst in instances),
        mesh=np.array([inst.mesh for inst in instances], np.int32),
        matrix=np.array([inst.matrix_world for inst in instances], np.float64).reshape(-1, 4, 4),
        flags=np.array([HOLDOUT * inst.holdout + NO_CAMERA * (not inst.visible_camera)
                        + NO_SHADOW * (not inst.visible_shadow) for inst in instances], np.int32),
        pass_index=np.array([inst.pass_index for inst in instances], np.int64),
        look_start=(np.cumsum(counts) - counts).astype(np.int32), look_count=counts,
        color=np.array([look.color for look in looks], np.float64).reshape(-1, 3),
        material=np.array([(look.roughness, look.metallic, look.ior, look.specular) for look in looks],
                          np.float64).reshape(-1, 4),
        program=np.array([look.program for look in looks], np.int32))
