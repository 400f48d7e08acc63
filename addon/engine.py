"""RenderEngine SKELETON_BLOBS: F12, Render Animation, `blender -b file.blend -a`, bpy scripts.

Passes: Combined, Depth, Normal, IndexOB (the object's pass_index, as in Blender) and BlobID
(1-based blob index, 0 for background). Progress and cancel go through the engine.
"""

import bpy
import numpy as np

from ..backend.scene import SceneError, printable
from . import gather, runtime

EXTRA_PASSES = (("Depth", 1, "Z", "VALUE"), ("Normal", 3, "XYZ", "VECTOR"), ("IndexOB", 1, "X", "VALUE"),
                ("BlobID", 1, "X", "VALUE"))


class Cancelled(Exception):
    """Blender asked to stop (Esc): test_break()."""


class Interrupted(Exception):
    """Ctrl-C reached a headless render (runtime.interrupted())."""


INTERRUPTED = "interrupted"


def result_planes(result, pass_index: np.ndarray):
    """Backend result (rows top-down) -> {pass name: (H*W, channels) float32, rows bottom-up}."""
    flip = lambda a: np.ascontiguousarray(a[::-1]).reshape(result.height * result.width, -1)  # noqa: E731
    ids = result.object_id
    index = np.where(ids > 0, pass_index[np.maximum(ids - 1, 0)] if len(pass_index) else 0, 0)
    return {
        "Combined": flip(result.rgba.astype(np.float32)),
        "Depth": flip(result.depth.astype(np.float32)),
        "Normal": flip(result.normal.astype(np.float32)),
        "IndexOB": flip(index.astype(np.float32)),
        "BlobID": flip(ids.astype(np.float32)),
    }


class SkeletonBlobsRenderEngine(bpy.types.RenderEngine):
    bl_idname = "SKELETON_BLOBS"
    bl_label = "Skeleton Blobs"
    bl_use_preview = False
    bl_use_postprocess = True

    def update_render_passes(self, scene=None, renderlayer=None):
        self.register_pass(scene, renderlayer, "Combined", 4, "RGBA", "COLOR")
        for name, channels, chan_id, kind in EXTRA_PASSES:
            self.register_pass(scene, renderlayer, name, channels, chan_id, kind)

    def render(self, depsgraph):
        """One frame. Every result begun here is ended on every path (an unended result takes
        Blender down), and every failure becomes a message, never an exception out of here."""
        scene = depsgraph.scene
        width, height = self.resolution_x, self.resolution_y
        settings = scene.skeleton_blobs
        for name, channels, chan_id, _ in EXTRA_PASSES:
            self.add_pass(name, channels, chan_id)
        result = self.begin_result(0, 0, width, height)
        cancel = False
        try:
            if runtime.interrupted():  # Ctrl-C during an earlier frame of this animation: render no more
                raise Interrupted()
            planes = self._render_planes(depsgraph, width, height, settings)
            layer = result.layers[0]
            for rp in layer.passes:
                data = planes.get(rp.name)
                if data is not None and data.shape[1] == rp.channels:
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

    def _fail(self, message: str):
        """The frame failed: the render window shows why (error_set), and the ERROR report stops
        an animation there (Blender then writes no further frame) and fails the render operator."""
        message = f"Skeleton Blobs: {printable(message, limit=400)}"
        self.error_set(message)
        self.report({"ERROR"}, message)

    def _render_planes(self, depsgraph, width, height, settings):
        cam_ob = self.camera_override or depsgraph.scene.camera
        if cam_ob is None:
            raise ValueError("the scene has no camera")
        camera = gather.camera_from_object(cam_ob.evaluated_get(depsgraph))
        snap = gather.build_scene(depsgraph, camera, width, height, settings.samples, report=self.report).validate()
        renderer = runtime.get_renderer(settings.device)
        for msg in runtime.take_notices():
            self.report({"WARNING"}, msg)
        self.update_stats("", f"Skeleton Blobs: {snap.num_objects} blobs on {renderer.device}")

        def progress(fraction):
            self.update_progress(fraction)
            if self.test_break():
                raise Cancelled()
            if runtime.interrupted():
                raise Interrupted()

        res = renderer.render(snap, progress=progress if width * height * settings.samples > 1 << 16 else None)
        if runtime.interrupted():  # Ctrl-C while this frame rendered: it is not written
            raise Interrupted()
        return result_planes(res, snap.pass_index.astype(np.float32))


def register():
    bpy.utils.register_class(SkeletonBlobsRenderEngine)


def unregister():
    if SkeletonBlobsRenderEngine.is_registered:
        bpy.utils.unregister_class(SkeletonBlobsRenderEngine)
