"""Headless rendering of .blend files with bpy from PyPI (python -m skeleton_blobs render X.blend).

Opens the file, registers the add-on in this process, selects the SKELETON_BLOBS engine and
lets Blender's own pipeline write the frames (multilayer EXR with Combined, Depth, Normal,
IndexOB and BlobID), exactly as `blender -b file.blend -a` would.
"""

import os
import re
import sys

from ..backend.scene import SceneError


def _import_bpy():
    try:
        import bpy  # noqa: F401
    except ImportError:
        raise SceneError("rendering a .blend needs bpy: pip install bpy==5.0.1 (Python 3.11)") from None
    return bpy


def ensure_registered():
    import bpy

    from .. import register

    if not hasattr(bpy.types.Scene, "skeleton_blobs"):
        register()


def parse_frames(text, scene):
    if not text:
        return scene.frame_start, scene.frame_end
    m = re.fullmatch(r"\s*(-?\d+)\s*(?:[-:]\s*(-?\d+))?\s*", text)
    if not m:
        raise SceneError(f"--frames: expected A-B or A, got {text!r}")
    a = int(m.group(1))
    b = int(m.group(2)) if m.group(2) is not None else a
    if b < a:
        raise SceneError(f"--frames: the end ({b}) is before the start ({a})")
    return a, b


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


def combined_to_png(exr_path: str, png_path: str) -> None:
    """A display-referred PNG preview from a multilayer EXR's Combined pass."""
    import numpy as np

    from ..backend.output import read_exr, write_png

    ch = read_exr(exr_path)
    get = lambda c: next(v for k, v in ch.items() if k.endswith(f"Combined.{c}"))  # noqa: E731
    write_png(np.stack([get(c) for c in "RGBA"], axis=-1), png_path)


def render_blend(path, out_dir, frames=None, device="auto", width=None, height=None, png=False, log=print) -> int:
    bpy = _import_bpy()
    path = os.path.abspath(path)
    ensure_registered()  # before loading, so the file's engine and settings resolve
    try:
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    except RuntimeError as exc:
        raise SceneError(f"{path}: cannot open the .blend file ({str(exc).strip().splitlines()[-1]})") from None
    scene = bpy.context.scene
    if scene.camera is None:
        raise SceneError(f"{path}: the scene '{scene.name}' has no camera")
    dev = (device or "auto").upper()
    if dev.startswith("CUDA"):
        dev = "CUDA"
    if dev not in {"AUTO", "CPU", "CUDA"}:
        raise SceneError(f"--device: expected auto, cpu or cuda, got {device!r}")
    scene.skeleton_blobs.device = dev
    scene.render.engine = "SKELETON_BLOBS"
    if width:
        scene.render.resolution_x = width
        scene.render.resolution_percentage = 100
    if height:
        scene.render.resolution_y = height
        scene.render.resolution_percentage = 100
    a, b = parse_frames(frames, scene)
    scene.frame_start, scene.frame_end = a, b
    os.makedirs(out_dir, exist_ok=True)
    configure_output(scene, out_dir)
    result = bpy.ops.render.render(animation=True)
    if "FINISHED" not in result:
        raise SceneError(f"{path}: rendering was cancelled")
    written = [scene.render.frame_path(frame=f) for f in range(a, b + 1)]
    missing = [w for w in written if not os.path.exists(w)]
    if missing:
        raise SceneError(f"{path}: Blender did not write {missing[0]}")
    if png:
        for w in written:
            combined_to_png(w, os.path.splitext(w)[0] + ".png")
    log(f"{out_dir}: {len(written)} frame(s) {a}-{b} of {os.path.basename(path)}" + (" (EXR and PNG)" if png else ""))
    sys.stdout.flush()
    return 0
