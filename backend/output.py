"""Result arrays -> files. Every file is written to a temporary name and renamed (`files.py`),
so an existing output is never replaced by a failed or partial write."""

from __future__ import annotations

import numpy as np

from .files import atomic_write, write_all

# The layout of Blender's multilayer EXR as the engine writes it (Blender 5.0's pass names), so
# that one compositing script reads the command line's files and Blender's alike.
LAYER = "ViewLayer"
OBJECT_INDEX_PASS = "Object Index"
EXR_CHANNELS = tuple(f"{LAYER}.{c}" for c in (
    "Combined.R", "Combined.G", "Combined.B", "Combined.A", "Depth.Z", "Normal.X", "Normal.Y", "Normal.Z",
    f"{OBJECT_INDEX_PASS}.X", "BlobID.X"))


def index_planes(object_id: np.ndarray, pass_index=None, mesh_pass_index=None):
    """(object index, blob id) planes of a result's object_id (1-based blob, -1-based mesh
    instance, 0 for none): each blob's and mesh instance's pass index (0 for all without
    them), and the blob's 1-based index (0 for a mesh or nothing)."""
    ids = object_id
    index = np.zeros_like(ids)
    if pass_index is not None and len(pass_index):
        index = np.where(ids > 0, np.asarray(pass_index)[np.clip(ids - 1, 0, len(pass_index) - 1)], 0)
    if mesh_pass_index is not None and len(mesh_pass_index):
        index = np.where(ids < 0, np.asarray(mesh_pass_index)[np.clip(-ids - 1, 0, len(mesh_pass_index) - 1)], index)
    return index, np.maximum(ids, 0)


def exr_channels(result, pass_index=None, mesh_pass_index=None) -> dict:
    """float32 planes (rows top to bottom) under the EXR channel names (index_planes)."""
    f = np.float32
    index, ids = index_planes(result.object_id, pass_index, mesh_pass_index)
    planes = (result.rgba[..., 0], result.rgba[..., 1], result.rgba[..., 2], result.rgba[..., 3], result.depth,
              result.normal[..., 0], result.normal[..., 1], result.normal[..., 2], index, ids)
    return {name: p.astype(f) for name, p in zip(EXR_CHANNELS, planes)}


def exr_writer(result, pass_index=None):
    """write(path): the result as an EXR file (every pass, one part)."""
    import OpenEXR

    channels = {k: np.ascontiguousarray(v) for k, v in exr_channels(result, pass_index).items()}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def write(tmp):
        with OpenEXR.File(header, channels) as f:
            f.write(tmp)

    return write


def write_exr(result, path: str, pass_index=None) -> None:
    atomic_write(path, exr_writer(result, pass_index))


def read_exr(path: str) -> dict:
    """Channel name -> (H, W) float32 array, over every part (Blender's multilayer files have several)."""
    import OpenEXR

    with OpenEXR.File(path, separate_channels=True) as f:
        return {name: np.array(ch.pixels) for part in f.parts for name, ch in part.channels.items()}


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def unpremultiply(rgba: np.ndarray):
    """Premultiplied RGBA -> (straight RGB, alpha (..., 1)); 0 where there is no coverage."""
    alpha = rgba[..., 3:4]
    return np.where(alpha > 1e-6, rgba[..., :3] / np.maximum(alpha, 1e-6), 0.0), alpha


def display_rgba8(rgba: np.ndarray) -> np.ndarray:
    """Premultiplied scene-linear RGBA -> straight-alpha sRGB 8-bit (display referred)."""
    straight, alpha = unpremultiply(rgba)
    out = np.concatenate([linear_to_srgb(straight), np.clip(alpha, 0, 1)], axis=-1)
    return (out * 255.0 + 0.5).astype(np.uint8)


PNG_TRANSFORM = "sRGB, the Standard view transform"


def png_writer(rgba: np.ndarray):
    """write(path): a display-referred PNG preview of premultiplied scene-linear RGBA (rows top-down),
    in PNG_TRANSFORM."""
    from PIL import Image

    image = Image.fromarray(display_rgba8(rgba), mode="RGBA")
    return lambda tmp: image.save(tmp, format="PNG")


def write_png(rgba: np.ndarray, path: str) -> None:
    atomic_write(path, png_writer(rgba))


def write_outputs(outputs) -> None:
    """(path, writer) pairs, all written or none (files.write_all)."""
    write_all(outputs)
