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


def extension_package() -> str:
    """The extension's top-level package (bl_ext.<repo>.skeleton_blobs, or skeleton_blobs)."""
    return __package__.rsplit(".", 1)[0]


def kernel_cache_dir() -> str:
    try:
        return bpy.utils.extension_path_user(extension_package(), path="warp_cache", create=True)
    except (ValueError, RuntimeError, TypeError):  # not installed as an extension (headless, tests)
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        path = os.path.join(base, "skeleton_blobs", "warp")
        os.makedirs(path, exist_ok=True)
        return path


def get_renderer(device: str = "AUTO", purpose: str = "main"):
    """One backend Renderer per device and purpose, created on first use.

    The overlay's worker thread uses its own ("overlay"), so that it never shares output
    buffers with renders on the main thread (the Image, F12, the turntable).
    """
    from ..backend.renderer import Renderer

    key = (device.lower(), purpose)
    with _lock:
        r = _renderers.get(key)
        if r is None:
            os.environ.setdefault("SKELETON_BLOBS_KERNEL_CACHE", kernel_cache_dir())
            r = Renderer(key[0], notice=_notices.append)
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
