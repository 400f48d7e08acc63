"""Evaluated depsgraph -> backend Scene (plain arrays). The one place that reads bpy data.

Enabled empties become point skeletons at their world position (radius times the largest
axis scale); enabled curves become one polyline per spline: the evaluated centre line (hooks,
shape keys, animation) in world space, sampled at the curve's resolution; bevel and extrude
are ignored. Instances (collection instances, particles) count; hidden objects don't.
Each blob's colour and material come from its Blender material; with the scene's lighting
(Lighting: Auto with lights, or Scene) the lights and the world come along (docs/math.md 12).
"""

import math

import bpy
import numpy as np

from ..backend.blobs import MAX_WIDTH, MIN_WIDTH, BlobObject, PointBlobs
from ..backend.camera import PANORAMA_TYPES, Camera, DepthOfField, Panorama
from ..backend.checks import MAX_MAGNITUDE, MIN_LENGTH, printable
from ..backend.parameters import dual_stiffness_limit, surface_radius_params
from ..backend.scene import AREA_SHAPES, LIGHT_TYPES, Deformation, Light, RenderSettings, Scene, World
from .properties import model_name


def _mat(m) -> np.ndarray:
    return np.array([list(row) for row in m], dtype=np.float64)


# --- splines ---------------------------------------------------------------------------------

def _position_weights(t: np.ndarray, kind: str) -> np.ndarray:
    """(len(t), 4) Blender's key_curve_position_weights: how the radius between control points
    1 and 2 of four takes theirs, for the spline's radius interpolation."""
    t2, t3 = t * t, t * t * t
    if kind == "CARDINAL":
        fc = 0.71
        return np.stack([-fc * t3 + 2 * fc * t2 - fc * t, (2 - fc) * t3 + (fc - 3) * t2 + 1,
                         (fc - 2) * t3 + (3 - 2 * fc) * t2 + fc * t, fc * t3 - fc * t2], axis=1)
    if kind == "BSPLINE":
        return np.stack([-t3 / 6 + 0.5 * t2 - 0.5 * t + 1 / 6, 0.5 * t3 - t2 + 2 / 3,
                         -0.5 * t3 + 0.5 * t2 + 0.5 * t + 1 / 6, t3 / 6], axis=1)
    if kind == "EASE":  # between the two points alone
        e = 3 * t2 - 2 * t3
        return np.stack([0 * t, 1 - e, e, 0 * t], axis=1)
    return np.stack([0 * t, 1 - t, t, 0 * t], axis=1)  # LINEAR


def _bezier_polyline(spline, resolution: int):
    """(points (n, 3), radii (n,)) of a Bezier spline at Blender's resolution: the radius as
    Blender interpolates it between control points (its radius interpolation)."""
    pts = spline.bezier_points
    n = len(pts)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0)
    if n == 1:
        return np.array([tuple(pts[0].co)]), np.array([float(pts[0].radius)])
    co = np.array([tuple(p.co) for p in pts])
    hl = np.array([tuple(p.handle_left) for p in pts])
    hr = np.array([tuple(p.handle_right) for p in pts])
    rad = np.array([float(p.radius) for p in pts])
    cyclic = bool(spline.use_cyclic_u)
    segs = list(range(n - 1)) + ([n - 1] if cyclic else [])
    t = np.linspace(0.0, 1.0, resolution + 1)[:-1]
    weights = _position_weights(t, getattr(spline, "radius_interpolation", "BSPLINE"))
    tt = t[:, None]
    out, radii = [], []
    for i in segs:
        j = (i + 1) % n
        p0, p1, p2, p3 = co[i], hr[i], hl[j], co[j]
        out.append((1 - tt) ** 3 * p0 + 3 * (1 - tt) ** 2 * tt * p1 + 3 * (1 - tt) * tt**2 * p2 + tt**3 * p3)
        prev = (i - 1) % n if cyclic or i > 0 else i  # the neighbours, the ends repeated on an open spline
        nxt = (j + 1) % n if cyclic or j < n - 1 else j
        radii.append(weights @ rad[[prev, i, j, nxt]])
    if not cyclic:
        out.append(co[-1:])
        radii.append(rad[-1:])
    return np.concatenate(out), np.concatenate(radii)


def _nurbs_knots(n: int, order: int, endpoint: bool, bezier: bool) -> np.ndarray:
    """Blender's open knot vectors (calcknots in BKE curve.cc) for n control points."""
    t = n + order
    knots = np.zeros(t)
    if endpoint:
        k = 0.0
        for a in range(1, t + 1):
            knots[a - 1] = k
            if order <= a <= n:
                k += 1.0
    elif bezier and order == 4:
        k = 0.34
        for a in range(t):
            knots[a] = math.floor(k)
            k += 1.0 / 3.0
    elif bezier and order == 3:
        k = 0.6
        for a in range(t):
            if order <= a <= n:
                k += 0.5
            knots[a] = math.floor(k)
    else:
        knots = np.arange(t, dtype=np.float64)
    return knots


def _nurbs_polyline(spline, resolution: int):
    """(points (n, 3), radii (n,)) of a NURBS spline: the radius through the same rational basis."""
    pts = np.array([(*tuple(p.co), float(p.radius)) for p in spline.points], dtype=np.float64)  # x, y, z, w, r
    n = len(pts)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0)
    order = max(2, min(int(spline.order_u), n))
    cyclic = bool(spline.use_cyclic_u) and n > 2
    if cyclic:
        pts = np.vstack([pts, pts[: order - 1]])
    nn = len(pts)
    if cyclic:  # periodic: uniform knots over the wrapped control points
        knots = np.arange(nn + order, dtype=np.float64)
        lo, hi = knots[order - 1], knots[order - 1] + n
    else:
        knots = _nurbs_knots(nn, order, spline.use_endpoint_u, spline.use_bezier_u)
        lo, hi = knots[order - 1], knots[nn]
    samples = max(2, resolution * (n if cyclic else max(n - 1, 1)) + (0 if cyclic else 1))
    u = np.linspace(lo, hi, samples, endpoint=not cyclic)
    w = pts[:, 3:4]
    hom = np.c_[pts[:, :3] * w, pts[:, 4:5] * w, w]
    out = np.empty((len(u), 4))
    for s, uu in enumerate(u):
        out[s] = _de_boor(hom, knots, order, min(uu, hi - 1e-9 * (hi - lo)))
    return out[:, :3], out[:, 3]


def _de_boor(ctrl, knots, order, u):
    p = order - 1
    k = int(np.searchsorted(knots, u, side="right") - 1)
    k = min(max(k, p), len(ctrl) - 1)
    d = [ctrl[j + k - p].copy() for j in range(p + 1)]
    for r in range(1, p + 1):
        for j in range(p, r - 1, -1):
            den = knots[j + 1 + k - r] - knots[j + k - p]
            a = 0.0 if den == 0 else (u - knots[j + k - p]) / den
            d[j] = (1.0 - a) * d[j - 1] + a * d[j]
    h = d[p]
    return h[:-1] / h[-1] if h[-1] != 0 else h[:-1]


def spline_polylines(curve, with_radius: bool = False):
    """(points (n, 3) in object space, cyclic) for every spline of an evaluated curve; with_radius:
    (points, cyclic, radii (n,)), each point's radius as Blender interpolates the control points'."""
    res_default = max(1, int(getattr(curve, "resolution_u", 12)))
    out = []
    for sp in curve.splines:
        res = max(1, int(getattr(sp, "resolution_u", 0)) or res_default)
        if sp.type == "BEZIER":
            pts, radii = _bezier_polyline(sp, res)
        elif sp.type == "NURBS":
            pts, radii = _nurbs_polyline(sp, res)
        else:  # POLY (and anything else: its control points)
            pts = np.array([tuple(p.co)[:3] for p in sp.points], dtype=np.float64).reshape(-1, 3)
            radii = np.array([float(p.radius) for p in sp.points], dtype=np.float64)
        cyclic = bool(sp.use_cyclic_u) and len(pts) > 2
        if len(pts):
            out.append((pts, cyclic, radii) if with_radius else (pts, cyclic))
    return out


def _taper(curve, radii_count: int) -> np.ndarray | None:
    """The taper object's factor at each of a spline's `radii_count` points: the taper curve's
    first spline as y against x (over 0..1), at the point's place in the spline (its index over
    the count less one), as Blender's taper takes it; None without a taper object."""
    taper = getattr(curve, "taper_object", None)
    if taper is None or taper.type != "CURVE" or not taper.data.splines:
        return None
    found = spline_polylines(taper.data)
    if not found:
        return None
    xy = found[0][0][:, :2]
    order = np.argsort(xy[:, 0], kind="stable")
    xs, ys = xy[order, 0], xy[order, 1]
    at = np.linspace(0.0, 1.0, radii_count) if radii_count > 1 else np.zeros(1)
    return np.interp(at, xs, ys)


def curve_radii(curve, radii: np.ndarray, blob_radius: float):
    """A line blob's surface radius along one spline, as Blender bevels the curve: the Bevel
    depth when set (else the blob's radius) times each point's radius, with the taper object in
    its taper radius mode. Returns (base radius, each point's factor on it)."""
    base = float(curve.bevel_depth) if getattr(curve, "bevel_depth", 0.0) > 0 else blob_radius
    r = np.asarray(radii, np.float64)
    taper = _taper(curve, len(r))
    if taper is not None:
        mode = getattr(curve, "taper_radius_mode", "OVERRIDE")
        r = r * taper if mode == "MULTIPLY" else r + taper if mode == "ADD" else taper
    return base, np.clip(np.abs(r), MIN_WIDTH, MAX_WIDTH)


# --- looks: materials, lights, world (docs/math.md 12) -----------------------------------------

def _blob_material(ob, settings):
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


def _clamped(value, lo=0.0, hi=1.0) -> float:
    v = float(value)
    return min(max(v, lo), hi) if math.isfinite(v) else lo


def material_look(mat, own_color) -> dict:
    """BlobObject's colour and material from a Blender material: the Principled BSDF's Base
    Color, Roughness, Metallic, IOR and Specular IOR Level, or a Diffuse BSDF's colour (no
    specular layer); else the material's viewport display colour, roughness and metallic; else
    (no material, or a colour from a texture) the blob's own colour."""
    look = {"color": tuple(_clamped(c, 0.0, MAX_MAGNITUDE) for c in own_color[:3])}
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
        look["color"] = tuple(_clamped(c, 0.0, MAX_MAGNITUDE) for c in color[:3])
        look.update(roughness=_clamped(rough if rough is not None else mat.roughness),
                    metallic=_clamped(metal if metal is not None else mat.metallic),
                    ior=_clamped(ior if ior is not None else 1.5, 1.0, 1000.0),
                    specular=_clamped(level if level is not None else 0.5, 0.0, MAX_MAGNITUDE))
        return look
    if kind == "ShaderNodeBsdfDiffuse":
        base = _value(node, ("Color",), None)
        color = base if base is not None else mat.diffuse_color
        look["color"] = tuple(_clamped(c, 0.0, MAX_MAGNITUDE) for c in color[:3])
        look.update(roughness=1.0, metallic=0.0, specular=0.0)
        return look
    look["color"] = tuple(_clamped(c, 0.0, MAX_MAGNITUDE) for c in mat.diffuse_color[:3])
    look.update(roughness=_clamped(mat.roughness), metallic=_clamped(mat.metallic),
                specular=_clamped(getattr(mat, "specular_intensity", 0.5), 0.0, MAX_MAGNITUDE))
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
    m = _mat(matrix)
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
    hidden = _render_hidden(depsgraph.scene) if for_render else None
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


def world_from(scene) -> World:
    color = world_color(scene)
    if not all(math.isfinite(c) and 0.0 <= c <= MAX_MAGNITUDE for c in color):
        color = (0.0, 0.0, 0.0)
    return World(color=tuple(color), occlusion=bool(scene.skeleton_blobs.world_occlusion))


# --- objects ---------------------------------------------------------------------------------

def _params(model: str, settings, radius: float, dfm: Deformation, name: str = "", report=None) -> dict:
    """The object parameters of a blob of surface radius `radius` with these settings."""
    if model != "dual_layer":
        return surface_radius_params(model, radius, dfm.iso)
    stiffness = settings.stiffness  # k r0, dimensionless
    limit = dual_stiffness_limit(settings.influence)
    if stiffness > limit:
        if report:
            report({"WARNING"}, f"Skeleton Blobs: {name}: stiffness {stiffness:.3g} is more than "
                                f"3 / (influence - 1) = {limit:.3g}; using {limit:.3g}")
        stiffness = limit
    return surface_radius_params(model, radius, stiffness=stiffness, influence=settings.influence)


def deformation_from(settings, model: str) -> Deformation:
    """The scene's deformation parameters; the dual layer's bulge width follows each deformed blob
    (w = w_ratio r0)."""
    return Deformation(c=settings.c, m=settings.m, h=settings.h, iso=settings.iso, kappa=settings.kappa,
                       a=settings.a, w=None, w_ratio=settings.w_ratio, preserve_volume=bool(settings.preserve_volume))


def current_depsgraph(context):
    """The evaluated depsgraph with every blob's settings as they are now. A Python edit of
    ob.skeleton_blob.* tags nothing, so the evaluated copies keep the old values until the object
    changes otherwise (F12 evaluates afresh and sees it); the operators that read the scene on
    demand (Update Image, Export, Turntable) tag the blobs first."""
    for ob in bpy.data.objects:
        blob = getattr(ob, "skeleton_blob", None)
        if ob.type in {"EMPTY", "CURVE"} and blob is not None and blob.enabled:
            ob.update_tag()
    return context.evaluated_depsgraph_get()


def _render_hidden(scene):
    """Which objects a render of `scene` leaves out, as a test: hidden from render themselves,
    or in no collection that renders (a collection renders unless it or every path to the
    scene's own collection is hidden from render). The viewport's depsgraph still holds them."""
    parents = {}
    stack = [scene.collection]
    while stack:
        c = stack.pop()
        for child in c.children:
            parents.setdefault(child.name, []).append(c)
            stack.append(child)
    renders = {}

    def collection_renders(c):
        if c == scene.collection:
            return True
        if c.name not in renders:
            renders[c.name] = False  # a cycle guard; Blender forbids cycles anyway
            renders[c.name] = not c.hide_render and any(collection_renders(p) for p in parents.get(c.name, []))
        return renders[c.name]

    def hidden(ob):
        ob = ob.original
        return ob.hide_render or not any(collection_renders(c) for c in ob.users_collection)

    return hidden


def _holdouts(depsgraph):
    """The names of the objects the depsgraph's view layer holds out: an object's own Holdout,
    or a holdout collection of the view layer."""
    names = set()
    view_layer = getattr(depsgraph, "view_layer", None)
    if view_layer is None:
        return names
    stack = [view_layer.layer_collection]
    while stack:
        lc = stack.pop()
        if lc.holdout:
            names.update(ob.name for ob in lc.collection.all_objects)
        else:
            stack.extend(lc.children)
    return names


class _Real:
    """An evaluated object as depsgraph.object_instances gives a real (not instanced) one."""

    __slots__ = ("object", "matrix_world")
    is_instance = False
    parent = None
    particle_system = None

    def __init__(self, ob):
        self.object = ob
        self.matrix_world = ob.matrix_world


# Particle.alive_state's values (bpy.types.Particle.alive_state)
_DEAD, _UNBORN, _ALIVE, _DYING = 1, 2, 3, 4


def _particle_blobs(depsgraph, model: str, dfm: Deformation, hidden, include, held, report):
    """The point blobs particle systems instance, read in bulk (foreach_get): (PointBlobs, the
    (emitter, system) names they cover, whether they are all the depsgraph's instances). An
    emitter particle system without children whose render type is Object, with a point blob (an
    enabled empty) as its object, instances one blob per shown particle: at its location, of
    radius blob radius x particle size (x the object's scale with Object Scale); one instancing a
    whole collection puts each of its objects where the particle's location, rotation and size
    take it (_particle_prototypes). Those are the instances' matrices exactly. A geometry nodes
    instancer's point blobs come from its evaluated geometry (_node_instance_blobs). Everything
    else (children, hair, a collection's objects picked per particle, line blobs, global
    coordinates, vertex instancing) is left to depsgraph.object_instances."""
    groups, handled, complete = [], set(), True
    for ob in depsgraph.objects:
        nodes = any(m.type == "NODES" for m in ob.modifiers)  # (instances without is_instancer)
        if not ob.is_instancer and not nodes:
            continue
        systems = list(getattr(ob, "particle_systems", ()))
        if ob.instance_type == "NONE" and nodes and not systems:
            found = _node_instance_blobs(ob, model, hidden, include, held, report)
            if found is None:
                complete = False
            else:
                groups += found
                handled.add((ob.name, None))
            continue
        if ob.instance_type != "NONE" or not systems or nodes:
            complete = False
            continue
        for psys in systems:
            ps = psys.settings
            if ps.render_type not in {"OBJECT", "COLLECTION"}:
                continue  # no instances
            protos = _particle_prototypes(ps)
            if (protos is None or ps.type != "EMITTER" or ps.child_type != "NONE"
                    or getattr(ps, "use_global_instance", False)):
                complete = False
                continue
            handled.add((ob.name, psys.name))
            protos = [(proto, m) for proto, m in protos if proto.type == "EMPTY" and proto.skeleton_blob.enabled
                      and not (hidden is not None and proto.original.hide_render)]
            if not protos or (hidden is not None and hidden(ob)) or (include is not None and not include(ob.original)):
                continue
            loc, size, rot, keep = _shown_particles(psys, ps, rotations=ps.render_type == "COLLECTION")
            for proto, m in protos:
                settings = proto.skeleton_blob
                if m is None:  # the object itself, at each particle, scaled by its size (and Object Scale)
                    scale = float(np.abs(np.asarray(proto.scale)).max()) if ps.use_scale_instance else 1.0
                    centres = loc[keep]
                    radii = float(settings.radius) * scale * size[keep]
                else:  # a collection's object: where the particle's matrix puts it (offset, rotation, size)
                    r = _quaternion_matrices(rot[keep])
                    centres = loc[keep] + size[keep, None] * np.einsum("kij,j->ki", r, m[:3, 3])
                    radii = float(settings.radius) * size[keep] * float(np.linalg.norm(m[:3, :3], axis=0).max())
                group = _point_group(proto, ob, centres, radii, model, held, report, "particles",
                                     ids=np.flatnonzero(keep))
                if group is not None:
                    groups.append(group)
    return groups, handled, complete


def _particle_prototypes(ps):
    """[(object, None)] for a particle system instancing one object; [(object, its matrix in the
    collection's instance space)] for one instancing a whole collection (the matrix: the object's
    own, less the collection's instance offset); None for what is read one instance at a time
    (a collection's objects picked per particle, an object instancing more)."""
    def line_blob(ob):
        return ob.type == "CURVE" and getattr(ob, "skeleton_blob", None) is not None and ob.skeleton_blob.enabled

    if ps.render_type == "OBJECT":
        proto = ps.instance_object
        return None if proto is None or proto.is_instancer or line_blob(proto) else [(proto, None)]
    coll = ps.instance_collection
    if coll is None or not ps.use_whole_collection or getattr(ps, "use_rotation_instance", False) or (
            not ps.use_scale_instance):
        return None
    offset = np.eye(4)
    offset[:3, 3] = -np.asarray(coll.instance_offset, np.float64)
    found = []
    for proto in coll.all_objects:
        if proto.is_instancer or line_blob(proto):
            return None
        if getattr(proto, "skeleton_blob", None) is not None:
            found.append((proto, offset @ _mat(proto.matrix_world)))
    return found


def _shown_particles(psys, ps, rotations: bool = False):
    """(locations (n, 3), sizes (n,), rotations (n, 4) or None, which are shown) of a particle
    system's particles, by foreach_get: visible (display percentage) and alive, or unborn and
    dead ones where the system shows them."""
    parts = psys.particles
    n = len(parts)
    loc = np.empty(n * 3, np.float32)
    size = np.empty(n, np.float32)
    shown = np.empty(n, bool)
    state = np.empty(n, np.int32)
    parts.foreach_get("location", loc)
    parts.foreach_get("size", size)
    parts.foreach_get("is_visible", shown)
    parts.foreach_get("alive_state", state)
    rot = None
    if rotations:
        rot = np.empty(n * 4, np.float32)
        parts.foreach_get("rotation", rot)
        rot = rot.reshape(-1, 4).astype(np.float64)
    alive = (state == _ALIVE) | (state == _DYING)
    if ps.show_unborn:
        alive |= state == _UNBORN
    if ps.use_dead:
        alive |= state == _DEAD
    return loc.reshape(-1, 3).astype(np.float64), size.astype(np.float64), rot, shown & alive


def _quaternion_matrices(q):
    """(n, 3, 3) rotation matrices of (n, 4) quaternions w, x, y, z (normalised here)."""
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-30)
    w, x, y, z = q.T
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1).reshape(-1, 3, 3)


def _point_group(proto, instancer, centres, radii, model: str, held, report, what: str,
                 ids=None) -> PointBlobs | None:
    """PointBlobs of the point blob `proto` at these centres with these radii, as `instancer`
    instances it: the blob's look, holdout and (dual layer) clamped stiffness; the rows with a
    non-finite place or an extreme radius left out with a warning. None when no row is left.
    ids: each row's identity in its source (PointBlobs.ids)."""
    settings = proto.skeleton_blob
    name = f"{proto.name} ({instancer.name})"
    ids = np.arange(len(radii)) if ids is None else np.asarray(ids)
    good = np.isfinite(centres).all(axis=1) & (radii >= MIN_LENGTH) & (radii <= MAX_MAGNITUDE)
    if not good.all():
        if report:
            report({"WARNING"}, f"Skeleton Blobs: {printable(name)}: {int((~good).sum())} {what} with a non-finite "
                                "place or an extreme size are skipped")
        centres, radii, ids = centres[good], radii[good], ids[good]
    if not len(radii):
        return None
    stiffness = settings.stiffness
    if model == "dual_layer":
        stiffness = min(stiffness, dual_stiffness_limit(settings.influence))
    holdout = bool(getattr(proto.original, "is_holdout", False)) or proto.original.name in held or (
        instancer.original.name in held)
    return PointBlobs(name=name, centres=centres, radii=radii, pass_index=int(proto.pass_index), holdout=holdout,
                      stiffness=stiffness, influence=settings.influence, ids=ids,
                      **material_look(_blob_material(proto, settings), tuple(settings.color)))


NESTED_INSTANCES = 4  # how deep geometry instances inside geometry instances are read in bulk


def _object_instances(geometry, depth: int = NESTED_INSTANCES):
    """[(matrices (K, 4, 4) float64 in the geometry's space, object)] of every object a geometry
    instances, through geometry instances nested inside it (an Object Info node's instance
    inside Instance on Points) and the collections it instances; None where an instanced object
    instances more itself or the nesting is too deep (then
    depsgraph.object_instances has to read it). A collection's objects are where a collection
    instance puts them: its instance offset at the instance's origin."""
    refs = list(geometry.instance_references())
    if not refs:
        return []
    points = geometry.instances_pointcloud()
    n = len(points.points)
    flat = np.empty(n * 16, np.float32)
    points.attributes["instance_transform"].data.foreach_get("value", flat)
    index = np.zeros(n, np.int32)
    if ".reference_index" in points.attributes:
        points.attributes[".reference_index"].data.foreach_get("value", index)
    matrices = flat.reshape(n, 4, 4).transpose(0, 2, 1).astype(np.float64)
    out = []
    for k, ref in enumerate(refs):
        rows = matrices[index == k]
        if not len(rows):
            continue
        if isinstance(ref, bpy.types.Object):
            if ref.is_instancer:
                return None
            out.append((rows, ref))
        elif hasattr(ref, "instance_references") and depth > 0:  # a geometry: its own instances, inside
            inner = _object_instances(ref, depth - 1)
            if inner is None:
                return None
            out += [((rows[:, None] @ m[None]).reshape(-1, 4, 4), obj) for m, obj in inner]
        elif isinstance(ref, bpy.types.Collection):  # its objects, as a collection instance places them
            offset = np.eye(4)
            offset[:3, 3] = -np.asarray(ref.instance_offset, np.float64)
            for obj in ref.all_objects:
                if obj.is_instancer:
                    return None
                out.append((rows @ (offset @ _mat(obj.matrix_world)), obj))
        else:
            return None
    return out


def _node_instance_blobs(ob, model: str, hidden, include, held, report):
    """The point blobs a geometry nodes object instances, read in bulk from its evaluated
    geometry (instance_transform and .reference_index by foreach_get, _object_instances): each
    at the object's matrix times its instance transforms, of radius blob radius x that matrix's
    largest axis scale, which are the instances' matrices. None (depsgraph.object_instances
    reads it) where its instances cannot be read so, where one is a line blob, and before
    Blender 4.3 (no Object.evaluated_geometry)."""
    evaluated = getattr(ob, "evaluated_geometry", None)
    if evaluated is None:
        return None
    found = _object_instances(evaluated())
    if found is None:
        return None
    world = _mat(ob.matrix_world)
    by_proto = {}
    for m, proto in found:
        settings = getattr(proto, "skeleton_blob", None)
        if proto.type not in {"EMPTY", "CURVE"} or settings is None or not settings.enabled:
            continue
        if proto.type == "CURVE":
            return None
        by_proto.setdefault(proto.name, (proto, []))[1].append(world @ m)
    if not by_proto or (hidden is not None and hidden(ob)) or (include is not None and not include(ob.original)):
        return []
    groups = []
    for proto, parts in by_proto.values():
        if hidden is not None and proto.original.hide_render:
            continue
        m = np.concatenate(parts)
        radii = float(proto.skeleton_blob.radius) * np.linalg.norm(m[:, :3, :3], axis=1).max(axis=1)
        group = _point_group(proto, ob, m[:, :3, 3], radii, model, held, report, "instances")
        if group is not None:
            groups.append(group)
    return groups


def moved_centres(group: PointBlobs, there: PointBlobs | None) -> np.ndarray:
    """The centres of a frame's PointBlobs at another time: each blob's place in `there` (the same
    group gathered then), found by its id, or the frame's own where it is not there (a particle
    born or dead in between)."""
    centres = np.asarray(group.centres, np.float64)
    if there is None or not len(there.radii):
        return centres
    ids = np.arange(len(centres)) if group.ids is None else np.asarray(group.ids)
    then = np.arange(len(there.radii)) if there.ids is None else np.asarray(there.ids)
    order = np.argsort(then, kind="stable")
    pos = np.minimum(np.searchsorted(then[order], ids), len(then) - 1)
    found = then[order][pos] == ids
    out = centres.copy()
    out[found] = np.asarray(there.centres, np.float64)[order[pos[found]]]
    return out


def gather_blobs(depsgraph, model: str, dfm: Deformation, report=None, for_render: bool = False, include=None):
    """(BlobObjects, PointBlobs, real objects): every enabled, visible blob in the depsgraph, as
    gather_objects, with the particles that instance point blobs read in bulk. When those are
    all the depsgraph's instances, the real objects are read from depsgraph.objects (and
    returned, for what else looks through them) and the instances are never iterated one by
    one; else the third is None."""
    hidden = _render_hidden(depsgraph.scene) if for_render else None
    held = _holdouts(depsgraph)
    groups, handled, complete = _particle_blobs(depsgraph, model, dfm, hidden, include, held, report)
    real = [_Real(ob) for ob in depsgraph.objects] if complete else None
    objects = _gather_instances(depsgraph.object_instances if real is None else real, model, dfm, report, hidden,
                                include, held, handled)
    return objects, groups, real


def gather_objects(depsgraph, model: str, dfm: Deformation, report=None, for_render: bool = False, include=None):
    """BlobObjects for every enabled, visible empty and curve instance in the depsgraph.
    for_render: leave out what a render leaves out (hide_render, collections hidden from render),
    for the Image, the JSON export and the turntable, which read the viewport's depsgraph.
    include: a test of the original object (or instancer) an instance comes from, such as a
    viewport's local view."""
    hidden = _render_hidden(depsgraph.scene) if for_render else None
    return _gather_instances(depsgraph.object_instances, model, dfm, report, hidden, include, _holdouts(depsgraph))


def _gather_instances(instances, model, dfm, report, hidden, include, held, skip=()):
    """gather_objects over these instances, leaving out the particles of the (emitter, system)
    names in skip."""
    objects = []
    for inst in instances:
        if skip and inst.is_instance and inst.parent is not None and (
                (inst.parent.name, inst.particle_system.name if inst.particle_system is not None else None) in skip):
            continue
        ob = inst.object
        if ob is None or ob.type not in {"EMPTY", "CURVE"}:
            continue
        settings = getattr(ob, "skeleton_blob", None)
        if settings is None or not settings.enabled:
            continue
        if hidden is not None and (hidden(inst.parent if inst.is_instance and inst.parent else ob)
                                   or (inst.is_instance and ob.original.hide_render)):
            continue
        if include is not None and not include((inst.parent if inst.is_instance and inst.parent else ob).original):
            continue
        m = _mat(inst.matrix_world)
        name = ob.name if not inst.is_instance else f"{ob.name} ({inst.parent.name if inst.parent else 'instance'})"
        if not np.all(np.isfinite(m)):
            if report:
                report({"WARNING"}, f"Skeleton Blobs: {printable(name)} has a non-finite transform and is skipped")
            continue
        radius = float(settings.radius)
        look = material_look(_blob_material(ob, settings), tuple(settings.color))
        index = int(getattr(ob, "pass_index", 0))
        holdout = bool(getattr(ob.original, "is_holdout", False)) or ob.original.name in held or (
            inst.is_instance and inst.parent is not None and inst.parent.original.name in held)
        if ob.type == "EMPTY":
            scale = float(np.linalg.norm(m[:3, :3], axis=0).max())
            r = radius * scale
            if not (MIN_LENGTH <= r <= MAX_MAGNITUDE):
                if report:
                    kind = "zero" if not r > 0 else "too small a" if r < MIN_LENGTH else "too large a"
                    report({"WARNING"}, f"Skeleton Blobs: {printable(name)} has {kind} scale and is skipped")
                continue
            objects.append(BlobObject(name=name, points=m[None, :3, 3].copy(),
                                      params=_params(model, settings, r, dfm, name, report),
                                      pass_index=index, holdout=holdout, **look))
            continue
        curve = ob.data
        try:
            polylines = spline_polylines(curve, with_radius=True)
        except Exception as exc:  # a broken curve must not break the frame
            if report:
                report({"WARNING"}, f"Skeleton Blobs: {name}: cannot read its splines ({exc})")
            continue
        scale = float(np.linalg.norm(m[:3, :3], axis=0).max())  # the object's scale, as for point blobs
        for k, (pts, cyclic, radii) in enumerate(polylines):
            world = pts @ m[:3, :3].T + m[:3, 3]
            if not np.all(np.isfinite(world)):
                continue
            base, widths = curve_radii(curve, radii, radius)
            r = base * scale
            if not (MIN_LENGTH <= r <= MAX_MAGNITUDE):
                if report:
                    report({"WARNING"}, f"Skeleton Blobs: {printable(name)} has a zero or extreme radius or scale "
                                        "and is skipped")
                continue
            objects.append(BlobObject(name=f"{name}[{k}]" if len(polylines) > 1 else name, points=world,
                                      cyclic=cyclic, params=_params(model, settings, r, dfm, name, report),
                                      pass_index=index, holdout=holdout, **look,
                                      widths=None if np.all(widths == 1.0) else widths))
    return objects


def _panorama(cam) -> Panorama:
    """A Blender camera's panoramic projection (properties a Blender version lacks keep Cycles' defaults)."""
    pano = Panorama(type=cam.panorama_type if cam.panorama_type in PANORAMA_TYPES else "FISHEYE_EQUISOLID")
    for name in Panorama.__dataclass_fields__:
        if name != "type" and hasattr(cam, name):
            setattr(pano, name, float(getattr(cam, name)))
    return pano


def _depth_of_field(cam_ob, cam) -> DepthOfField | None:
    """A camera's thin lens when its Depth of Field is on; the focus object's distance along the
    camera's axis, as Cycles measures it."""
    dof = cam.dof
    if not dof.use_dof:
        return None
    distance = dof.focus_distance
    target = dof.focus_object
    if target is not None:
        m = _mat(target.matrix_world)
        if target.pose is not None and dof.focus_subtarget and dof.focus_subtarget in target.pose.bones:
            m = m @ _mat(target.pose.bones[dof.focus_subtarget].matrix)
        c = _mat(cam_ob.matrix_world)
        axis = c[:3, 2] / max(np.linalg.norm(c[:3, 2]), 1e-30)
        distance = abs(float(np.dot(axis, c[:3, 3] - m[:3, 3])))
    return DepthOfField(focus_distance=distance, aperture_fstop=dof.aperture_fstop,
                        aperture_blades=dof.aperture_blades, aperture_rotation=dof.aperture_rotation,
                        aperture_ratio=dof.aperture_ratio)


def camera_from_object(cam_ob) -> Camera:
    """Backend camera of an (evaluated) Blender camera object: perspective, orthographic or
    panoramic, with its depth of field (a custom OSL camera renders as perspective)."""
    cam = cam_ob.data
    kind = cam.type if cam.type in ("ORTHO", "PANO") else "PERSP"
    return Camera(type=kind, matrix_world=_mat(cam_ob.matrix_world), lens=cam.lens, sensor_width=cam.sensor_width,
                  sensor_height=cam.sensor_height, sensor_fit=cam.sensor_fit, shift_x=cam.shift_x,
                  shift_y=cam.shift_y, ortho_scale=cam.ortho_scale, clip_start=cam.clip_start, clip_end=cam.clip_end,
                  panorama=_panorama(cam) if kind == "PANO" else None, dof=_depth_of_field(cam_ob, cam))


def render_size(scene):
    r = scene.render
    pct = r.resolution_percentage / 100.0
    return max(1, int(r.resolution_x * pct)), max(1, int(r.resolution_y * pct))


def scene_settings_snapshot(scene):
    s = scene.skeleton_blobs
    model = model_name(s.model)
    return model, deformation_from(s, model)


def build_scene(depsgraph, camera: Camera, width: int, height: int, samples: int, report=None,
                for_render: bool = False, include=None) -> Scene:
    """The backend snapshot of the evaluated scene for one camera (not yet validated);
    for_render and include as gather_objects."""
    scene = depsgraph.scene
    s = scene.skeleton_blobs
    model, dfm = scene_settings_snapshot(scene)
    objects, point_blobs, real = gather_blobs(depsgraph, model, dfm, report, for_render=for_render, include=include)
    snap = Scene(model=model, deformation=dfm, camera=camera, render=RenderSettings(width, height, samples),
                 objects=objects, point_blobs=point_blobs)
    if s.lighting != "STUDIO":  # AUTO: the scene's lights when it has any
        lights = gather_lights(depsgraph, report, for_render=for_render, include=include, instances=real)
        if lights or s.lighting == "SCENE":
            snap.lighting, snap.lights, snap.world = "SCENE", lights, world_from(scene)
    snap.render.step_scale = s.step_scale  # of the default step (ValidScene.marching_step)
    return snap


def scene_camera(depsgraph) -> Camera:
    scene = depsgraph.scene
    if scene.camera is None:
        raise ValueError("the scene has no camera")
    return camera_from_object(scene.camera.evaluated_get(depsgraph))


__all__ = ["build_scene", "scene_camera", "camera_from_object", "render_size", "gather_blobs", "gather_objects",
           "gather_lights", "moved_centres", "light_from_object", "material_look", "spline_polylines", "world_color"]
