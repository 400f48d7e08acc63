"""The scene's meshes beside the blobs (docs/math.md 14): every visible object with geometry that
is not a blob (meshes, and curves, surfaces, text and metaballs through their evaluated mesh;
geometry-nodes and collection instances sharing one mesh each), as backend SceneMesh and
MeshInstance, read in bulk (foreach_get)."""

from __future__ import annotations

import bpy
import numpy as np

from ...backend.checks import SceneError, printable
from ...backend.scenemeshes import Look, MeshInstance, SceneMesh
from .common import holdouts, ray_visibility, render_hidden, to_matrix
from .looks import material_look

# object types whose geometry is drawn (hair curves, point clouds, volumes and grease pencil are
# not: engine.unhonoured names them)
MESH_TYPES = ("MESH", "CURVE", "SURFACE", "FONT", "META")
DEFAULT_LOOK = (0.8, 0.8, 0.8)  # a slot without a material: Cycles' default surface's grey


def _is_blob(ob) -> bool:
    blob = getattr(ob, "skeleton_blob", None)
    return ob.type in ("EMPTY", "CURVE") and blob is not None and blob.enabled


def is_scene_mesh(ob) -> bool:
    """Whether the engine draws this evaluated object as a scene mesh, as Cycles draws geometry:
    its data a mesh (a curve's or a text's comes as an instance of its own, from the object),
    or a surface or metaball (through to_mesh); never a blob, nor a Live Mesh (the blobs
    themselves, for other engines)."""
    if ob.type not in MESH_TYPES or _is_blob(ob.original):
        return False
    if getattr(getattr(ob.original, "skeleton_blobs_mesh", None), "live", False):
        return False
    return ob.type in ("SURFACE", "META") or isinstance(ob.data, bpy.types.Mesh)


def _read(me, key: str) -> SceneMesh | None:
    """A Blender mesh as a SceneMesh: its loop triangles, vertices, corner normals (custom
    normals included), smooth faces, material indices and render UV map; None without triangles."""
    tris = me.loop_triangles
    nt = len(tris)
    if nt == 0:
        return None
    nv = len(me.vertices)
    vertices = np.empty(nv * 3, np.float32)
    me.vertices.foreach_get("co", vertices)
    corners = np.empty(nt * 3, np.int32)
    tris.foreach_get("vertices", corners)
    loops = np.empty(nt * 3, np.int32)
    tris.foreach_get("loops", loops)
    slots = np.empty(nt, np.int32)
    tris.foreach_get("material_index", slots)
    polygon = np.empty(nt, np.int32)
    tris.foreach_get("polygon_index", polygon)
    smooth_faces = np.empty(len(me.polygons), bool)
    me.polygons.foreach_get("use_smooth", smooth_faces)
    normals = np.empty(len(me.loops) * 3, np.float32)
    me.corner_normals.foreach_get("vector", normals)
    uvs = None
    layer = next((uv for uv in me.uv_layers if uv.active_render), None) or me.uv_layers.active
    if layer is not None:  # the UV map Cycles renders with
        uv = np.empty(len(me.loops) * 2, np.float32)
        layer.data.foreach_get("uv", uv)
        uvs = uv.reshape(-1, 2)[loops].reshape(-1, 3, 2)
    return SceneMesh(key=key, vertices=vertices.reshape(-1, 3).astype(np.float64),
                     triangles=corners.reshape(-1, 3), normals=normals.reshape(-1, 3)[loops].reshape(-1, 3, 3),
                     smooth=smooth_faces[polygon], slots=slots, uvs=uvs)


def _read_object(ob, data, key: str, name: str, report):
    """The object's mesh (its data, or through to_mesh) as a SceneMesh, validated (the
    renderer keeps validated meshes as they are); None without triangles or where it cannot be
    read (said in a warning)."""
    try:
        if isinstance(data, bpy.types.Mesh):
            mesh = _read(data, key)
        else:
            me = ob.to_mesh()
            try:
                mesh = _read(me, key) if me is not None else None
            finally:
                ob.to_mesh_clear()
        if mesh is not None:
            mesh.validate(f"the mesh of {printable(name)}")
        return mesh
    except (RuntimeError, AttributeError, SceneError) as exc:  # a broken object must not break the frame
        if report:
            report({"WARNING"}, f"Skeleton Blobs: cannot read the geometry of {printable(name)} ({exc})")
        return None


def _looks(ob, programs=None) -> list:
    """A Look per material slot of the object (Cycles' grey for an empty slot or none), with its
    textured material's program (programs: a nodes.Programs)."""
    slots = [s.material for s in getattr(ob, "material_slots", ())]
    return ([Look(**material_look(mat, DEFAULT_LOOK), program=programs.index(mat) if programs else -1)
             for mat in slots] or [Look(color=DEFAULT_LOOK)])


class MeshCache:
    """The viewport's scene meshes as last read, kept until their geometry changes (the
    depsgraph says so, or the frame or the file changes): Rendered shading then reads only what
    changed, and the renderer finds the same SceneMesh and keeps its BVH as it is. F12 reads
    afresh (its depsgraph evaluates render settings)."""

    def __init__(self):
        self._meshes = {}  # (object name, data name, data pointer) -> SceneMesh or None (no triangles)

    def get(self, ident):
        return self._meshes.get(ident, False)

    def put(self, ident, mesh) -> None:
        self._meshes[ident] = mesh

    def clear(self) -> None:
        self._meshes.clear()

    def keep(self, idents) -> None:
        """Forget every mesh but these (a frame's: an object gone, or re-evaluated elsewhere)."""
        for ident in set(self._meshes) - set(idents):
            del self._meshes[ident]

    def forget_changed(self, depsgraph) -> None:
        """Drop the meshes whose object or data the depsgraph updated in geometry (a modifier,
        an edit, a shape key, a material's slots)."""
        if not self._meshes or depsgraph is None:
            return
        names = set()
        for u in depsgraph.updates:
            if u.is_updated_geometry or isinstance(u.id, (bpy.types.Mesh, bpy.types.Curve, bpy.types.MetaBall)):
                names.add(u.id.original.name if hasattr(u.id, "original") else u.id.name)
        if names:
            for ident in [i for i in self._meshes if i[0] in names or i[1] in names]:
                del self._meshes[ident]


VIEWPORT_MESHES = MeshCache()


def gather_meshes(depsgraph, report=None, for_render: bool = False, include=None, cache: MeshCache | None = None,
                  programs=None):
    """(meshes, instances) of every visible scene mesh in the depsgraph (is_scene_mesh). An
    object's geometry is read once, however many instances show it (and with `cache`, once
    until it changes); `for_render` and `include` as gather_objects', programs as gather_blobs'."""
    hidden = render_hidden(depsgraph.scene) if for_render else None
    held = holdouts(depsgraph)
    meshes, instances, index = [], [], {}
    for inst in depsgraph.object_instances:
        ob = inst.object
        if ob is None or not is_scene_mesh(ob) or (inst.is_instance and inst.parent is not None
                                                   and _is_blob(inst.parent.original)):
            continue  # (a blob curve's bevel comes as an instance of it: the blob is drawn instead)
        source = inst.parent if inst.is_instance and inst.parent else ob
        if hidden is not None and (hidden(source) or (inst.is_instance and ob.original.hide_render)):
            continue
        if include is not None and not include(source.original):
            continue
        m = to_matrix(inst.matrix_world)
        own = not inst.is_instance or (inst.parent is not None and inst.parent.name == ob.name)  # (a text's mesh)
        name = ob.name if own else f"{ob.name} ({inst.parent.name if inst.parent else 'instance'})"
        if not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3])) < 1e-30:
            if report:
                report({"WARNING"}, f"Skeleton Blobs: {printable(name)} has a non-finite or zero-scale transform "
                                    "and is not drawn")
            continue
        data = ob.data
        ident = (ob.name, getattr(data, "name", ""), data.as_pointer() if data is not None else 0)
        k = index.get(ident)
        if k is None:
            key = f"{ob.name}/{getattr(data, 'name', '')}"
            mesh = cache.get(ident) if cache is not None else False
            if mesh is False:
                mesh = _read_object(ob, data, key, name, report)
                if cache is not None:
                    cache.put(ident, mesh)
            k = index[ident] = len(meshes) if mesh is not None else -1
            if mesh is not None:
                meshes.append(mesh)
        if k < 0:
            continue
        holdout = bool(getattr(ob.original, "is_holdout", False)) or ob.original.name in held or (
            inst.is_instance and inst.parent is not None and inst.parent.original.name in held)
        instances.append(MeshInstance(name=name, mesh=k, matrix_world=m, looks=_looks(ob, programs),
                                      pass_index=int(getattr(ob, "pass_index", 0)), holdout=holdout,
                                      **ray_visibility(ob)))
    if cache is not None:
        cache.keep(index)
    return meshes, instances
