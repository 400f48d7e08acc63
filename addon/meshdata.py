"""The deformed blobs as Blender mesh data (backend/mesh.py makes the triangles): the backend
scene of the evaluated blobs, its mesh, the mesh datablock's vertices, faces, normals and
attributes (`blob`, `blob_face`, `Blob Color`, `velocity`) set by foreach_set, and a material
slot per blob."""

from __future__ import annotations

import bpy
import numpy as np

from ..backend.camera import Camera
from ..backend.checks import SceneError
from . import gather, runtime

SLOTS_KEY = "skeleton_blobs_slots"  # the live object's blob names, in material slot order


def blob_scene(depsgraph, for_render: bool = False):
    """The validated backend scene of the evaluated blobs (no camera needed: a default one)."""
    snap = gather.build_scene(depsgraph, Camera(), 64, 64, 1, for_render=for_render)
    if not snap.objects and not snap.point_blobs:
        raise SceneError("no enabled blobs in the scene")
    return snap.validate()


def extract(depsgraph, voxel: float = 0.0, separate: bool = False, for_render: bool = False):
    """(backend Mesh, ValidScene) of the current frame, on the scene's device."""
    from ..backend import mesh as backend_mesh

    snap = blob_scene(depsgraph, for_render=for_render)
    renderer = runtime.get_renderer(depsgraph.scene.skeleton_blobs.device)
    return backend_mesh.extract(renderer, snap, voxel=voxel or None, separate=separate), snap


def blob_material(name: str, color) -> bpy.types.Material:
    mat = bpy.data.materials.get(name)
    if mat is None:
        mat = bpy.data.materials.new(name)
        mat.diffuse_color = (*[float(c) for c in color], 1.0)
        if bpy.app.version < (5, 0, 0) and not mat.use_nodes:  # 5.0+: always nodes
            mat.use_nodes = True
        bsdf = mat.node_tree.nodes.get("Principled BSDF") if mat.node_tree else None
        if bsdf is not None:
            bsdf.inputs["Base Color"].default_value = (*[float(c) for c in color], 1.0)
    return mat


def fill_mesh(me: bpy.types.Mesh, mesh, material_index=None, velocity=None):
    """Replace me's geometry with the backend Mesh: positions, triangles, smooth shading with the
    analytic normals, and the attributes `blob` and `Blob Color` (and `velocity`, when given)."""
    me.clear_geometry()
    v, t = mesh.vertices, mesh.triangles
    nv, nt = len(v), len(t)
    if nv:
        me.vertices.add(nv)
        _set_builtin(me, "position", "vector", me.vertices, "co", np.ascontiguousarray(v, np.float32).ravel())
        me.loops.add(3 * nt)
        _set_builtin(me, ".corner_vert", "value", me.loops, "vertex_index", np.ascontiguousarray(t, np.int32).ravel())
        me.polygons.add(nt)
        me.polygons.foreach_set("loop_start", np.arange(0, 3 * nt, 3, dtype=np.int32))
        sharp = me.attributes.get("sharp_face")  # smooth shading: no sharp faces (Blender 4.1 on)
        if sharp is not None:
            me.attributes.remove(sharp)
        if material_index is not None:
            me.polygons.foreach_set("material_index", np.asarray(material_index, np.int32))
    me.update(calc_edges=True)
    _set_attribute(me, "blob", "INT", "POINT", mesh.vertex_blob, "value")
    _set_attribute(me, "blob_face", "INT", "FACE", mesh.triangle_blob, "value")
    rgba = np.concatenate([mesh.vertex_colors, np.ones((nv, 1), np.float32)], axis=1)
    _set_attribute(me, "Blob Color", "FLOAT_COLOR", "POINT", rgba, "color")
    if velocity is not None:
        _set_attribute(me, "velocity", "FLOAT_VECTOR", "POINT", velocity, "vector")
    elif me.attributes.get("velocity") is not None:
        me.attributes.remove(me.attributes["velocity"])
    if nv:
        set_vertex_normals(me, np.asarray(mesh.normals, np.float32).reshape(-1, 3))
    me.update()


def set_vertex_normals(me, normals: np.ndarray) -> None:
    """The mesh's custom normals, one per vertex: through the `custom_normal` attribute where
    Blender reads one (5.x: foreach_set, some 20 times quicker), else through
    normals_split_custom_set_from_vertices."""
    attr = me.attributes.get("custom_normal")
    if attr is not None:
        me.attributes.remove(attr)
    if bpy.app.version >= (5, 0, 0):
        attr = me.attributes.new("custom_normal", "FLOAT_VECTOR", "POINT")
        attr.data.foreach_set("vector", normals.ravel())
        if me.has_custom_normals:
            return
        me.attributes.remove(me.attributes["custom_normal"])
    if hasattr(me, "normals_split_custom_set_from_vertices"):
        me.normals_split_custom_set_from_vertices(normals.tolist())


def _set_builtin(me, attribute: str, field: str, collection, prop: str, values):
    """Write a mesh's built-in array through its attribute (Blender 4.x: `position`,
    `.corner_vert`), hundreds of times quicker than the collection's foreach_set for the corners;
    through the collection where the attribute is missing."""
    attr = me.attributes.get(attribute)
    if attr is not None and len(attr.data) * (3 if field == "vector" else 1) == len(values):
        attr.data.foreach_set(field, values)
    else:
        collection.foreach_set(prop, values)


def _set_attribute(me, name, kind, domain, values, field):
    attr = me.attributes.get(name)
    if attr is not None and (attr.data_type != kind or attr.domain != domain):
        me.attributes.remove(attr)
        attr = None
    if attr is None:
        attr = me.attributes.new(name, kind, domain)
    if len(attr.data):
        attr.data.foreach_set(field, np.ascontiguousarray(values).ravel())


def materials_for(ob, mesh) -> np.ndarray:
    """The live object's slot per blob name (new blobs get a new slot and material); returns the
    material index of each triangle."""
    names = list(ob.get(SLOTS_KEY, []))
    me = ob.data
    for b in mesh.blobs():
        name = mesh.names[b]
        if name not in names:
            names.append(name)
            me.materials.append(blob_material(f"{name} (blob)", mesh.colors[b]))
    ob[SLOTS_KEY] = names
    slot = {name: i for i, name in enumerate(names)}
    lookup = np.array([slot.get(n, 0) for n in mesh.names], np.int32)
    return lookup[mesh.triangle_blob] if len(mesh.triangle_blob) else np.zeros(0, np.int32)
