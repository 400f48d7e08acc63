"""The scene's display transform as a 3D lookup table, so that the viewport shows what F12 shows.

Blender applies its colour management (display device, view transform such as AgX, look,
exposure, gamma, curves) when it saves a render, through OpenColorIO, which Python cannot call
directly, and which a draw callback's shaders cannot bind. So the transform is measured once per
change of those settings: a grid of scene-linear colours is saved through Blender's own image
writer as a 16-bit PNG (exactly as a render is saved), read back, and kept as a 33^3 table that
the viewport's shader (and `apply`, its numpy twin) interpolates. The grid's axes are spaced
logarithmically (`encode`), so that dark values get as many entries as bright ones.
"""

import os
import tempfile

import bpy
import numpy as np

LUT_SIZE = 33
SHAPE_BITS = 16.0  # encode(x) = log2(1 + x (2^SHAPE_BITS - 1) / LUT_TOP) / SHAPE_BITS
LUT_TOP = 64.0  # the largest scene-linear value the table holds (brighter clamps there)
SHAPE_SCALE = (2.0 ** SHAPE_BITS - 1.0) / LUT_TOP


def encode(x: np.ndarray) -> np.ndarray:
    """Scene-linear values >= 0 -> table coordinates in [0, 1]."""
    return np.clip(np.log2(1.0 + np.maximum(x, 0.0) * SHAPE_SCALE) / SHAPE_BITS, 0.0, 1.0)


def decode(e: np.ndarray) -> np.ndarray:
    return (np.exp2(np.asarray(e, np.float64) * SHAPE_BITS) - 1.0) / SHAPE_SCALE


def settings_key(scene) -> tuple:
    """Everything of the scene that Blender's display transform depends on."""
    v, d = scene.view_settings, scene.display_settings
    curve = ()
    if v.use_curve_mapping:
        m = v.curve_mapping
        curve = tuple((round(p.location[0], 6), round(p.location[1], 6)) for c in m.curves for p in c.points)
        curve += (tuple(m.black_level), tuple(m.white_level))
    return (d.display_device, v.view_transform, v.look, round(v.exposure, 6), round(v.gamma, 6), v.use_curve_mapping,
            curve, getattr(v, "use_white_balance", False), round(getattr(v, "white_balance_temperature", 0.0), 4),
            round(getattr(v, "white_balance_tint", 0.0), 4))


def bake(scene) -> np.ndarray:
    """The display transform of `scene` on the grid: (N, N, N, 3) float32 display values in
    [0, 1], indexed [blue][green][red]."""
    n = LUT_SIZE
    axis = decode(np.linspace(0.0, 1.0, n))
    b, g, r = np.meshgrid(axis, axis, axis, indexing="ij")
    rgba = np.stack([r, g, b, np.ones_like(r)], axis=-1).reshape(n, n * n, 4)  # rows: blue; columns: r + n g
    name = "__skeleton_blobs_lut__"
    img = bpy.data.images.get(name)
    if img is not None:
        bpy.data.images.remove(img)
    img = bpy.data.images.new(name, n * n, n, alpha=True, float_buffer=True)
    img.pixels.foreach_set(np.ascontiguousarray(rgba, np.float32).ravel())  # Blender's rows are bottom-up
    settings, render = scene.render.image_settings, scene.render
    media = getattr(settings, "media_type", None)
    old = (settings.file_format, settings.color_mode, settings.color_depth, render.dither_intensity)
    folder = tempfile.mkdtemp(prefix="skeleton_blobs_lut_")
    path = os.path.join(folder, "lut.png")
    try:
        if media is not None:
            settings.media_type = "IMAGE"
        settings.file_format, settings.color_mode, settings.color_depth = "PNG", "RGB", "16"
        render.dither_intensity = 0.0
        img.save_render(path, scene=scene)
        back = bpy.data.images.load(path)
        back.colorspace_settings.name = "Non-Color"  # the file's values as they are, not linearised
        px = np.empty(len(back.pixels), np.float32)
        back.pixels.foreach_get(px)
        bpy.data.images.remove(back)
    finally:
        if media is not None:
            settings.media_type = media
        settings.file_format, settings.color_mode, settings.color_depth, render.dither_intensity = old
        bpy.data.images.remove(img)
        try:
            os.remove(path)
            os.rmdir(folder)
        except OSError:
            pass
    return px.reshape(n, n, n, 4)[..., :3].copy()


def lut_for(scene, cache: dict) -> np.ndarray:
    """The scene's table, baked again only when its display settings changed (cache: a dict the
    caller keeps)."""
    key = settings_key(scene)
    if cache.get("key") != key:
        cache.clear()
        cache.update(key=key, lut=bake(scene))
    return cache["lut"]


def apply(lut: np.ndarray, rgba: np.ndarray, opacity: float = 1.0) -> np.ndarray:
    """Premultiplied scene-linear RGBA -> premultiplied display RGBA through the table, with the
    shader's trilinear interpolation (the numpy twin of the viewport's fragment shader)."""
    a = rgba[..., 3:4]
    straight = np.where(a > 1e-6, rgba[..., :3] / np.maximum(a, 1e-6), 0.0)
    n = lut.shape[0]
    f = encode(straight) * (n - 1)
    i0 = np.clip(np.floor(f).astype(int), 0, n - 2)
    t = f - i0
    out = np.zeros(straight.shape, np.float64)
    for corner in range(8):
        dr, dg, db = corner & 1, (corner >> 1) & 1, (corner >> 2) & 1
        w = ((t[..., 0] if dr else 1 - t[..., 0]) * (t[..., 1] if dg else 1 - t[..., 1])
             * (t[..., 2] if db else 1 - t[..., 2]))
        out += w[..., None] * lut[i0[..., 2] + db, i0[..., 1] + dg, i0[..., 0] + dr]
    return (np.concatenate([out * a, a], axis=-1) * opacity).astype(np.float32)


GLSL = """
vec3 display_transform(vec3 s)
{
  vec3 e = clamp(log2(1.0 + max(s, vec3(0.0)) * shape_scale) / shape_bits, 0.0, 1.0);
  return texture(lut, e * lut_scale + lut_offset).rgb;
}
"""


def shader_constants() -> dict:
    n = float(LUT_SIZE)
    return {"shape_scale": SHAPE_SCALE, "shape_bits": SHAPE_BITS, "lut_scale": (n - 1.0) / n, "lut_offset": 0.5 / n}


def upload(lut: np.ndarray):
    """The table as a 3D float texture (x: red, y: green, z: blue)."""
    import gpu

    n = lut.shape[0]
    data = np.concatenate([lut, np.ones(lut.shape[:3] + (1,), np.float32)], axis=-1).astype(np.float32).ravel()
    return gpu.types.GPUTexture((n, n, n), format="RGBA32F", data=gpu.types.Buffer("FLOAT", data.size, data))

