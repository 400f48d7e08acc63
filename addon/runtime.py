"""Shared backend renderers for the add-on, and where Warp keeps its kernel cache.

The kernel cache goes to the extension's user folder (bpy.utils.extension_path_user), never
into the installed package.
"""

import os
import threading

import bpy

_lock = threading.Lock()
_renderers = {}
_notices = []
_interrupt = {"set": False}


def set_interrupted():
    """Ctrl-C reached a render: the rest of the animation is not rendered (headless.render_blend
    turns it into exit code 130)."""
    _interrupt["set"] = True


def interrupted() -> bool:
    return _interrupt["set"]


def clear_interrupted():
    _interrupt["set"] = False


def extension_package() -> str:
    """The extension's top-level package (bl_ext.<repo>.skeleton_blobs, or skeleton_blobs)."""
    return __package__.rsplit(".", 1)[0]


def kernel_cache_dir():
    """The extension's user folder for the kernel cache, or None outside an installed extension
    (headless, tests), where backend.device.kernel_cache_dir decides."""
    try:
        return bpy.utils.extension_path_user(extension_package(), path="warp_cache", create=True)
    except (ValueError, RuntimeError, TypeError, OSError):  # not an extension, or its folder cannot be made
        return None


def preferences():
    """The add-on's preferences, or None where Blender has not enabled it through them (a script
    that called register() itself)."""
    addon = bpy.context.preferences.addons.get(extension_package())
    return addon.preferences if addon is not None else None


def cache_folder(prefs):
    """The kernel cache folder the renderers use: the preference, else the extension's user folder;
    SKELETON_BLOBS_KERNEL_CACHE wins over both (None: backend.device decides)."""
    folder = (bpy.path.abspath(prefs.kernel_cache) if prefs is not None and prefs.kernel_cache
              else kernel_cache_dir())
    return os.environ.get("SKELETON_BLOBS_KERNEL_CACHE") or folder


def warm_up():
    """Import Warp and define the render kernels on a background thread (register() calls it),
    so that the first F12 need not: the import lock makes a render that comes sooner wait for it,
    and nothing here touches bpy. The kernel cache folder is chosen here, on the main thread, as
    get_renderer would."""
    folder = cache_folder(preferences())

    def work():
        try:
            from ..backend import kernels  # noqa: F401  (the kernels' definitions)
            from ..backend.device import warp

            warp(None, folder)
        except Exception:  # a broken install shows at the first render, with its message
            pass

    threading.Thread(target=work, name="skeleton_blobs warm-up", daemon=True).start()


def get_renderer(device: str = "AUTO", purpose: str = "main"):
    """One backend Renderer per device and purpose, created on first use.

    The overlay's worker thread uses its own ("overlay"), so that it never shares output
    buffers with renders on the main thread (the Image, F12, the turntable).
    """
    from ..backend.renderer import Renderer

    prefs = preferences()
    if device == "AUTO" and prefs is not None:
        device = prefs.device
    key = (device.lower(), purpose)
    with _lock:
        r = _renderers.get(key)
        if r is None:
            r = Renderer(key[0], notice=_notices.append, cache_dir=cache_folder(prefs))
            _renderers[key] = r
        return r


def take_notices():
    """Messages (e.g. the CPU fallback) not yet shown to the user."""
    out = list(_notices)
    _notices.clear()
    return out


def clear():
    with _lock:
        _renderers.clear()
