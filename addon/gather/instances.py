"""Instances read in bulk: particles and geometry-nodes instances of point blobs as PointBlobs
(centres, radii, ids), without walking the depsgraph's instances one by one."""

from __future__ import annotations

import bpy
import numpy as np

from ...backend.blobs import PointBlobs
from ...backend.checks import MAX_MAGNITUDE, MIN_LENGTH, printable
from ...backend.parameters import dual_stiffness_limit
from ...backend.scene import Deformation
from .common import ray_visibility, to_matrix
from .looks import blob_material, material_look

# Particle.alive_state's values (bpy.types.Particle.alive_state)
DEAD, UNBORN, ALIVE, DYING = 1, 2, 3, 4


def particle_blobs(depsgraph, model: str, dfm: Deformation, hidden, include, held, report):
    """The point blobs particle systems instance, read in bulk (foreach_get): (PointBlobs, the
    (emitter, system) names they cover, whether they are all the depsgraph's instances). An
    emitter particle system without children whose render type is Object, with a point blob (an
    enabled empty) as its object, instances one blob per shown particle: at its location, of
    radius blob radius x particle size (x the object's scale with Object Scale); one instancing a
    whole collection puts each of its objects where the particle's location, rotation and size
    take it (_particle_prototypes). Those are the instances' matrices exactly. A geometry nodes
    instancer's point blobs come from its evaluated geometry (node_instance_blobs). Everything
    else (children, hair, a collection's objects picked per particle, line blobs, global
    coordinates, vertex instancing) is left to depsgraph.object_instances."""
    groups, handled, complete = [], set(), True
    for ob in depsgraph.objects:
        nodes = any(m.type == "NODES" for m in ob.modifiers)  # (instances without is_instancer)
        if not ob.is_instancer and not nodes:
            continue
        systems = list(getattr(ob, "particle_systems", ()))
        if ob.instance_type == "NONE" and nodes and not systems:
            found = node_instance_blobs(ob, model, hidden, include, held, report)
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
            found.append((proto, offset @ to_matrix(proto.matrix_world)))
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
    alive = (state == ALIVE) | (state == DYING)
    if ps.show_unborn:
        alive |= state == UNBORN
    if ps.use_dead:
        alive |= state == DEAD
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
                      stiffness=stiffness, influence=settings.influence, ids=ids, **ray_visibility(proto),
                      **material_look(blob_material(proto, settings), tuple(settings.color)))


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
                out.append((rows @ (offset @ to_matrix(obj.matrix_world)), obj))
        else:
            return None
    return out


def node_instance_blobs(ob, model: str, hidden, include, held, report):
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
    world = to_matrix(ob.matrix_world)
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
