"""Headless rendering of .blend files with bpy from PyPI (python -m skeleton_blobs render X.blend).

Opens the file, registers the add-on in this process, selects the SKELETON_BLOBS engine and
lets Blender's own pipeline write the frames (multilayer EXR with Combined, Depth, Normal,
IndexOB and BlobID), exactly as `blender -b file.blend -a` would.

All or nothing: Blender writes the frames into a staging folder inside the output folder, and
they (with their PNG previews) replace the old files only once every frame has rendered. A
failed or interrupted range leaves every earlier output as it was.
"""

import os
import shutil
import signal
import sys

from ..backend.checks import SceneError, printable
from ..backend.files import check_output, make_staging, remove_stale
from ..backend.scene import MAX_RESOLUTION, RenderSettings
from .frames import BLENDER_FRAMES, parse_frames
from .messages import ui_names

BLENDER_MIN_RESOLUTION = 4  # Blender clamps a smaller resolution up to this
STAGING = ".skeleton_blobs-staging."


def _import_bpy():
    try:
        import bpy  # noqa: F401
    except ImportError:
        raise SceneError("rendering a .blend needs bpy: pip install bpy==5.2.3 (Python 3.13; or bpy 5.0.1 with "
                         "Python 3.11)") from None
    return bpy


def ensure_registered():
    import bpy

    from .. import register

    if not hasattr(bpy.types.Scene, "skeleton_blobs"):
        register()


def check_arguments(path, out_dir, frames, device, width, height):
    """Everything about the arguments that can be checked before Blender opens the file."""
    if frames:
        parse_frames(frames)
    dev = (device or "auto").lower()
    if dev not in ("auto", "cpu", "cuda", "cuda:0"):
        raise SceneError(f"--device: a .blend renders on auto, cpu or cuda (the first CUDA device), got {device!r}")
    for name, v in (("width", width), ("height", height)):
        if v is not None and not BLENDER_MIN_RESOLUTION <= v <= MAX_RESOLUTION:
            raise SceneError(f"--{name}: a .blend renders from {BLENDER_MIN_RESOLUTION} to {MAX_RESOLUTION} pixels, "
                             f"got {v}")
    full = os.path.abspath(out_dir)
    if os.path.exists(full) and not os.path.isdir(full):
        raise SceneError(f"--out: {out_dir} is a file; a .blend renders into a folder")
    check_output(os.path.join(full, "frame_0001.exr"), "frames")
    if os.path.abspath(path) == full:
        raise SceneError(f"--out: {out_dir} is the scene file itself")


def configure_output(scene, out_dir):
    """Multilayer EXR frames with every pass, written by Blender into out_dir/frame_####.exr."""
    ims = scene.render.image_settings
    if hasattr(ims, "media_type"):  # Blender 5.0+
        ims.media_type = "MULTI_LAYER_IMAGE"
        ims.file_format = "OPEN_EXR_MULTILAYER"
    else:
        ims.file_format = "OPEN_EXR_MULTILAYER"
    ims.color_depth = "32"
    scene.render.use_file_extension = True
    scene.render.filepath = os.path.join(os.path.abspath(out_dir), "frame_")
    for vl in scene.view_layers:
        vl.use_pass_z = True
        vl.use_pass_normal = True
        vl.use_pass_object_index = True


def combined_to_png(exr_path: str, png_path: str, scene) -> None:
    """A PNG preview of a multilayer EXR's Combined pass, through the scene's colour management
    (as Blender would save the render as a PNG)."""
    import numpy as np

    from ..backend.output import read_exr
    from .live.image import save_with_blender

    ch = read_exr(exr_path)
    get = lambda c: next(v for k, v in ch.items() if k.endswith(f"Combined.{c}"))  # noqa: E731
    save_with_blender(np.stack([get(c) for c in "RGBA"], axis=-1)[::-1], png_path, "PNG", scene)


def remove_stale_staging(out_dir):
    """Staging folders of runs that are gone (backend.files.stale: killed here, or a day old)."""
    remove_stale(out_dir, STAGING)


def _warn_outputs_outside(scene, out_dir):
    """A compositor File Output node writes where the .blend says, not into --out: say so."""
    import bpy

    tree = getattr(scene, "compositing_node_group", None) or getattr(scene, "node_tree", None)
    if tree is None:
        return
    root = os.path.abspath(out_dir) + os.sep
    for node in tree.nodes:
        if getattr(node, "bl_idname", "") == "CompositorNodeOutputFile":
            base = getattr(node, "base_path", None) or getattr(node, "directory", "")
            target = os.path.abspath(bpy.path.abspath(base))
            if not (target + os.sep).startswith(root):
                print(f"warning: the compositor's File Output node '{printable(node.name)}' writes to {target}, "
                      f"outside {out_dir}", file=sys.stderr)


def _catch_ctrl_c(runtime):
    """While Blender renders, Ctrl-C only sets runtime's flag: a KeyboardInterrupt raised inside
    one of Blender's own callbacks takes the process down. The engine renders no further frame
    once it is set, and render_blend raises KeyboardInterrupt after Blender returns. Returns the
    handler to restore (None off the main thread, where signals cannot be caught)."""
    runtime.clear_interrupted()
    try:
        return signal.signal(signal.SIGINT, lambda signum, frame: runtime.set_interrupted())
    except ValueError:
        return None


def open_blend(path):
    """Open a .blend with the add-on registered first, so that the file's engine and settings
    resolve: its scene."""
    bpy = _import_bpy()
    path = os.path.abspath(path)
    ensure_registered()
    try:
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    except RuntimeError as exc:
        raise SceneError(f"{path}: cannot open the .blend file ({str(exc).strip().splitlines()[-1]})") from None
    return bpy.context.scene


def blend_scene(path, frame=None):
    """The validated backend scene of a .blend at `frame` (default: its current frame), as F12
    would gather it; a scene without a camera gets a default one (a mesh needs none)."""
    bpy = _import_bpy()
    scene = open_blend(path)
    if frame is not None:
        if not BLENDER_FRAMES[0] <= frame <= BLENDER_FRAMES[1]:
            raise SceneError(f"--frame: must be between {BLENDER_FRAMES[0]} and {BLENDER_FRAMES[1]}, got {frame}")
        scene.frame_set(frame)
    from .meshdata import blob_scene

    return blob_scene(bpy.context.evaluated_depsgraph_get(), for_render=True)


def open_for_render(path, device="auto", width=None, height=None):
    """Open a .blend to render with this engine on `device` (the add-on registered first, so
    the file's engine and settings resolve), the resolution overridden when given: its scene."""
    scene = open_blend(path)
    if scene.camera is None:
        raise SceneError(f"{path}: the scene '{printable(scene.name)}' has no camera")
    dev = (device or "auto").upper()
    scene.skeleton_blobs.device = "CUDA" if dev.startswith("CUDA") else dev
    scene.render.engine = "SKELETON_BLOBS"
    if width:
        scene.render.resolution_x = width
        scene.render.resolution_percentage = 100
    if height:
        scene.render.resolution_y = height
        scene.render.resolution_percentage = 100
    # the engine's size rule before Blender's pipeline allocates the frame's buffers (a
    # 20000 x 20000 frame would take gigabytes, and a minute, to be refused)
    from .gather import render_size  # (gather needs bpy: imported once it is there)

    try:
        RenderSettings(*render_size(scene), 1).validate()
    except SceneError as exc:
        raise SceneError(f"{path}: {ui_names(str(exc))}") from None
    return scene


def render_blend(path, out_dir, frames=None, device="auto", width=None, height=None, png=False, log=print) -> int:
    check_arguments(path, out_dir, frames, device, width, height)
    bpy = _import_bpy()
    path = os.path.abspath(path)
    from . import runtime

    scene = open_for_render(path, device, width, height)
    a, b = parse_frames(frames, scene)
    scene.frame_start, scene.frame_end = a, b
    out_dir = os.path.abspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    remove_stale_staging(out_dir)
    _warn_outputs_outside(scene, out_dir)
    staging = make_staging(out_dir, STAGING)
    previous = _catch_ctrl_c(runtime)
    try:
        configure_output(scene, staging)
        try:
            result = bpy.ops.render.render(animation=True)
        except RuntimeError as exc:  # the engine's error_set, or Blender's own
            if runtime.interrupted():
                raise KeyboardInterrupt from None
            lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
            first = lines[0] if lines else "the render failed"
            raise SceneError(f"{path}: {first.removeprefix('Error: ')}") from None
        if runtime.interrupted():
            raise KeyboardInterrupt
        if "FINISHED" not in result:
            raise SceneError(f"{path}: rendering was cancelled")
        written = [scene.render.frame_path(frame=f) for f in range(a, b + 1)]
        missing = [w for w in written if not os.path.exists(w)]
        if missing:
            raise SceneError(f"{path}: Blender did not write {missing[0]}")
        if png:
            for w in written:
                combined_to_png(w, os.path.splitext(w)[0] + ".png", scene)
        for name in sorted(os.listdir(staging)):  # every frame is there: now they replace the old ones
            os.replace(os.path.join(staging, name), os.path.join(out_dir, name))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        runtime.clear_interrupted()
    log(f"{out_dir}: {b - a + 1} frame(s) {a}-{b} of {os.path.basename(path)}" + (" (EXR and PNG)" if png else ""))
    sys.stdout.flush()
    return 0
