"""Operators: add blobs, update the Image, export a JSON scene, render a turntable."""

import math
import os

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..backend.camera import Camera
from ..backend.checks import SceneError
from . import gather, runtime
from .live import image
from .modal import end_modal, start_modal


class SKELETON_BLOBS_OT_add_point_blob(bpy.types.Operator):
    """Add an empty that is a point skeleton blob"""

    bl_idname = "skeleton_blobs.add_point_blob"
    bl_label = "Point Blob"
    bl_options = {"REGISTER", "UNDO"}

    radius: FloatProperty(name="Radius", default=0.5, min=1e-4, unit="LENGTH", description="Surface radius")

    def execute(self, context):
        ob = bpy.data.objects.new("Point Blob", None)
        ob.empty_display_type = "SPHERE"
        ob.empty_display_size = self.radius
        _add_blob(context, ob, self.radius)
        return {"FINISHED"}


class SKELETON_BLOBS_OT_add_line_blob(bpy.types.Operator):
    """Add a curve that is a line skeleton blob"""

    bl_idname = "skeleton_blobs.add_line_blob"
    bl_label = "Line Blob"
    bl_options = {"REGISTER", "UNDO"}

    radius: FloatProperty(name="Radius", default=0.3, min=1e-4, unit="LENGTH", description="Surface radius")
    length: FloatProperty(name="Length", default=2.0, min=1e-3, unit="LENGTH", description="Length of the line")

    def execute(self, context):
        curve = bpy.data.curves.new("Line Blob", "CURVE")
        curve.dimensions = "3D"
        spline = curve.splines.new("BEZIER")
        spline.bezier_points.add(1)
        half = self.length / 2
        for bp, x in zip(spline.bezier_points, (-half, half)):
            bp.co = (x, 0, 0)
            bp.handle_left_type = bp.handle_right_type = "AUTO"
        ob = bpy.data.objects.new("Line Blob", curve)
        _add_blob(context, ob, self.radius)
        return {"FINISHED"}


def _add_blob(context, ob, radius):
    """Make `ob` a blob at the 3D cursor, link it to the active collection and select it."""
    ob.location = context.scene.cursor.location
    ob.skeleton_blob.enabled = True
    ob.skeleton_blob.radius = radius
    ob.skeleton_blob.color = _next_color(context)
    context.collection.objects.link(ob)
    for o in context.selected_objects:
        o.select_set(False)
    ob.select_set(True)
    context.view_layer.objects.active = ob


def _next_color(context):
    n = sum(1 for o in context.scene.objects if o.skeleton_blob.enabled)
    hue = (n * 0.618034) % 1.0
    import colorsys

    return colorsys.hsv_to_rgb(hue, 0.65, 0.8)


class SKELETON_BLOBS_OT_update_image(bpy.types.Operator):
    """Render the scene camera into the "Skeleton Blobs" image now"""

    bl_idname = "skeleton_blobs.update_image"
    bl_label = "Update Image"

    def execute(self, context):
        img = image.update_image(gather.current_depsgraph(context), report=self.report)
        for msg in runtime.take_notices():
            self.report({"WARNING"}, msg)
        if img is None:
            return {"CANCELLED"}
        self.report({"INFO"}, f"Skeleton Blobs: updated image '{img.name}' ({img.size[0]}x{img.size[1]})")
        return {"FINISHED"}


class SKELETON_BLOBS_OT_export_json(bpy.types.Operator, ExportHelper):
    """Export the current frame as a Skeleton Blobs JSON scene file"""

    bl_idname = "skeleton_blobs.export_json"
    bl_label = "Export Skeleton Blobs Scene"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        from ..backend.sceneio import save_scene

        depsgraph = gather.current_depsgraph(context)
        try:
            snap = export_scene(depsgraph)
            save_scene(snap, self.filepath)
        except (SceneError, ValueError, OSError) as exc:
            self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
            return {"CANCELLED"}
        meshes = depsgraph.scene.skeleton_blobs.use_scene_meshes and any(
            inst.object is not None and gather.is_scene_mesh(inst.object) for inst in depsgraph.object_instances)
        left = [what for what, there in (("meshes", meshes), ("textured materials", snap.programs is not None))
                if there]
        if left:  # the scene file holds blobs, lights and the camera only
            self.report({"WARNING"}, f"Skeleton Blobs: wrote {self.filepath} ({snap.num_objects} blobs); the scene's "
                                     f"{' and '.join(left)} are not in scene files (render the .blend to have them)")
        else:
            self.report({"INFO"}, f"Skeleton Blobs: wrote {self.filepath} ({snap.num_objects} blobs)")
        return {"FINISHED"}


def export_scene(depsgraph):
    """The current frame as F12 renders it: the film, and with motion blur on, the shutter's
    time samples (the skeletons and the camera at each)."""
    scene = depsgraph.scene
    w, h = gather.render_size(scene)
    camera = gather.scene_camera(depsgraph)
    samples = scene.skeleton_blobs.samples
    snap = gather.build_scene(depsgraph, camera, w, h, samples, for_render=True)
    if scene.render.use_motion_blur and samples > 1 and (snap.objects or snap.point_blobs):
        snap.motion = gather.motion_steps(depsgraph, scene.camera, snap, w, h, samples,
                                          lambda frame, subframe: scene.frame_set(frame, subframe=subframe),
                                          lambda: None)
    return snap.validate()


# --- turntable ----------------------------------------------------------------------------------

def blob_bounds(snap):
    """The box around every blob of a ValidScene, with room for its deformation (1.6 radii)."""
    pad = np.repeat(snap.rho * 1.6, snap.point_counts)[:, None]
    return (snap.points - pad).min(0), (snap.points + pad).max(0)


def turntable_camera(lo, hi, angle, elevation, lens, width, height, projection="PERSP"):
    """The orbit's camera at `angle`: a perspective camera framing the bounds, or a panoramic
    one (EQUIRECTANGULAR: a 360 degree view) in the same place, looking at them."""
    from ..backend.camera import Panorama, frame_bounds

    d = np.array([math.cos(angle) * math.cos(elevation), math.sin(angle) * math.cos(elevation), -math.sin(elevation)])
    cam = frame_bounds(lo, hi, direction=d, lens=lens, width=width, height=height)
    if projection != "PERSP":
        cam.type, cam.panorama = "PANO", Panorama(type=projection)
        cam.clip_start = min(cam.clip_start, 1e-3)
    return cam


class SKELETON_BLOBS_OT_turntable(bpy.types.Operator):
    """Render a turntable: a camera orbiting the blobs' bounds, written as EXR and PNG sequences"""

    bl_idname = "skeleton_blobs.turntable"
    bl_label = "Render Turntable"

    directory: StringProperty(name="Folder", subtype="DIR_PATH", default="//turntable/",
                              description="Where the frames go (turntable_####.exr and .png)")
    frames: IntProperty(name="Frames", default=36, min=1, max=10000, description="Frames in one full orbit")
    elevation: FloatProperty(name="Elevation", default=math.radians(20), subtype="ANGLE",
                             description="Camera height angle above the blobs' centre")
    lens: FloatProperty(name="Focal Length", default=50.0, min=1.0, description="Lens of the orbiting camera (mm)")
    projection: EnumProperty(name="Projection", default="PERSP", description="What the orbiting camera sees",
                             items=[("PERSP", "Perspective", "The blobs framed through the focal length"),
                                    ("EQUIRECTANGULAR", "360° Equirectangular",
                                     "All around the orbit's point, the blobs in the middle (for VR and "
                                     "environment maps; use a 2:1 resolution)"),
                                    ("FISHEYE_EQUIDISTANT", "Fisheye (Dome)",
                                     "A 180 degree circular fisheye looking at the blobs")])

    modal_timer = None  # modal.start_modal sets it

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        if not self._start(context):
            return {"CANCELLED"}
        if bpy.app.background or not context.window_manager.windows:
            while self._index < self.frames:  # no event loop: run to the end
                try:
                    self._step(context)
                except (SceneError, ValueError, OSError) as exc:
                    self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
                    return self._finish(context, cancelled=True)
            return self._finish(context)
        return start_modal(self, context, self.frames)

    def _start(self, context):
        from ..backend.files import check_output

        depsgraph = gather.current_depsgraph(context)
        scene = context.scene
        self._w, self._h = gather.render_size(scene)
        try:
            probe = gather.build_scene(depsgraph, Camera(), self._w, self._h,
                                       scene.skeleton_blobs.samples, for_render=True).validate()
            if not probe.num_objects:
                self.report({"ERROR"}, "Skeleton Blobs: no enabled blobs to orbit")
                return False
            self._dir = bpy.path.abspath(self.directory)
            check_output(os.path.join(self._dir, "turntable_0000.exr"), "turntable")
            os.makedirs(self._dir, exist_ok=True)
        except (SceneError, ValueError, OSError) as exc:
            self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
            return False
        self._snap = probe
        self._lo, self._hi = blob_bounds(probe)
        self._index = 0
        self._written = []
        self._buffers = None  # read-back buffers, reused frame after frame (save_with_blender copies)
        return True

    def _step(self, context):
        i = self._index
        angle = 2 * math.pi * i / self.frames - math.pi / 2
        snap = self._snap.with_camera(turntable_camera(self._lo, self._hi, angle, self.elevation, self.lens,
                                                       self._w, self._h, self.projection))
        renderer = runtime.get_renderer(context.scene.skeleton_blobs.device)
        self._buffers = renderer.host_buffers(self._w, self._h, rgba_only=True, reuse=self._buffers)
        res = renderer.render(snap, bottom_up=True, rgba_only=True, into=self._buffers)
        for ext, fmt in (("exr", "OPEN_EXR"), ("png", "PNG")):
            self._written.append(image.save_with_blender(res.rgba, os.path.join(self._dir, f"turntable_{i:04d}.{ext}"),
                                                         fmt, context.scene))
        self._index += 1

    def modal(self, context, event):
        if event.type == "ESC":
            return self._finish(context, cancelled=True)
        if event.type == "TIMER":
            try:
                self._step(context)
            except (SceneError, ValueError, OSError) as exc:
                self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
                return self._finish(context, cancelled=True)
            context.window_manager.progress_update(self._index)
            context.workspace.status_text_set(f"Turntable {self._index}/{self.frames} (Esc to cancel)")
            if self._index >= self.frames:
                return self._finish(context)
        return {"RUNNING_MODAL"}

    def _finish(self, context, cancelled=False):
        end_modal(self, context)
        image.forget_scratch()
        done = self._index
        if cancelled:
            self.report({"WARNING"}, f"Skeleton Blobs: turntable cancelled after {done} of {self.frames} frames")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Skeleton Blobs: wrote {done} turntable frames to {self._dir}")
        return {"FINISHED"}


class SKELETON_BLOBS_OT_doctor(bpy.types.Operator):
    """Check that this Blender renders the current scene with Skeleton Blobs: the add-on, the
    device, the kernels, the scene's engine and camera (for a farm: see the README)"""

    bl_idname = "skeleton_blobs.doctor"
    bl_label = "Check Set-up (Doctor)"

    def execute(self, context):
        from .. import doctor
        from .preflight import check_scene

        lines = []
        report = doctor.Report(out=lines.append)
        doctor.check_environment(report)
        renderer = doctor.check_renderer(report, context.scene.skeleton_blobs.device.lower())
        report.ok("Blender", bpy.app.version_string)
        check_scene(report, context.scene, context.evaluated_depsgraph_get(), renderer)
        for line in lines:
            print(line)
        if report.failed:
            self.report({"ERROR"}, "Skeleton Blobs doctor: " + "; ".join(report.failed))
            return {"CANCELLED"}
        self.report({"INFO"}, "Skeleton Blobs doctor: ready")
        return {"FINISHED"}


class SKELETON_BLOBS_MT_add(bpy.types.Menu):
    bl_idname = "SKELETON_BLOBS_MT_add"
    bl_label = "Skeleton Blob"

    def draw(self, context):
        self.layout.operator(SKELETON_BLOBS_OT_add_point_blob.bl_idname, icon="MESH_UVSPHERE")
        self.layout.operator(SKELETON_BLOBS_OT_add_line_blob.bl_idname, icon="CURVE_PATH")


def menu_add(self, context):
    self.layout.menu(SKELETON_BLOBS_MT_add.bl_idname, icon="META_BALL")


def menu_export(self, context):
    self.layout.operator(SKELETON_BLOBS_OT_export_json.bl_idname, text="Skeleton Blobs Scene (.json)")


CLASSES = (SKELETON_BLOBS_OT_add_point_blob, SKELETON_BLOBS_OT_add_line_blob, SKELETON_BLOBS_OT_update_image,
           SKELETON_BLOBS_OT_export_json, SKELETON_BLOBS_OT_turntable, SKELETON_BLOBS_OT_doctor, SKELETON_BLOBS_MT_add)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_add.append(menu_add)
    bpy.types.TOPBAR_MT_file_export.append(menu_export)


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(menu_export)
    bpy.types.VIEW3D_MT_add.remove(menu_add)
    for cls in reversed(CLASSES):
        if cls.is_registered:  # Blender's own shutdown may have gone first
            bpy.utils.unregister_class(cls)
