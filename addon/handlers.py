"""Every bpy.app handler of the add-on, registered in one place: each only hands over to the
rooms that do the work (live/timer.py: the overlays and the Image; live/mesh.py: the live
meshes; gather's viewport mesh cache), and the 3D viewport's draw handler of the overlay."""

import bpy

from . import gather
from .live import mesh as live_mesh
from .live import overlay, timer
from .live.state import LIVE


@bpy.app.handlers.persistent
def on_frame_change(scene=None, depsgraph=None):
    gather.VIEWPORT_MESHES.clear()  # (an animated mesh: its geometry is the new frame's)
    timer.on_frame_change(scene, depsgraph)
    if scene is not None:
        live_mesh.on_frame_change(scene, depsgraph if depsgraph is not None else bpy.context.evaluated_depsgraph_get())


@bpy.app.handlers.persistent
def on_depsgraph_update(scene=None, depsgraph=None):
    gather.VIEWPORT_MESHES.forget_changed(depsgraph)
    timer.on_change(scene, depsgraph)
    if scene is not None:
        live_mesh.on_change(scene, depsgraph)


@bpy.app.handlers.persistent
def on_load_or_undo(scene=None, depsgraph=None):
    gather.VIEWPORT_MESHES.clear()
    timer.on_change(scene, depsgraph)


@bpy.app.handlers.persistent
def on_save(*args):
    timer.on_save(*args)


def _handler_lists():
    h = bpy.app.handlers
    return ((h.frame_change_post, on_frame_change), (h.depsgraph_update_post, on_depsgraph_update),
            (h.load_post, on_load_or_undo), (h.undo_post, on_load_or_undo), (h.redo_post, on_load_or_undo),
            (h.save_pre, on_save))


def register():
    LIVE.draw_handle = bpy.types.SpaceView3D.draw_handler_add(overlay.draw_overlay, (), "WINDOW", "POST_PIXEL")
    for handlers, fn in _handler_lists():
        if fn not in handlers:
            handlers.append(fn)


def unregister():
    if LIVE.draw_handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(LIVE.draw_handle, "WINDOW")
    for handlers, fn in _handler_lists():
        while fn in handlers:
            handlers.remove(fn)
    if bpy.app.timers.is_registered(timer.tick):
        bpy.app.timers.unregister(timer.tick)
    LIVE.reset()
    live_mesh.reset()
