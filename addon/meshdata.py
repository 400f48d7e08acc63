"""The deformed blobs as Blender mesh data (backend/mesh.py makes the triangles): the backend
scene of the evaluated blobs, its mesh, the mesh datablock's vertices, faces, normals and
attributes (`blob`, `blob_face`, `Blob Color`, `velocity`; for textured blobs the coordinates
of meshmaterials.py) set by foreach_set, and a material slot per blob: the blob's own material
(its mesh copy where it reads coordinates), else one of its colour."""

from __future__ import annotations

import bpy
import numpy as np

from ..backend.camera import Camera
from ..backend.checks import SceneError
from . import gather, runtime
from .meshmaterials import COORDINATE_ATTRIBUTES, UV_MAP, coordinates_read, is_ours, mesh_material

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
    """A material of a blob's colour for its mesh (one per name, tagged as the add-on's)."""
    mat = bpy.data.materials.get(name)
    if mat is None:
        mat = bpy.data.materials.new(name)
        mat["skeleton_blobs_blob"] = True
        mat.diffuse_color = (*[float(c) for c in color], 1.0)
        if bpy.app.version < (5, 0, 0) and not mat.use_nodes:  # 5.0+: always nodes
            mat.use_nodes = True
        bsdf = mat.node_tree.nodes.get("Principled BSDF") if mat.node_tree else None
        if bsdf is not None:
            bsdf.inputs["Base Color"].default_value = (*[float(c) for c in color], 1.0)
    return mat


def source_material(name: str):
    """The material of the blob `name` names (an object's, an instance's "object (parent)" or a
    curve's "object[spline]"), or None."""
    for key in (name, name.split(" (")[0], name.split("[")[0]):
        ob = bpy.data.objects.get(key)
        if ob is not None and getattr(ob, "skeleton_blob", None) is not None:
            return gather.blob_material(ob, ob.skeleton_blob)
    return None


def material_of(name: str, color, made=None):
    """The material a mesh of blob `name` (of colour `color`) uses (see the module's text);
    `made`: a dict of the mesh materials made so far for this mesh (by source material)."""
    source = source_material(name)
    if source is None:
        return blob_material(f"{name} (blob)", color)
    if made is None or source.name not in made:
        mat = mesh_material(source)
        if made is None:
            return mat
        made[source.name] = mat
    return made[source.name]


def coordinates(snap, mesh, materials):
    """The corners' texture coordinates of a mesh of the scene snap's blobs (texcoords) that its
    materials read, or None (none read, or no blob has a program)."""
    from ..backend.texcoords import corner_coordinates

    keys = set().union(*(coordinates_read(m) for m in materials if m is not None)) if materials else set()
    if not len(mesh.triangles) or not keys:
        return None
    return corner_coordinates(snap, mesh.vertices, mesh.normals, mesh.triangles, mesh.triangle_blob, mesh.vertex_blob,
                              keys)


def fill_mesh(me: bpy.types.Mesh, mesh, material_index=None, velocity=None, coords=None):
    """Replace me's geometry with the backend Mesh: positions, triangles, smooth shading with the
    analytic normals, and the attributes `blob` and `Blob Color` (and `velocity`, and the texture
    coordinates `coords` of coordinates(), when given)."""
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
    coords = coords if coords is not None and nt else {}
    for key, name in COORDINATE_ATTRIBUTES.items():
        if key.lower() in coords:
            _set_attribute(me, name, "FLOAT_VECTOR", "CORNER", coords[key.lower()], "vector")
        elif me.attributes.get(name) is not None:
            me.attributes.remove(me.attributes[name])
    if "uv" in coords:
        uv = me.uv_layers.get(UV_MAP) or me.uv_layers.new(name=UV_MAP)
        uv.data.foreach_set("uv", np.ascontiguousarray(coords["uv"], np.float32).ravel())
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
    """The live object's slot per blob name (new blobs get a new slot; a slot holding a material
    the add-on made follows its blob's material, one the user put there stays); returns the
    material index of each triangle."""
    names = list(ob.get(SLOTS_KEY, []))
    me = ob.data
    made = {}  # (many blobs share a material: its copy is looked at once)
    for b in mesh.blobs():
        name = mesh.names[b]
        want = material_of(name, mesh.colors[b], made)
        if name not in names:
            names.append(name)
            me.materials.append(want)
        else:
            k = names.index(name)
            if k < len(me.materials) and me.materials[k] is not want and (me.materials[k] is None
                                                                          or is_ours(me.materials[k])):
                me.materials[k] = want
    ob[SLOTS_KEY] = names
    slot = {name: i for i, name in enumerate(names)}
    lookup = np.array([slot.get(n, 0) for n in mesh.names], np.int32)
    return lookup[mesh.triangle_blob] if len(mesh.triangle_blob) else np.zeros(0, np.int32)
