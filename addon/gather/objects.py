"""Every enabled, visible blob of a depsgraph: empties as points, curves as polylines, through
collection instances, particles and geometry nodes, each with its parameters and look."""

from __future__ import annotations

import bpy
import numpy as np

from ...backend.blobs import MAX_WIDTH, MIN_WIDTH, BlobObject
from ...backend.checks import MAX_MAGNITUDE, MIN_LENGTH, printable
from ...backend.scene import Deformation
from .common import RealInstance, blob_params, holdouts, ray_visibility, render_hidden, to_matrix
from .curves import (
    bevel_range,
    control_segment_points,
    cross_scale,
    curve_radii,
    pull_back,
    spline_polylines,
)
from .instances import particle_blobs
from .looks import blob_material, material_look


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


def gather_blobs(depsgraph, model: str, dfm: Deformation, report=None, for_render: bool = False, include=None,
                 programs=None):
    """(BlobObjects, PointBlobs, real objects): every enabled, visible blob in the depsgraph, as
    gather_objects, with the particles that instance point blobs read in bulk. When those are
    all the depsgraph's instances, the real objects are read from depsgraph.objects (and
    returned, for what else looks through them) and the instances are never iterated one by
    one; else the third is None."""
    hidden = render_hidden(depsgraph.scene) if for_render else None
    held = holdouts(depsgraph)
    groups, handled, complete = particle_blobs(depsgraph, model, dfm, hidden, include, held, report)
    real = [RealInstance(ob) for ob in depsgraph.objects] if complete else None
    objects = _gather_instances(depsgraph.object_instances if real is None else real, model, dfm, report, hidden,
                                include, held, handled, programs)
    return objects, groups, real


def gather_objects(depsgraph, model: str, dfm: Deformation, report=None, for_render: bool = False, include=None):
    """BlobObjects for every enabled, visible empty and curve instance in the depsgraph.
    for_render: leave out what a render leaves out (hide_render, collections hidden from render),
    for the Image, the JSON export and the turntable, which read the viewport's depsgraph.
    include: a test of the original object (or instancer) an instance comes from, such as a
    viewport's local view."""
    hidden = render_hidden(depsgraph.scene) if for_render else None
    return _gather_instances(depsgraph.object_instances, model, dfm, report, hidden, include, holdouts(depsgraph))


def _gather_instances(instances, model, dfm, report, hidden, include, held, skip=(), programs=None):
    """gather_objects over these instances, leaving out the particles of the (emitter, system)
    names in skip; programs as gather_blobs'."""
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
        m = to_matrix(inst.matrix_world)
        name = ob.name if not inst.is_instance else f"{ob.name} ({inst.parent.name if inst.parent else 'instance'})"
        if not np.all(np.isfinite(m)):
            if report:
                report({"WARNING"}, f"Skeleton Blobs: {printable(name)} has a non-finite transform and is skipped")
            continue
        radius = float(settings.radius)
        mat = blob_material(ob, settings)
        look = material_look(mat, tuple(settings.color))
        if programs is not None:  # a textured material: its program, in the object's own space
            look.update(program=programs.index(mat), matrix_world=m)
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
            space = ((-radius, -radius, -radius), (2 * radius, 2 * radius, 2 * radius))  # a sphere's, as Cycles'
            objects.append(BlobObject(name=name, points=m[None, :3, 3].copy(),
                                      params=blob_params(model, settings, r, dfm, name, report),
                                      pass_index=index, holdout=holdout, **ray_visibility(ob), **look,
                                      texspace=space if look.get("program", -1) >= 0 else None))
            continue
        curve = ob.data
        try:
            polylines = spline_polylines(curve, with_radius=True)
        except Exception as exc:  # a broken curve must not break the frame
            if report:
                report({"WARNING"}, f"Skeleton Blobs: {name}: cannot read its splines ({exc})")
            continue
        axes = np.linalg.norm(m[:3, :3], axis=0)
        scale = float(axes.max())  # the object's scale, as for point blobs
        uniform = bool(np.all(np.abs(axes - scale) <= 1e-9 * scale))
        for k, (pts, cyclic, radii) in enumerate(polylines):
            places, cut = None, (False, False)
            if not cyclic:  # Bevel Start & End keep a part of an open spline
                sp = curve.splines[k] if k < len(curve.splines) else None
                per_segment = control_segment_points(sp, len(pts))
                cut = (getattr(curve, "bevel_factor_start", 0.0) > 0.0, getattr(curve, "bevel_factor_end", 1.0) < 1.0)
                pts, radii, along, kept = bevel_range(curve, pts, radii, per_segment)
                places = kept if getattr(curve, "use_map_taper", False) else along
            if not np.all(np.isfinite(pts)):
                continue
            base, widths = curve_radii(curve, radii, radius, places)
            if any(cut):
                pts, widths = pull_back(pts, widths, base * widths[0] if cut[0] else 0.0,
                                        base * widths[-1] if cut[1] else 0.0)
            world = pts @ m[:3, :3].T + m[:3, 3]
            if not np.all(np.isfinite(world)):
                continue
            if not uniform:  # the thickness across the line, as Blender's bevel is transformed
                cross = cross_scale(m, pts)
                scale = float(cross.max())
                widths = np.clip(widths * cross / max(scale, 1e-300), MIN_WIDTH, MAX_WIDTH)
            r = base * scale
            if not (MIN_LENGTH <= r <= MAX_MAGNITUDE):
                if report:
                    report({"WARNING"}, f"Skeleton Blobs: {printable(name)} has a zero or extreme radius or scale "
                                        "and is skipped")
                continue
            objects.append(BlobObject(name=f"{name}[{k}]" if len(polylines) > 1 else name, points=world,
                                      cyclic=cyclic, params=blob_params(model, settings, r, dfm, name, report),
                                      pass_index=index, holdout=holdout, **ray_visibility(ob), **look,
                                      widths=None if np.all(widths == 1.0) else widths))
    return objects
