"""The live meshes' refresh: an object with skeleton_blobs_mesh.live gets its mesh rebuilt on
every frame change (a render, an animation, an exporter stepping frames) and, throttled to
LIVE_INTERVAL, while blobs are edited; a `velocity` attribute from the skeletons' motion since
the previous frame gives Cycles' motion blur. addon/handlers.py calls on_frame_change and
on_change."""

from __future__ import annotations

import time

import bpy
import numpy as np

from ...backend.checks import SceneError
from ..meshdata import blob_scene, coordinates, extract, fill_mesh, materials_for

LIVE_NAME = "Skeleton Blobs Mesh"
LIVE_INTERVAL = 0.1  # seconds between rebuilds while blobs are being edited
LIVE_MODIFIER = "Skeleton Blobs (live)"  # a pass-through Geometry Nodes modifier: see mark_animated


# --- velocity -----------------------------------------------------------------------------------
_previous = {}  # live object name -> (frame, {blob name: skeleton points})


def _skeletons(snap) -> dict:
    """Each blob's skeleton points by name (copies: they are kept for the next frame)."""
    return {name: pts.copy() for name, pts in zip(snap.names, snap.object_points())}


def vertex_velocity(mesh, snap, before, fps: float) -> np.ndarray:
    """Each vertex's velocity (units per second): its blob's skeleton motion since `before`
    (points by blob name, one frame earlier), at the skeleton point nearest the vertex; zero for
    blobs that were not there or changed their point count."""
    vel = np.zeros((len(mesh.vertices), 3), np.float32)
    if before is None:
        return vel
    now = _skeletons(snap)
    for b in mesh.blobs():
        name = mesh.names[b]
        p1, p0 = now.get(name), before.get(name)
        if p1 is None or p0 is None or p0.shape != p1.shape:
            continue
        rows = np.flatnonzero(mesh.vertex_blob == b)
        if not len(rows):
            continue
        d2 = ((mesh.vertices[rows, None, :].astype(np.float64) - p1[None, :, :]) ** 2).sum(axis=2)
        nearest = np.argmin(d2, axis=1)
        vel[rows] = ((p1 - p0)[nearest] * fps).astype(np.float32)
    return vel


def mark_animated(ob) -> None:
    """Give the live object a pass-through Geometry Nodes modifier. Blender's Alembic and USD
    exporters write a mesh once unless something animates it; with a modifier they evaluate it
    on every frame, after the frame-change handler has rebuilt it."""
    if ob.modifiers.get(LIVE_MODIFIER) is not None:
        return
    group = bpy.data.node_groups.get(LIVE_MODIFIER)
    if group is None or group.bl_idname != "GeometryNodeTree":
        group = bpy.data.node_groups.new(LIVE_MODIFIER, "GeometryNodeTree")
        group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
        group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
        src = group.nodes.new("NodeGroupInput")
        dst = group.nodes.new("NodeGroupOutput")
        dst.location = (300, 0)
        group.links.new(src.outputs[0], dst.inputs[0])
    mod = ob.modifiers.new(LIVE_MODIFIER, "NODES")
    mod.node_group = group


def update_live(ob, depsgraph, before=None) -> None:
    """Rebuild one live mesh object from the blobs of `depsgraph`'s frame. `before`: the
    skeletons one frame earlier, for its velocity where this object's last rebuild was not
    that frame (a jump; _skeletons_at)."""
    settings = ob.skeleton_blobs_mesh
    scene = depsgraph.scene
    mesh, snap = extract(depsgraph, settings.voxel, settings.separate, for_render=bpy.app.background)
    frame = scene.frame_current
    prev = _previous.get(ob.name)
    fps = scene.render.fps / max(scene.render.fps_base, 1e-9)
    velocity = None
    if settings.velocity:
        velocity = vertex_velocity(mesh, snap, prev[1] if prev and prev[0] == frame - 1 else before, fps)
    _previous[ob.name] = (frame, _skeletons(snap))
    slots = materials_for(ob, mesh)
    fill_mesh(ob.data, mesh, slots, velocity, coordinates(snap, mesh, list(ob.data.materials)))


def _skeletons_at(scene, frame: int):
    """The blobs' skeletons at `frame`, the scene evaluated there and back: the previous frame
    of a live mesh reached by a jump (frame_set(1); frame_set(3); F12), so that its velocity is
    the motion into this frame, as after playback. None where there are no blobs then."""
    current, subframe = scene.frame_current, scene.frame_subframe
    scene.frame_set(frame)
    try:
        return _skeletons(blob_scene(bpy.context.evaluated_depsgraph_get(), for_render=bpy.app.background))
    except SceneError:
        return None
    finally:
        scene.frame_set(current, subframe=subframe)


def live_objects(scene):
    return [ob for ob in scene.objects if ob.type == "MESH" and ob.skeleton_blobs_mesh.live]


_state = {"busy": False, "last": 0.0, "pending": False}


def update_all(scene, depsgraph, force: bool) -> None:
    """Rebuild the scene's live meshes: on a frame change always (force), on edits at most every
    LIVE_INTERVAL seconds (a timer catches the last edit)."""
    if _state["busy"] or scene is None:
        return
    obs = live_objects(scene)
    if not obs:
        return
    now = time.perf_counter()
    if not force and now - _state["last"] < LIVE_INTERVAL:
        if not _state["pending"] and not bpy.app.background:
            _state["pending"] = True
            bpy.app.timers.register(_deferred, first_interval=LIVE_INTERVAL)
        return
    _state["busy"] = True  # (frame_set below changes frames: these handlers ignore that)
    try:
        frame = scene.frame_current
        jumped = [ob for ob in obs if ob.skeleton_blobs_mesh.velocity
                  and (_previous.get(ob.name) or (None,))[0] != frame - 1]
        before = None
        if force and jumped and not bpy.app.is_job_running("RENDER"):  # a render steps frames itself
            before = _skeletons_at(scene, frame - 1)
            depsgraph = bpy.context.evaluated_depsgraph_get()
        for ob in obs:
            try:
                update_live(ob, depsgraph, before)
            except SceneError as exc:
                print(f"Skeleton Blobs: live mesh {ob.name!r} not updated: {exc}")
    finally:
        _state["busy"] = False
        _state["last"] = time.perf_counter()


def _deferred():
    _state["pending"] = False
    try:
        update_all(bpy.context.scene, bpy.context.evaluated_depsgraph_get(), force=True)
    except ReferenceError:
        pass
    return None


def on_frame_change(scene, depsgraph):
    update_all(scene, depsgraph, force=True)


def on_change(scene, depsgraph):
    if _state["busy"] or depsgraph is None:
        return
    # our own mesh updates (and its materials) cannot move a blob
    ids = [u.id for u in depsgraph.updates]
    live = {ob.data.name for ob in live_objects(scene)} | {ob.name for ob in live_objects(scene)}
    if ids and all(isinstance(i, (bpy.types.Mesh, bpy.types.Material)) or getattr(i, "name", None) in live
                   for i in ids):
        return
    update_all(scene, depsgraph, force=False)


def reset():
    """Forget every live mesh's state (the add-on is being unregistered)."""
    if bpy.app.timers.is_registered(_deferred):
        bpy.app.timers.unregister(_deferred)
    _state.update(busy=False, pending=False)
    _previous.clear()
