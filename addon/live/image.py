"""The "Skeleton Blobs" Image: the scene camera's view, kept current on frame changes and edits
(through the worker; timer.tick stores it), or rendered now (`update_image`)."""

import bpy
import numpy as np

from ...backend.checks import SceneError
from .. import gather, runtime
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
    """Render the Image on the worker thread; timer.tick stores it when it lands."""
    if depsgraph.scene.camera is None:
        return
    try:
        snap = image_scene(depsgraph)
    except (SceneError, ValueError):
        return
    submit(LIVE.image_view, LIVE.version, 1.0, snap, depsgraph.scene.skeleton_blobs.device)  # transparent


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


SCRATCH = "__skeleton_blobs_save__"


def save_with_blender(rgba_bottom_up: np.ndarray, path: str, file_format: str, scene):
    """Write premultiplied scene-linear RGBA (rows bottom-up) through Blender's own image writer,
    with the scene's colour management for display formats (view transform, look, exposure,
    gamma), as Blender saves a render; all or nothing (backend.files)."""
    from ...backend.files import atomic_write

    h, w = rgba_bottom_up.shape[:2]
    img = bpy.data.images.get(SCRATCH)
    if img is not None and (tuple(img.size) != (w, h) or not img.is_float):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(SCRATCH, w, h, alpha=True, float_buffer=True)
    img.alpha_mode = "PREMUL"
    img.pixels.foreach_set(np.ascontiguousarray(rgba_bottom_up, np.float32).ravel())
    settings = scene.render.image_settings
    media = getattr(settings, "media_type", None)  # Blender 5.0: multilayer EXR is a media type of its own
    old = (settings.file_format, settings.color_mode, settings.color_depth)
    try:
        if media is not None:
            settings.media_type = "IMAGE"
        settings.file_format = file_format
        settings.color_mode = "RGBA"
        settings.color_depth = "32" if file_format.startswith("OPEN_EXR") else "8"
        atomic_write(path, lambda tmp: img.save_render(tmp, scene=scene))
    finally:
        if media is not None:
            settings.media_type = media
        settings.file_format, settings.color_mode, settings.color_depth = old
    return path


def forget_scratch():
    img = bpy.data.images.get(SCRATCH)
    if img is not None:
        bpy.data.images.remove(img)
