"""The deformed blobs as Blender meshes (backend/mesh.py makes them).

- **Convert** (Object > Convert > Skeleton Blobs to Mesh): the current frame's blobs as a new
  mesh object, one for all or one per blob, each blob with its material (meshmaterials.py for a
  textured one); undoable.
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

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..backend.checks import SceneError
from . import gather
from .frames import BLENDER_FRAMES, operator_range
from .live.mesh import LIVE_NAME, mark_animated, update_live
from .meshdata import coordinates, extract, fill_mesh, material_of
from .modal import end_modal, start_modal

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
            mesh, snap = extract(depsgraph, self.voxel, self.separate)
        except SceneError as exc:
            self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
            return {"CANCELLED"}
        if not len(mesh.triangles):
            self.report({"WARNING"}, "Skeleton Blobs: the blobs have no surface to convert")
            return {"CANCELLED"}
        made, copies = [], {}
        for b in (mesh.blobs() if self.separate else [None]):
            part = mesh if b is None else mesh.part(b)
            name = "Skeleton Blobs" if b is None else f"{mesh.names[b]} (mesh)"
            me = bpy.data.meshes.new(name)
            blobs, slot = np.unique(part.triangle_blob, return_inverse=True)  # (part.blobs(), each triangle's)
            for k in blobs.tolist():
                me.materials.append(material_of(mesh.names[k], mesh.colors[k], copies))
            fill_mesh(me, part, slot.astype(np.int32), coords=coordinates(snap, part, list(me.materials)))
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
        mark_animated(ob)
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

    modal_timer = None  # modal.start_modal sets it

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from ..backend.files import check_output

        scene = context.scene
        try:
            self._first, last = operator_range(self.frame_start, self.frame_end, scene)
        except SceneError as exc:
            self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
            return {"CANCELLED"}
        # the range, walked frame by frame (never a list: a range can hold a million frames)
        self._count = last - self._first + 1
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


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_object_convert.append(menu_convert)


def unregister():
    bpy.types.VIEW3D_MT_object_convert.remove(menu_convert)
    for cls in reversed(CLASSES):
        if cls.is_registered:
            bpy.utils.unregister_class(cls)
