"""The live results' main-thread side: a change of the scene asks for a new Image (debounced)
and new overlays; the timer stores finished renders and keeps asking while views settle; the
handlers' work for the Image (its update on a frame change, packing it on save). The worker
thread (worker.py) starts the timer when a render finishes."""

import time

import bpy

from .. import gather
from . import image
from .state import LIVE


def request_update(*_args):
    """The scene changed: re-render the Image (debounced) and every overlay."""
    LIVE.version += 1
    LIVE.image_dirty = True
    ensure_timer(0.05)
    _tag_viewports()


def ensure_timer(first_interval: float = 0.03):
    if not LIVE.timer and not bpy.app.background:
        LIVE.timer = True
        bpy.app.timers.register(tick, first_interval=first_interval)


def _tag_viewports():
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return
    for win in wm.windows:
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def tick():
    """Main-thread timer: update the Image, collect overlay results, schedule settled renders."""
    try:
        scene = bpy.context.scene
        if LIVE.image_dirty and scene is not None and scene.skeleton_blobs.update_image:
            LIVE.image_dirty = False
            image.request_image(bpy.context.evaluated_depsgraph_get())
        image.collect_image()
        busy = LIVE.image_view.pending
        now = time.perf_counter()
        for view in list(LIVE.views.values()):
            if view.collect():
                _tag_viewports()
            refine = view.wanted_refinement(now, view.scale_full) is not None
            if view.wanted_scale(now, view.scale_full, view.scale_moving) is not None or refine:
                _tag_viewports()  # the draw callback asks for it (it has the region and matrices)
            recent = now - view.changed_at < 10.0  # a closed viewport stops asking after that
            busy |= view.pending or (recent and (view.shown is None or view.shown[0] != view.key or refine or (
                view.shown[1] < view.scale_full and view.shown[2] is not None)))
        if busy or LIVE.image_dirty:
            return 0.03
    except ReferenceError:
        pass
    LIVE.timer = False
    return None


def on_frame_change(scene=None, depsgraph=None):
    """A frame change: new overlays and Image."""
    request_update()
    # Background mode has no timers: keep the Image current for the compositor during a
    # headless animation render, but only when something uses it (a node, a fake user).
    if bpy.app.background and scene is not None and depsgraph is not None:
        img = bpy.data.images.get(image.IMAGE_NAME)
        if img is not None and (img.users > 0 or img.use_fake_user) and scene.skeleton_blobs.update_image:
            image.update_image(depsgraph, quiet=True)


_NOT_BLOB_DATA = (bpy.types.Image, bpy.types.NodeTree, bpy.types.Texture, bpy.types.Text)


def _blob_materials() -> set:
    """The names of the materials the engine's pictures read: those blobs take their looks from
    (gather.blob_material), and the scene meshes' (Rendered shading draws them)."""
    names = set()
    for ob in bpy.data.objects:
        s = getattr(ob, "skeleton_blob", None)
        if s is None or not s.enabled:
            if ob.type in gather.MESH_TYPES:
                names.update(slot.material.name for slot in ob.material_slots if slot.material is not None)
            continue
        if s.material is not None:
            names.add(s.material.name)
        names.update(slot.material.name for slot in ob.material_slots if slot.material is not None)
    return names


def changes_no_blob(ids) -> bool:
    """Our own Image update (and a compositor tree or material that uses it) cannot change a
    blob; reacting to it would re-render the Image forever. A material changes the picture only
    when a blob wears it (its node tree's edits come with the material)."""
    if not ids or not all(isinstance(i, (*_NOT_BLOB_DATA, bpy.types.Material)) for i in ids):
        return False
    materials = [i for i in ids if isinstance(i, bpy.types.Material)]
    return not materials or not (_blob_materials() & {m.name for m in materials})


def on_change(scene=None, depsgraph=None):
    if depsgraph is not None and hasattr(depsgraph, "updates"):
        if changes_no_blob([u.id for u in depsgraph.updates]):
            return
    if depsgraph is None and not isinstance(scene, bpy.types.Scene):
        LIVE.forget_views()  # load_post (a file path) or undo: regions and data are new
    request_update()


def on_save(*_args):
    """The Image is generated, so a saved file would reload it blank: pack it when something
    (a material, a compositor node, a fake user) uses it."""
    img = bpy.data.images.get(image.IMAGE_NAME)
    if img is not None and (img.users > 0 or img.use_fake_user) and img.has_data:
        try:
            img.pack()
        except RuntimeError as exc:
            print(f"Skeleton Blobs: the image could not be packed into the file ({exc})")
