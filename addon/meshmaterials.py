"""The blobs' meshes' materials (Convert, Live Mesh): a textured blob's own material, read through
the mesh's coordinate attributes, so that Cycles paints the mesh as the engine paints the blob
(docs/math.md 15).

On a blob, Generated, Object and Normal coordinates are the blob's own space; on one mesh of many
blobs they would be the mesh's. So a mesh's corners carry the attributes `blob_generated`,
`blob_object` and `blob_normal`, each corner its own triangle's blob's (backend/texcoords.py),
and the UV map `UVMap`, the blobs' parametric UV. Each textured material gets a copy, `<name>
(mesh)`, whose Texture Coordinate outputs read those attributes instead, as do the textures
that default to Generated coordinates. The copy follows its material: it is made again when the
material's nodes change."""

from __future__ import annotations

import bpy

COORDINATE_ATTRIBUTES = {"Generated": "blob_generated", "Object": "blob_object", "Normal": "blob_normal"}
UV_MAP = "UVMap"
SOURCE_KEY = "skeleton_blobs_source"  # a copy's material, and SIGNATURE_KEY its nodes' state then
SIGNATURE_KEY = "skeleton_blobs_signature"
# textures whose unlinked Vector is Generated coordinates (an image's is the UV map: left alone)
GENERATED_DEFAULT = {"ShaderNodeTexNoise", "ShaderNodeTexVoronoi", "ShaderNodeTexChecker", "ShaderNodeTexGradient",
                     "ShaderNodeTexWave", "ShaderNodeTexMagic", "ShaderNodeTexBrick", "ShaderNodeTexMusgrave",
                     "ShaderNodeTexWhiteNoise", "ShaderNodeTexGabor"}


def _value(socket):
    v = getattr(socket, "default_value", None)
    return tuple(v) if hasattr(v, "__len__") and not isinstance(v, str) else v


def _signature(tree, seen=None) -> str:
    """The state of a node tree (and of the groups it uses) that a copy must follow: nodes, their
    settings and inputs' values, links."""
    seen = set() if seen is None else seen
    if tree is None or tree.name in seen:
        return ""
    seen.add(tree.name)
    parts = []
    for node in tree.nodes:
        props = tuple((p.identifier, str(getattr(node, p.identifier, None))) for p in node.bl_rna.properties
                      if not p.is_readonly and p.type in {"ENUM", "BOOLEAN", "INT", "FLOAT", "POINTER"}
                      and p.identifier not in {"location", "location_absolute", "width", "height", "select",
                                               "parent", "color", "hide"})
        ramp = getattr(node, "color_ramp", None)
        if ramp is not None:
            props += (ramp.interpolation, ramp.color_mode, tuple((e.position, tuple(e.color)) for e in ramp.elements))
        parts.append((node.bl_idname, node.name, props, tuple(_value(s) for s in node.inputs)))
        if getattr(node, "node_tree", None) is not None:
            parts.append(_signature(node.node_tree, seen))
    parts.append(tuple((lk.from_node.name, lk.from_socket.identifier, lk.to_node.name, lk.to_socket.identifier,
                        lk.is_muted) for lk in tree.links))
    return str(hash(repr(parts)))


def _attribute(tree, name, cache):
    """The tree's Attribute node reading `name` (one per name and tree)."""
    if (tree.name, name) not in cache:
        node = tree.nodes.new("ShaderNodeAttribute")
        node.attribute_type, node.attribute_name = "GEOMETRY", name
        node.label = f"Skeleton Blobs: {name}"
        cache[tree.name, name] = node
    return cache[tree.name, name]


def _rewire(tree, cache, copied) -> bool:
    """Texture Coordinate's Generated, Object and Normal, and the Generated default of textures,
    read from the mesh's attributes in this tree and, copied, in its groups; whether anything was."""
    changed = False
    for node in list(tree.nodes):
        if node.bl_idname == "ShaderNodeTexCoord":
            for out, attr in COORDINATE_ATTRIBUTES.items():
                for target in [lk.to_socket for lk in node.outputs[out].links]:
                    tree.links.new(_attribute(tree, attr, cache).outputs["Vector"], target)  # (replaces the link)
                    changed = True
        elif node.bl_idname in GENERATED_DEFAULT:
            vector = node.inputs.get("Vector")
            if vector is not None and vector.enabled and not vector.is_linked:
                tree.links.new(_attribute(tree, COORDINATE_ATTRIBUTES["Generated"], cache).outputs["Vector"], vector)
                changed = True
        elif node.bl_idname == "ShaderNodeGroup" and node.node_tree is not None:
            group = copied.get(node.node_tree.name)
            if group is None:
                group = node.node_tree.copy()
                if _rewire(group, cache, copied):
                    copied[node.node_tree.name] = group
                else:
                    bpy.data.node_groups.remove(group)
                    copied[node.node_tree.name] = group = node.node_tree
            if group is not node.node_tree:
                node.node_tree = group
                changed = True
    return changed


def mesh_material(mat):
    """The material a blob's mesh uses for a blob of material `mat`: its copy reading the mesh's
    coordinate attributes where it reads coordinates, else `mat` itself (None: None)."""
    tree = getattr(mat, "node_tree", None)
    if mat is None or tree is None or mat.get(SOURCE_KEY):
        return mat
    signature = _signature(tree)
    name = f"{mat.name} (mesh)"
    copy = bpy.data.materials.get(name)
    if copy is not None and copy.get(SOURCE_KEY) == mat.name and copy.get(SIGNATURE_KEY) == signature:
        return copy
    fresh = mat.copy()
    if not _rewire(fresh.node_tree, {}, {}):
        bpy.data.materials.remove(fresh)
        return mat
    fresh[SOURCE_KEY], fresh[SIGNATURE_KEY] = mat.name, signature
    if copy is not None and copy.get(SOURCE_KEY) == mat.name:  # made again: every slot follows
        copy.user_remap(fresh)
        bpy.data.materials.remove(copy)
    fresh.name = name
    return fresh


def coordinates_read(mat, seen=None) -> set:
    """Which of the blobs' coordinates (backend/texcoords.KEYS) a mesh's material reads: through
    Texture Coordinate or the attributes of its mesh copy, a texture's Generated default, an
    image's or UV Map's UVs."""
    tree = mat if isinstance(mat, bpy.types.NodeTree) else getattr(mat, "node_tree", None)
    seen = set() if seen is None else seen
    if tree is None or tree.name in seen:
        return set()
    seen.add(tree.name)
    keys = set()
    names = {attr: key.lower() for key, attr in COORDINATE_ATTRIBUTES.items()}
    for node in tree.nodes:
        kind = node.bl_idname
        if kind == "ShaderNodeTexCoord":
            keys |= {out.lower() for out in ("Generated", "Object", "Normal", "UV") if node.outputs[out].is_linked}
        elif kind == "ShaderNodeAttribute" and node.attribute_name in names:
            keys.add(names[node.attribute_name])
        elif kind == "ShaderNodeUVMap":
            keys.add("uv")
        elif kind in GENERATED_DEFAULT or kind == "ShaderNodeTexImage":
            vector = node.inputs.get("Vector")
            if vector is not None and vector.enabled and not vector.is_linked:
                keys.add("uv" if kind == "ShaderNodeTexImage" else "generated")
        elif kind == "ShaderNodeGroup" and node.node_tree is not None:
            keys |= coordinates_read(node.node_tree, seen)
    return keys


def is_ours(mat) -> bool:
    """Whether a mesh's slot holds a material the add-on made (it may replace it)."""
    return mat is not None and (bool(mat.get(SOURCE_KEY)) or bool(mat.get("skeleton_blobs_blob")))


__all__ = ["COORDINATE_ATTRIBUTES", "UV_MAP", "coordinates_read", "is_ours", "mesh_material"]
