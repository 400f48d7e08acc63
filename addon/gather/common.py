"""What every part of the gathering shares: Blender matrices as numpy, a blob's parameters from
its settings and the scene's deformation, what a render hides and holds out, and the instances
read as real objects."""

from __future__ import annotations

import math

import numpy as np

from ...backend.parameters import dual_stiffness_limit, surface_radius_params
from ...backend.scene import Deformation


def to_matrix(m) -> np.ndarray:
    return np.array([list(row) for row in m], dtype=np.float64)


def clamped(value, lo=0.0, hi=1.0) -> float:
    v = float(value)
    return min(max(v, lo), hi) if math.isfinite(v) else lo


def blob_params(model: str, settings, radius: float, dfm: Deformation, name: str = "", report=None) -> dict:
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


def render_hidden(scene):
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


def ray_visibility(ob) -> dict:
    """A blob's ray visibility as Blender sets it (Object Properties > Visibility > Ray
    Visibility): seen by the camera, casting shadows."""
    return {"visible_camera": bool(getattr(ob, "visible_camera", True)),
            "visible_shadow": bool(getattr(ob, "visible_shadow", True))}


def holdouts(depsgraph):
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


class RealInstance:
    """An evaluated object as depsgraph.object_instances gives a real (not instanced) one."""

    __slots__ = ("object", "matrix_world")
    is_instance = False
    parent = None
    particle_system = None

    def __init__(self, ob):
        self.object = ob
        self.matrix_world = ob.matrix_world
