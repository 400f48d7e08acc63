"""The deformed blobs as Blender meshes (backend/mesh.py makes them).

- **Convert** (Object > Convert > Skeleton Blobs to Mesh): the current frame's blobs as a new
  mesh object, one for all or one per blob, with a material per blob; undoable.
- **Live mesh** (an object with skeleton_blobs_mesh.live): its mesh is rebuilt whenever the frame
  changes (a render, an animation, an exporter stepping frames: Alembic and USD write it as a
  mesh sequence: a pass-through Geometry Nodes modifier tells them it changes) and, throttled,
  while blobs are edited. Its faces use a material slot per blob
  (slots are added for new blobs, never changed); a `velocity` attribute from the skeletons'
  motion since the previous frame (units per second) gives Cycles' motion blur on a mesh whose
  topology changes every frame.
- **Bake**: a frame range to per-frame mesh files (PLY, OBJ, glb), with progress and Esc.

Every mesh gets the integer attributes `blob` (points) and `blob_face` (faces), the blob's index
among the scene's blobs, and the colour attribute `Blob Color` (points, scene linear).
"""


import os
import time

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..backend.camera import Camera
from ..backend.checks import SceneError
from . import gather, runtime
from .headless import BLENDER_FRAMES
from .operators import end_modal, start_modal

LIVE_NAME = "Skeleton Blobs Mesh"
SLOTS_KEY = "skeleton_blobs_slots"  # the live object's blob names, in material slot order
LIVE_INTERVAL = 0.1  # seconds between rebuilds while blobs are being edited
LIVE_MODIFIER = "Skeleton Blobs (live)"  # a pass-through Geometry Nodes modifier: see _mark_animated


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


def _blob_material(name: str, color) -> bpy.types.Material:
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
        me.vertices.foreach_set("co", np.ascontiguousarray(v, np.float32).ravel())
        me.loops.add(3 * nt)
        me.loops.foreach_set("vertex_index", np.ascontiguousarray(t, np.int32).ravel())
        me.polygons.add(nt)
        me.polygons.foreach_set("loop_start", np.arange(0, 3 * nt, 3, dtype=np.int32))
        me.polygons.foreach_set("use_smooth", np.ones(nt, bool))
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
    if nv and hasattr(me, "normals_split_custom_set_from_vertices"):
        me.normals_split_custom_set_from_vertices(np.asarray(mesh.normals, np.float32).reshape(-1, 3).tolist())
    me.update()


def _set_attribute(me, name, kind, domain, values, field):
    attr = me.attributes.get(name)
    if attr is not None and (attr.data_type != kind or attr.domain != domain):
        me.attributes.remove(attr)
        attr = None
    if attr is None:
        attr = me.attributes.new(name, kind, domain)
    if len(attr.data):
        attr.data.foreach_set(field, np.ascontiguousarray(values).ravel())


def _materials_for(ob, mesh) -> np.ndarray:
    """The live object's slot per blob name (new blobs get a new slot and material); returns the
    material index of each triangle."""
    names = list(ob.get(SLOTS_KEY, []))
    me = ob.data
    for b in mesh.blobs():
        name = mesh.names[b]
        if name not in names:
            names.append(name)
            me.materials.append(_blob_material(f"{name} (blob)", mesh.colors[b]))
    ob[SLOTS_KEY] = names
    slot = {name: i for i, name in enumerate(names)}
    lookup = np.array([slot.get(n, 0) for n in mesh.names], np.int32)
    return lookup[mesh.triangle_blob] if len(mesh.triangle_blob) else np.zeros(0, np.int32)


# --- velocity -----------------------------------------------------------------------------------
_previous = {}  # live object name -> (frame, {blob name: skeleton points})


def _skeletons(snap) -> dict:
    ends = np.cumsum(snap.point_counts)
    return {name: snap.points[e - c:e].copy() for name, e, c in zip(snap.names, ends, snap.point_counts)}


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


def _mark_animated(ob) -> None:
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


def update_live(ob, depsgraph) -> None:
    """Rebuild one live mesh object from the blobs of `depsgraph`'s frame."""
    settings = ob.skeleton_blobs_mesh
    scene = depsgraph.scene
    mesh, snap = extract(depsgraph, settings.voxel, settings.separate, for_render=bpy.app.background)
    frame = scene.frame_current
    prev = _previous.get(ob.name)
    fps = scene.render.fps / max(scene.render.fps_base, 1e-9)
    velocity = None
    if settings.velocity:
        velocity = vertex_velocity(mesh, snap, prev[1] if prev and prev[0] == frame - 1 else None, fps)
    _previous[ob.name] = (frame, _skeletons(snap))
    fill_mesh(ob.data, mesh, _materials_for(ob, mesh), velocity)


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
    _state["busy"] = True
    try:
        for ob in obs:
            try:
                update_live(ob, depsgraph)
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


# --- operators ----------------------------------------------------------------------------------

class _MeshOptions:
    separate: BoolProperty(name="Separate Blobs", default=False,
                           description="One object per blob, each a closed shell meeting the others on the "
                                       "contact surfaces (else one object for all)")
    voxel: FloatProperty(name="Voxel Size", default=0.0, min=0.0, soft_max=1.0, unit="LENGTH", precision=4,
                         description="Lattice spacing (0: the smallest blob radius / 16)")


def _new_object(context, name, me):
    ob = bpy.data.objects.new(name, me)
    context.collection.objects.link(ob)
    return ob


class SKELETON_BLOBS_OT_convert_to_mesh(_MeshOptions, bpy.types.Operator):
    """The deformed blobs of the current frame as mesh objects, with a material per blob"""

    bl_idname = "skeleton_blobs.convert_to_mesh"
    bl_label = "Skeleton Blobs to Mesh"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        depsgraph = gather.current_depsgraph(context)
        try:
            mesh, _ = extract(depsgraph, self.voxel, self.separate)
        except SceneError as exc:
            self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
            return {"CANCELLED"}
        if not len(mesh.triangles):
            self.report({"WARNING"}, "Skeleton Blobs: the blobs have no surface to convert")
            return {"CANCELLED"}
        made = []
        for b in (mesh.blobs() if self.separate else [None]):
            part = mesh if b is None else mesh.part(b)
            name = "Skeleton Blobs" if b is None else f"{mesh.names[b]} (mesh)"
            me = bpy.data.meshes.new(name)
            blobs = part.blobs()
            for k in blobs:
                me.materials.append(_blob_material(f"{mesh.names[k]} (blob)", mesh.colors[k]))
            index = {k: i for i, k in enumerate(blobs)}
            fill_mesh(me, part, np.array([index[k] for k in part.triangle_blob], np.int32))
            made.append(_new_object(context, name, me))
        for ob in context.selected_objects:
            ob.select_set(False)
        for ob in made:
            ob.select_set(True)
        context.view_layer.objects.active = made[0]
        self.report({"INFO"}, f"Skeleton Blobs: {len(made)} mesh object(s), {len(mesh.triangles)} triangles")
        return {"FINISHED"}


class SKELETON_BLOBS_OT_add_live_mesh(_MeshOptions, bpy.types.Operator):
    """A mesh object that follows the blobs: rebuilt on every frame and while they are edited"""

    bl_idname = "skeleton_blobs.add_live_mesh"
    bl_label = "Add Live Mesh"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        me = bpy.data.meshes.new(LIVE_NAME)
        ob = _new_object(context, LIVE_NAME, me)
        ob.skeleton_blobs_mesh.voxel = self.voxel
        ob.skeleton_blobs_mesh.separate = self.separate
        try:
            update_live(ob, gather.current_depsgraph(context))
        except SceneError as exc:
            bpy.data.objects.remove(ob)
            bpy.data.meshes.remove(me)
            self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
            return {"CANCELLED"}
        ob.skeleton_blobs_mesh.live = True
        _mark_animated(ob)
        for other in context.selected_objects:
            other.select_set(False)
        ob.select_set(True)
        context.view_layer.objects.active = ob
        return {"FINISHED"}


class SKELETON_BLOBS_OT_bake_mesh(_MeshOptions, bpy.types.Operator):
    """Write the deformed blobs of a frame range as one mesh file per frame (Esc cancels)"""

    bl_idname = "skeleton_blobs.bake_mesh"
    bl_label = "Bake Mesh Sequence"

    directory: StringProperty(name="Folder", subtype="DIR_PATH", default="//blob_meshes/",
                              description="Where the files go (blobs_####.ext)")
    file_format: EnumProperty(name="Format", default="PLY", items=[
        ("PLY", "PLY", "Binary PLY with normals, colours and the blob index"),
        ("OBJ", "OBJ", "Wavefront OBJ, an object group per blob"),
        ("GLB", "glTF Binary", "glTF 2.0 (.glb), a mesh per blob")])
    frame_start: IntProperty(name="Start", default=-1, min=-1, soft_max=BLENDER_FRAMES[1],
                             description="First frame (-1: the scene's)")
    frame_end: IntProperty(name="End", default=-1, min=-1, soft_max=BLENDER_FRAMES[1],
                           description="Last frame (-1: the scene's)")

    _timer = None

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from ..backend.files import check_output

        scene = context.scene
        lo, hi = BLENDER_FRAMES
        for label, value in (("Start", self.frame_start), ("End", self.frame_end)):
            if value != -1 and not lo <= value <= hi:
                self.report({"ERROR"}, f"Skeleton Blobs: {label} must be -1 (the scene's) or a frame from {lo} to "
                                       f"{hi}, not {value}")
                return {"CANCELLED"}
        # the range, walked frame by frame (never a list: a range can hold a million frames)
        self._first = self.frame_start if self.frame_start >= 0 else scene.frame_start
        self._count = (self.frame_end if self.frame_end >= 0 else scene.frame_end) - self._first + 1
        if self._count <= 0:
            self.report({"ERROR"}, "Skeleton Blobs: the frame range is empty")
            return {"CANCELLED"}
        self._dir = bpy.path.abspath(self.directory)
        self._ext = {"PLY": ".ply", "OBJ": ".obj", "GLB": ".glb"}[self.file_format]
        try:
            check_output(self._path(self._first), "mesh")
        except OSError as exc:
            self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
            return {"CANCELLED"}
        self._index, self._written, self._frame0 = 0, 0, scene.frame_current
        if bpy.app.background or not context.window_manager.windows:
            while self._index < self._count:
                if not self._step(context):
                    return self._finish(context, cancelled=True)
            return self._finish(context)
        return start_modal(self, context, self._count)

    def _path(self, frame):
        return os.path.join(self._dir, f"blobs_{frame:04d}{self._ext}")

    def _step(self, context) -> bool:
        from ..backend.meshio import write_mesh

        frame = self._first + self._index
        context.scene.frame_set(frame)
        try:
            mesh, _ = extract(context.evaluated_depsgraph_get(), self.voxel, self.separate, for_render=True)
            write_mesh(mesh, self._path(frame))
        except (SceneError, OSError) as exc:
            self.report({"ERROR"}, f"Skeleton Blobs: frame {frame}: {exc}")
            return False
        self._written += 1
        self._index += 1
        return True

    def modal(self, context, event):
        if event.type == "ESC":
            return self._finish(context, cancelled=True)
        if event.type == "TIMER":
            if not self._step(context):
                return self._finish(context, cancelled=True)
            context.window_manager.progress_update(self._index)
            context.workspace.status_text_set(f"Bake Mesh Sequence {self._index}/{self._count} (Esc to cancel)")
            if self._index >= self._count:
                return self._finish(context)
        return {"RUNNING_MODAL"}

    def _finish(self, context, cancelled=False):
        end_modal(self, context)
        context.scene.frame_set(self._frame0)
        done = f"{self._written} of {self._count} frames to {self._dir}"
        self.report({"WARNING"} if cancelled else {"INFO"}, f"Skeleton Blobs: {'stopped: ' if cancelled else ''}{done}")
        return {"CANCELLED"} if cancelled else {"FINISHED"}


def menu_convert(self, context):
    self.layout.operator(SKELETON_BLOBS_OT_convert_to_mesh.bl_idname, icon="META_BALL")


CLASSES = (SKELETON_BLOBS_OT_convert_to_mesh, SKELETON_BLOBS_OT_add_live_mesh, SKELETON_BLOBS_OT_bake_mesh)


@bpy.app.handlers.persistent
def _frame_handler(scene, depsgraph=None):
    on_frame_change(scene, depsgraph if depsgraph is not None else bpy.context.evaluated_depsgraph_get())


@bpy.app.handlers.persistent
def _change_handler(scene, depsgraph=None):
    on_change(scene, depsgraph)


def _handler_lists():
    h = bpy.app.handlers
    return ((h.frame_change_post, _frame_handler), (h.depsgraph_update_post, _change_handler))


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_object_convert.append(menu_convert)
    for handlers, fn in _handler_lists():
        if fn not in handlers:
            handlers.append(fn)


def unregister():
    for handlers, fn in _handler_lists():
        while fn in handlers:
            handlers.remove(fn)
    bpy.types.VIEW3D_MT_object_convert.remove(menu_convert)
    if bpy.app.timers.is_registered(_deferred):
        bpy.app.timers.unregister(_deferred)
    _state.update(busy=False, pending=False)
    _previous.clear()
    for cls in reversed(CLASSES):
        if cls.is_registered:
            bpy.utils.unregister_class(cls)
