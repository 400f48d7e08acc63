"""The "Skeleton Blobs" Image: the scene camera's view, kept current on frame changes and edits
(through the worker, handlers.tick stores it), or rendered now (`update_image`)."""

import bpy
import numpy as np

from ..backend.scene import SceneError
from . import gather, runtime
from .state import LIVE
from .worker import submit

IMAGE_NAME = "Skeleton Blobs"


def image_size(scene):
    w, h = gather.render_size(scene)
    iw = scene.skeleton_blobs.image_width
    return iw, max(1, round(iw * h / w))


def store_image(rgba_bottom_up: np.ndarray, name: str = IMAGE_NAME):
    """Float RGBA, rows bottom-up (Blender's order: render with bottom_up=True) -> the Image, fast."""
    h, w = rgba_bottom_up.shape[:2]
    img = bpy.data.images.get(name)
    if img is not None and (not img.is_float or tuple(img.size) != (w, h)):
        if tuple(img.size) != (w, h):
            img.scale(w, h)
        if not img.is_float:
            bpy.data.images.remove(img)
            img = None
    if img is None:
        img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
        img.alpha_mode = "PREMUL"
    img.pixels.foreach_set(np.ascontiguousarray(rgba_bottom_up, dtype=np.float32).ravel())
    img.update()
    return img


def image_scene(depsgraph, report=None):
    """The snapshot the Image renders: the scene camera at the Image's size, validated."""
    scene = depsgraph.scene
    w, h = image_size(scene)
    cam = gather.camera_from_object(scene.camera.evaluated_get(depsgraph))
    return gather.build_scene(depsgraph, cam, w, h, scene.skeleton_blobs.viewport_samples, report=report,
                              for_render=True).validate()


def request_image(depsgraph):
    """Render the Image on the worker thread; handlers.tick stores it when it lands."""
    if depsgraph.scene.camera is None:
        return
    try:
        snap = image_scene(depsgraph)
    except (SceneError, ValueError):
        return
    submit(LIVE.image_view, LIVE.version, 1.0, snap, depsgraph.scene.skeleton_blobs.device)


def collect_image():
    """Store the Image's finished render, if one landed."""
    view = LIVE.image_view
    if view.collect() and view.shown[2] is not None:
        store_image(view.shown[2])


def update_image(depsgraph, quiet=False, report=None):
    """Render the scene camera into the "Skeleton Blobs" image now. Returns the image or None."""
    scene = depsgraph.scene
    settings = scene.skeleton_blobs
    if scene.camera is None:
        if report:
            report({"WARNING"}, "Skeleton Blobs: the scene has no camera; the image was not updated")
        return None
    try:
        snap = image_scene(depsgraph, report=report)
        renderer = runtime.get_renderer(settings.device)
        LIVE.sync_buffers = renderer.host_buffers(snap.render.width, snap.render.height, rgba_only=True,
                                                  reuse=LIVE.sync_buffers)
        result = renderer.render(snap, bottom_up=True, rgba_only=True, into=LIVE.sync_buffers)
    except (SceneError, ValueError) as exc:
        if report:
            report({"ERROR"}, f"Skeleton Blobs: {exc}")
        elif not quiet:
            print(f"Skeleton Blobs: {exc}")
        return None
    return store_image(result.rgba)
