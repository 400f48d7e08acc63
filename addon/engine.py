"""RenderEngine SKELETON_BLOBS: F12, Render Animation, `blender -b file.blend -a`, bpy scripts.

It sits in Blender's pipeline as Blender's own engines do: one render per view layer, into that
layer; border renders (with or without crop); the view layer's pass toggles decide the passes,
named as Blender's own engines name them in the running version (Combined, Depth, Normal, the
object index pass, and BlobID, the 1-based blob index); Film > Transparent off puts the world's
colour behind the blobs; holdout collections and objects cut alpha. Settings it does not honour
yet are named in a warning. Progress and cancel go through the engine.
"""

import math

import bpy
import numpy as np

from ..backend.checks import SceneError, printable
from ..backend.output import index_planes
from . import gather, messages, runtime

ENGINE = "SKELETON_BLOBS"  # the render engine's identifier (scene.render.engine)


def object_index_pass() -> str:
    """Blender's name of the object index pass: "IndexOB" up to 4.x, "Object Index" from 5.0."""
    return "Object Index" if bpy.app.version >= (5, 0, 0) else "IndexOB"


def passes(view_layer):
    """(name, channels, channel ids, kind) of every pass besides Combined, as the view layer's
    toggles ask for them."""
    out = []
    if view_layer.use_pass_z:
        out.append(("Depth", 1, "Z", "VALUE"))
    if view_layer.use_pass_normal:
        out.append(("Normal", 3, "XYZ", "VECTOR"))
    if view_layer.use_pass_object_index:
        out.append((object_index_pass(), 1, "X", "VALUE"))
    settings = getattr(view_layer, "skeleton_blobs", None)
    if settings is None or settings.use_pass_blob_id:
        out.append(("BlobID", 1, "X", "VALUE"))
    return out


class Cancelled(Exception):
    """Blender asked to stop (Esc): test_break()."""


class Interrupted(Exception):
    """Ctrl-C reached a headless render (runtime.interrupted())."""


INTERRUPTED = "interrupted"


def result_planes(result, pass_index: np.ndarray, mesh_pass_index=None):
    """Backend result (rows top-down) -> {pass name: (H*W, channels) float32, rows bottom-up}."""
    flip = lambda a: np.ascontiguousarray(a[::-1]).reshape(result.height * result.width, -1)  # noqa: E731
    index, ids = index_planes(result.object_id, pass_index, mesh_pass_index)
    return {
        "Combined": flip(result.rgba.astype(np.float32)),
        "Depth": flip(result.depth.astype(np.float32)),
        "Normal": flip(result.normal.astype(np.float32)),
        object_index_pass(): flip(index.astype(np.float32)),
        "BlobID": flip(ids.astype(np.float32)),
    }


def border_window(render, width: int, height: int):
    """The border region of a width x height render as (x0, y0, w, h), rows from the top, as
    Blender clips the result to it (its corners truncated to whole pixels); None without a border."""
    if not render.use_border:
        return None
    x0, x1 = int(render.border_min_x * width), int(render.border_max_x * width)
    y0, y1 = int(render.border_min_y * height), int(render.border_max_y * height)  # from the bottom
    x0, y0 = min(max(x0, 0), width - 1), min(max(y0, 0), height - 1)
    x1, y1 = min(max(x1, x0 + 1), width), min(max(y1, y0 + 1), height)
    return x0, height - y1, x1 - x0, y1 - y0


def film_background(scene):
    """The opaque film's background: the world's colour with alpha 1 (gather.film_color)."""
    return (*gather.film_color(scene), 1.0)


def unhonoured(scene, depsgraph, cam_ob):
    """The settings of this render that the engine does not honour yet, one phrase each."""
    out = []
    cam = cam_ob.data
    if cam.type not in ("PERSP", "ORTHO", "PANO"):
        out.append("custom (OSL) cameras (rendered as perspective)")
    r = scene.render
    if r.use_multiview:
        out.append("stereoscopy and multiview")
    if scene.skeleton_blobs.lighting != "STUDIO":
        lights = [inst.object.data for inst in depsgraph.object_instances if inst.object.type == "LIGHT"]
        if any(gather.light_emission(li)[1] for li in lights):
            out.append("a light's shader nodes beyond an Emission colour and strength "
                       "(its colour and power light the blobs)")
        if any(li.type == "AREA" and getattr(li, "spread", math.pi) < math.pi - 1e-6 for li in lights):
            out.append("an area light's spread (it lights as a full 180 degrees)")
        if gather.world_is_textured(scene):
            out.append("the world's texture (its viewport colour lights the blobs)")
    out += _unhonoured_objects(scene, depsgraph)
    for inst in depsgraph.object_instances:
        ob = inst.object
        if ob.type == "CURVE" and getattr(ob, "skeleton_blob", None) is not None and ob.skeleton_blob.enabled:
            cu = ob.data
            beveled_by_object = cu.bevel_mode == "OBJECT" and cu.bevel_object is not None
            if cu.extrude > 0 or beveled_by_object or cu.bevel_mode == "PROFILE":
                out.append("a curve's extrude and bevel profile (a line blob is round: Bevel Depth, the points' "
                           "radii and the taper give its thickness)")
                break
    return out


# the passes of a view layer the engine does not write
UNWRITTEN_PASSES = (("use_pass_mist", "Mist"), ("use_pass_position", "Position"), ("use_pass_vector", "Vector"),
                    ("use_pass_uv", "UV"))


GEOMETRY = ("MESH", "CURVES", "POINTCLOUD", "VOLUME", "FONT", "SURFACE", "META", "GPENCIL", "GREASEPENCIL")


def _unhonoured_objects(scene, depsgraph) -> list:
    """What of the scene's objects, materials and passes the engine does not render yet."""
    out, materials, undrawn, catcher, squashed, elliptic = [], [], False, False, False, False
    seen = set()
    drawn = scene.skeleton_blobs.use_scene_meshes
    for ob in depsgraph.objects:
        blob = getattr(ob, "skeleton_blob", None)
        if ob.type in ("EMPTY", "CURVE") and blob is not None and blob.enabled:
            axes = [v.length for v in ob.matrix_world.to_3x3().col]
            uneven = max(axes) - min(axes) > 1e-6 * max(max(axes), 1e-30)
            squashed |= ob.type == "EMPTY" and uneven
            if ob.type == "CURVE" and uneven and not elliptic:
                m = np.array(ob.matrix_world)
                elliptic = any(gather.elliptic_cross_section(m, pts) for pts, _ in gather.spline_polylines(ob.data))
            mat = gather.blob_material(ob, blob)
            if mat is not None and mat.name not in seen:
                seen.add(mat.name)
                materials += gather.material_unread(mat)
        elif ob.type in GEOMETRY or (ob.type == "CURVE" and blob is not None and not blob.enabled):
            undrawn |= ob.type not in gather.MESH_TYPES  # hair curves, point clouds, volumes, grease pencil
            catcher |= bool(getattr(ob, "is_shadow_catcher", False))  # (lights report True)
            if drawn and gather.is_scene_mesh(ob):  # a scene mesh's materials, read as a blob's
                for slot in ob.material_slots:
                    if slot.material is not None and slot.material.name not in seen:
                        seen.add(slot.material.name)
                        materials += gather.material_unread(slot.material)
    out += materials
    if squashed:
        out.append("a point blob's non-uniform scale (it is a sphere of its largest axis' scale, not an ellipsoid)")
    if elliptic:
        out.append("a line blob's scale that differs across the line (it is round, of the mean thickness, not "
                   "elliptic)")
    if catcher:
        out.append("shadow catchers")
    passes = sorted({label for vl in scene.view_layers if vl.use for attr, label in UNWRITTEN_PASSES
                     if getattr(vl, attr, False)})
    if passes:
        out.append(f"the {', '.join(passes)} pass{'es' if len(passes) > 1 else ''}")
    if undrawn and drawn:
        out.append("hair curves, point clouds, volumes and grease pencil (the scene's meshes, curves and text "
                   "are drawn)")
    return out


class SkeletonBlobsRenderEngine(bpy.types.RenderEngine):
    bl_idname = ENGINE
    bl_label = "Skeleton Blobs"
    bl_use_preview = False
    bl_use_postprocess = True

    # --- the 3D viewport's Rendered shading ---------------------------------------------------------
    def view_update(self, context, depsgraph):
        """The scene changed: the live results (overlay, Image, this view) render again."""
        from .live.timer import request_update

        request_update()

    def view_draw(self, context, depsgraph):
        """Rendered shading: the blobs as F12 renders them (the film's background, the scene's
        display transform, in camera view the camera's panorama or lens), through the overlay's
        drawing and its worker thread."""
        from .live import overlay

        scene = depsgraph.scene
        background = (0.0, 0.0, 0.0, 0.0) if scene.render.film_transparent else film_background(scene)
        overlay.draw_view(context, 1.0, background, rendered=True)

    def update_render_passes(self, scene=None, renderlayer=None):
        self.register_pass(scene, renderlayer, "Combined", 4, "RGBA", "COLOR")
        for name, channels, chan_id, kind in passes(renderlayer):
            self.register_pass(scene, renderlayer, name, channels, chan_id, kind)

    def render(self, depsgraph):
        """One view layer of one frame. Every result begun here is ended on every path (an
        unended result takes Blender down), and every failure becomes a message, never an
        exception out of here."""
        scene = depsgraph.scene
        view_layer = depsgraph.view_layer
        width, height = self.resolution_x, self.resolution_y
        settings = scene.skeleton_blobs
        for name, channels, chan_id, _ in passes(view_layer):
            self.add_pass(name, channels, chan_id, layer=view_layer.name)
        window = border_window(scene.render, width, height)
        w, h = (window[2], window[3]) if window is not None else (width, height)
        result = self.begin_result(0, 0, w, h, layer=view_layer.name)  # relative to the border, if any
        cancel = False
        try:
            if runtime.interrupted():  # Ctrl-C during an earlier frame of this animation: render no more
                raise Interrupted()
            planes = self._render_planes(depsgraph, width, height, window, settings)
            layer = result.layers[0]
            for rp in layer.passes:
                data = planes.get(rp.name)
                if data is not None and data.shape[1] == rp.channels and data.size == len(rp.rect) * rp.channels:
                    rp.rect.foreach_set(data.ravel())
        except Cancelled:
            cancel = True
        except (Interrupted, KeyboardInterrupt):
            # failed rather than cancelled: an ERROR report stops the animation, where a cancelled
            # result with multilayer EXR output takes Blender 5.0 down
            runtime.set_interrupted()
            self._fail(INTERRUPTED)
        except (SceneError, ValueError) as exc:
            self._fail(str(exc))
        except Exception as exc:  # a bug or the environment (a kernel cache that cannot be written...)
            self._fail(f"{type(exc).__name__}: {exc}")
        finally:
            self.end_result(result, cancel=cancel)

    def _stop_if_cancelled(self):
        if self.test_break():
            raise Cancelled()

    def _fail(self, message: str):
        """The frame failed: the render window shows why (error_set), and the ERROR report stops
        an animation there (Blender then writes no further frame) and fails the render operator."""
        message = f"Skeleton Blobs: {printable(messages.ui_names(message), limit=400)}"
        self.error_set(message)
        self.report({"ERROR"}, message)

    def _render_planes(self, depsgraph, width, height, window, settings):
        scene = depsgraph.scene
        cam_ob = self.camera_override or scene.camera
        if cam_ob is None:
            raise ValueError("the scene has no camera")
        cam_ob = cam_ob.evaluated_get(depsgraph)
        camera = gather.camera_from_object(cam_ob)
        snap = gather.build_scene(depsgraph, camera, width, height, settings.samples, report=self.report,
                                  with_meshes=True)
        if scene.render.use_motion_blur and settings.samples > 1 and (snap.objects or snap.point_blobs):
            snap.motion = gather.motion_steps(depsgraph, cam_ob.original, snap, width, height, settings.samples,
                                              self.frame_set, self._stop_if_cancelled)
        snap = snap.validate()
        renderer = runtime.get_renderer(settings.device)
        for msg in runtime.take_notices():
            self.report({"WARNING"}, msg)
        for what in unhonoured(scene, depsgraph, cam_ob):
            self.report({"WARNING"}, f"Skeleton Blobs does not render {what} yet")
        self.update_stats("", f"Skeleton Blobs: {snap.num_objects} blobs on {renderer.device}")

        def progress(fraction):
            self.update_progress(fraction)
            if self.test_break():
                raise Cancelled()
            if runtime.interrupted():
                raise Interrupted()

        background = (0.0, 0.0, 0.0, 0.0) if scene.render.film_transparent else film_background(scene)
        area = (window[2] * window[3]) if window is not None else width * height
        res = renderer.render(snap, progress=progress if area * settings.samples > 1 << 16 else None, window=window,
                              background=background)
        if runtime.interrupted():  # Ctrl-C while this frame rendered: it is not written
            raise Interrupted()
        meshes = snap.meshes
        return result_planes(res, snap.pass_index.astype(np.float32),
                             None if meshes is None else meshes.pass_index.astype(np.float32))


def register():
    bpy.utils.register_class(SkeletonBlobsRenderEngine)


def unregister():
    if SkeletonBlobsRenderEngine.is_registered:
        bpy.utils.unregister_class(SkeletonBlobsRenderEngine)
