"""Warp start-up and the choice of device (no CUDA: the CPU, with one line saying so)."""

from __future__ import annotations

import os
import sys
import threading

from . import kernel_cache
from .checks import SceneError

init_lock = threading.Lock()
_wp = None
seed_report = None  # what prebuilt.seed did at start-up (the doctor reports it)


def _stderr(msg: str):
    print(msg, file=sys.stderr)


def warp(notice=None, cache: str | None = None):
    """Import and initialise Warp once (quietly), its kernel cache in kernel_cache.choose(cache)
    (`cache`: the folder asked for; the first call of the process decides), and
    seed the cache with the kernels the package ships (prebuilt.py)."""
    global _wp, seed_report
    with init_lock:
        if _wp is None:
            import warp as wp

            from . import prebuilt

            # read by wp.init() (versioned below it); ignored if Warp is already initialised
            os.environ["WARP_CACHE_PATH"] = kernel_cache.choose(notice, wp.config.version, cache)
            wp.config.log_level = getattr(wp, "LOG_WARNING", 30)
            _init_filtered(wp)
            seed_report = prebuilt.seed(wp.config.kernel_cache_dir, wp.__version__, notice or _stderr)
            _wp = wp
    return _wp


def _init_filtered(wp):
    """wp.init(), dropping the native library's 'no CUDA driver' line (we say it ourselves).

    Anything else the native library prints on stderr is passed through.
    """
    import tempfile

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        wp.init()
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        tmp.seek(0)
        for line in tmp.read().decode("utf-8", "replace").splitlines():
            if "Could not find or load the NVIDIA CUDA driver" not in line and line.strip():
                print(line, file=sys.stderr)


def cuda_available() -> bool:
    wp = warp()
    return wp.is_cuda_available()


def resolve_device(device: str = "auto", notice=None) -> str:
    """'auto' | 'cpu' | 'cuda' | 'cuda:N' -> a Warp device name, falling back to the CPU.

    `notice(msg)` receives the one-line fallback message (stderr by default).
    """
    notice = notice or _stderr
    wp = warp(notice)
    device = (device or "auto").strip().lower()
    if device == "cpu":
        return "cpu"
    if device == "auto":
        if wp.is_cuda_available():
            return "cuda:0"
        notice("skeleton_blobs: no CUDA device found, rendering on the CPU")
        return "cpu"
    if device == "cuda" or device.startswith("cuda:"):
        if not wp.is_cuda_available():
            notice(f"skeleton_blobs: device {device!r} requested but CUDA is not available; rendering on the CPU")
            return "cpu"
        ordinal = 0 if device == "cuda" else device.split(":", 1)[1]
        try:
            ordinal = int(ordinal)
        except ValueError:
            raise SceneError(f"device: expected auto, cpu, cuda or cuda:N, got {device!r}") from None
        count = wp.get_cuda_device_count()
        if not 0 <= ordinal < count:
            raise SceneError(f"device: {device!r} does not exist ({count} CUDA device(s) present)")
        return f"cuda:{ordinal}"
    raise SceneError(f"device: expected auto, cpu, cuda or cuda:N, got {device!r}")
