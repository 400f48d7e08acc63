"""Looks (docs/math.md 12): a blob's material (its Principled BSDF, else the viewport colour), the
scene's lights in Blender's units, and the world's colour."""

from __future__ import annotations

import math

import bpy
import numpy as np

from ...backend.checks import MAX_MAGNITUDE, printable
from ...backend.scene import AREA_SHAPES, LIGHT_TYPES, Light, World
from .common import clamped, render_hidden, to_matrix


def blob_material(ob, settings):
    """A blob's material: its first material slot's (a curve's), else the blob's own Material
    setting (an empty has no slots); None without either."""
    slots = getattr(ob, "material_slots", None)
    if slots:
        mat = slots[0].material
        if mat is not None:
            return mat
    return getattr(settings, "material", None)


def _surface_node(mat):
    """The shader node linked to the material's active output's Surface, or None."""
    tree = getattr(mat, "node_tree", None)
    if tree is None or (bpy.app.version < (5, 0, 0) and not mat.use_nodes):
        return None
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]
    output = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    if output is None or not output.inputs["Surface"].links:
        return None
    return output.inputs["Surface"].links[0].from_node


def _value(node, names, default):
    """The unlinked default of the first of the node's inputs named in `names` (None where it is
    linked, as to a texture), or `default` when it has none of them."""
    for name in names:
        socket = node.inputs.get(name)
        if socket is not None:
            return None if socket.is_linked else socket.default_value
    return default


# the Principled BSDF's inputs the engine reads (material_look)
READ_INPUTS = {"Base Color", "Roughness", "Metallic", "IOR", "Specular IOR Level", "Specular"}


def material_unread(mat) -> list:
    """What of a material the engine does not evaluate, one phrase each: a node its program cannot
    run (the material then falls back to what material_look reads), or a Principled BSDF's layer
    the engine does not model (it renders without it)."""
    from .nodes import compile_material

    program, unread = compile_material(mat)
    if program is None and unread:
        return unread
    node = _surface_node(mat)
    if node is None or node.bl_idname != "ShaderNodeBsdfPrincipled":
        return unread
    name = printable(mat.name)

    def value(socket_name, default):
        socket = node.inputs.get(socket_name)
        if socket is None:
            return default
        return None if socket.is_linked else socket.default_value

    out = []
    alpha = value("Alpha", 1.0)
    if program is None and (alpha is None or alpha < 1.0):  # (a program blends it along the ray)
        out.append(f"the alpha of material '{name}' (it renders opaque)")
    for label, sockets in (("transmission", ("Transmission Weight", "Transmission")), ("coat", ("Coat Weight",)),
                           ("sheen", ("Sheen Weight",)), ("subsurface", ("Subsurface Weight",))):
        weight = next((value(n, 0.0) for n in sockets if node.inputs.get(n) is not None), 0.0)
        if weight is None or weight > 0.0:
            out.append(f"the {label} of material '{name}'")
    return unread + out


def material_look(mat, own_color) -> dict:
    """BlobObject's colour and material from a Blender material: the Principled BSDF's Base
    Color, Roughness, Metallic, IOR and Specular IOR Level, or a Diffuse BSDF's colour (no
    specular layer); else the material's viewport display colour, roughness and metallic; else
    (no material, or a colour from a texture) the blob's own colour."""
    look = {"color": tuple(clamped(c, 0.0, MAX_MAGNITUDE) for c in own_color[:3])}
    if mat is None:
        return look
    node = _surface_node(mat)
    kind = getattr(node, "bl_idname", "")
    if kind == "ShaderNodeBsdfPrincipled":
        base = _value(node, ("Base Color",), None)
        rough = _value(node, ("Roughness",), 0.5)
        metal = _value(node, ("Metallic",), 0.0)
        ior = _value(node, ("IOR",), 1.5)
        level = _value(node, ("Specular IOR Level", "Specular"), 0.5)
        color = base if base is not None else mat.diffuse_color
        look["color"] = tuple(clamped(c, 0.0, MAX_MAGNITUDE) for c in color[:3])
        look.update(roughness=clamped(rough if rough is not None else mat.roughness),
                    metallic=clamped(metal if metal is not None else mat.metallic),
                    ior=clamped(ior if ior is not None else 1.5, 1.0, 1000.0),
                    specular=clamped(level if level is not None else 0.5, 0.0, MAX_MAGNITUDE))
        return look
    if kind == "ShaderNodeBsdfDiffuse":
        base = _value(node, ("Color",), None)
        color = base if base is not None else mat.diffuse_color
        look["color"] = tuple(clamped(c, 0.0, MAX_MAGNITUDE) for c in color[:3])
        look.update(roughness=1.0, metallic=0.0, specular=0.0)
        return look
    look["color"] = tuple(clamped(c, 0.0, MAX_MAGNITUDE) for c in mat.diffuse_color[:3])
    look.update(roughness=clamped(mat.roughness), metallic=clamped(mat.metallic),
                specular=clamped(getattr(mat, "specular_intensity", 0.5), 0.0, MAX_MAGNITUDE))
    return look


def light_emission(light):
    """(colour factor, textured) of a light's shader nodes, which Cycles multiplies into its
    colour and power: the Emission node's colour times its strength when neither is linked;
    (1, 1, 1) and textured when something else drives the light; (1, 1, 1) without nodes."""
    tree = getattr(light, "node_tree", None)
    if tree is None or not getattr(light, "use_nodes", False):
        return (1.0, 1.0, 1.0), False
    output = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputLight" and n.is_active_output), None)
    if output is None or not output.inputs["Surface"].links:
        return (1.0, 1.0, 1.0), False
    node = output.inputs["Surface"].links[0].from_node
    if node.bl_idname != "ShaderNodeEmission" or node.inputs["Color"].is_linked or node.inputs["Strength"].is_linked:
        return (1.0, 1.0, 1.0), True
    strength = float(node.inputs["Strength"].default_value)
    return tuple(float(c) * strength for c in node.inputs["Color"].default_value[:3]), False


def light_from_object(ob, matrix) -> Light | None:
    """A Blender light (an evaluated light object and its world matrix) in Cycles' terms: colour
    (times the blackbody colour of its temperature and its Emission node's colour and strength),
    power times 2^exposure, size, and its cast
    shadow switch and diffuse and glossy ray visibility. None for a light type Cycles has and we
    do not, or a non-finite one."""
    light = ob.data
    if light.type not in LIGHT_TYPES:
        return None
    m = to_matrix(matrix)
    color = np.array(light.color[:3], np.float64) * np.array(light_emission(light)[0], np.float64)
    if getattr(light, "use_temperature", False):
        color = color * np.array(light.temperature_color[:3], np.float64)
    energy = float(light.energy) * 2.0 ** float(getattr(light, "exposure", 0.0))
    cycles = getattr(light, "cycles", None)
    cast = bool(getattr(light, "use_shadow", True)) and bool(getattr(cycles, "cast_shadow", True))
    out = Light(name=ob.name, type=light.type, matrix_world=m, color=tuple(float(c) for c in color), energy=energy,
                cast_shadow=cast, diffuse=bool(getattr(ob, "visible_diffuse", True)),
                specular=bool(getattr(ob, "visible_glossy", True)))
    if light.type in ("POINT", "SPOT"):
        out.radius = float(light.shadow_soft_size)
        out.soft_falloff = bool(getattr(light, "use_soft_falloff", True))
        if light.type == "SPOT":
            out.spot_size, out.spot_blend = float(light.spot_size), float(light.spot_blend)
    elif light.type == "SUN":
        out.angle = float(light.angle)
    else:
        out.shape = light.shape if light.shape in AREA_SHAPES else "SQUARE"
        out.size, out.size_y = float(light.size), float(light.size_y)
        out.normalize = bool(getattr(light, "normalize", True))
    values = np.r_[m.ravel(), color, energy, out.radius, out.size, out.size_y, out.angle, out.spot_size]
    if not np.all(np.isfinite(values)) or np.abs(values).max() > MAX_MAGNITUDE or energy < 0 or color.min() < 0:
        return None
    return out


def gather_lights(depsgraph, report=None, for_render: bool = False, include=None, instances=None) -> list:
    """Every light the render sees (instances too): not hidden from render (for_render), in the
    `include` test when one is given. instances: what to look through (depsgraph.object_instances)."""
    lights = []
    hidden = render_hidden(depsgraph.scene) if for_render else None
    for inst in depsgraph.object_instances if instances is None else instances:
        ob = inst.object
        if ob is None or ob.type != "LIGHT":
            continue
        owner = inst.parent if inst.is_instance and inst.parent else ob
        if hidden is not None and (hidden(owner) or (inst.is_instance and ob.original.hide_render)):
            continue
        if include is not None and not include(owner.original):
            continue
        light = light_from_object(ob, inst.matrix_world)
        if light is None:
            if report:
                report({"WARNING"}, f"Skeleton Blobs: the light {printable(ob.name)} has non-finite or negative "
                                    "settings and is left out")
            continue
        lights.append(light)
    return lights


def _world_background(world):
    """The Background node linked to the world's active output, or None."""
    tree = getattr(world, "node_tree", None)
    uses_nodes = world.use_nodes if bpy.app.version < (5, 0, 0) else True  # 5.0: always nodes (use_nodes deprecated)
    if tree is None or not uses_nodes:
        return None
    output = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld" and n.is_active_output), None)
    link = output.inputs["Surface"].links[0] if output is not None and output.inputs["Surface"].links else None
    node = link.from_node if link is not None else None
    return node if node is not None and node.bl_idname == "ShaderNodeBackground" else None


def world_is_textured(scene) -> bool:
    """Whether the world's light is more than a uniform colour (a texture, or other nodes)."""
    world = scene.world
    tree = getattr(world, "node_tree", None)
    if world is None or tree is None or (bpy.app.version < (5, 0, 0) and not world.use_nodes):
        return False
    node = _world_background(world)
    return node is None or node.inputs["Color"].is_linked or node.inputs["Strength"].is_linked


def world_color(scene):
    """The world's colour times its strength (a uniform environment), scene linear."""
    world = scene.world
    if world is None:
        return (0.0, 0.0, 0.0)
    node = _world_background(world)
    if node is not None:
        color, strength = node.inputs["Color"], node.inputs["Strength"]
        if not color.is_linked and not strength.is_linked:
            return tuple(float(c) * float(strength.default_value) for c in color.default_value[:3])
    return tuple(float(c) for c in world.color)


def film_color(scene) -> tuple:
    """What an opaque film shows behind the blobs: the world's colour, black for a broken world
    (a NaN, a negative strength)."""
    color = world_color(scene)
    if not all(math.isfinite(c) and 0.0 <= c <= MAX_MAGNITUDE for c in color):
        return (0.0, 0.0, 0.0)
    return color


def world_from(scene) -> World:
    color = world_color(scene)
    if not all(math.isfinite(c) and 0.0 <= c <= MAX_MAGNITUDE for c in color):
        color = (0.0, 0.0, 0.0)
    return World(color=tuple(color), occlusion=bool(scene.skeleton_blobs.world_occlusion))
