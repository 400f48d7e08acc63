"""The kernel cache: the folder Warp compiles into and loads compiled modules from.

Warp loads whatever object code it finds there, so the folder must be the user's own: a folder
(or its Warp version subfolder) owned by another user, or writable by the group or by others, is
refused with a warning, and a private folder is used instead. The fallback when the configured
folder cannot be used is `<tempdir>/skeleton_blobs-warp-<uid>`, created 0700 in one step; when
someone else holds that name, a new private folder of a unique name (`tempfile.mkdtemp`).

A damaged entry (a truncated, empty or swapped object, an unreadable .meta) is dropped and its
module compiled again (`load_module`), so one bad file does not fail every later render.
"""

from __future__ import annotations

import os
import shutil
import stat
import sys
import tempfile

from .checks import SceneError

POSIX = os.name == "posix"


def _stderr(msg: str):
    print(msg, file=sys.stderr)


def default_folder() -> str:
    """SKELETON_BLOBS_KERNEL_CACHE, else WARP_CACHE_PATH, else $XDG_CACHE_HOME/skeleton_blobs/warp."""
    path = os.environ.get("SKELETON_BLOBS_KERNEL_CACHE") or os.environ.get("WARP_CACHE_PATH")
    if not path:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        path = os.path.join(base, "skeleton_blobs", "warp")
    return path


def unsafe(path: str, follow_links: bool = True) -> str | None:
    """Why Warp must not load code from the folder `path` (None: it may): not a folder, not the
    user's own, or writable by the group or others. `follow_links=False` refuses a symbolic link
    too (a name in a shared folder such as /tmp)."""
    try:
        st = os.stat(path) if follow_links else os.lstat(path)
    except OSError as exc:
        return exc.strerror or str(exc)
    if not stat.S_ISDIR(st.st_mode):
        return "not a folder (a link?)" if not follow_links else "not a folder"
    if not POSIX:
        return None  # Windows: the user's profile folders carry their own ACLs
    if st.st_uid != os.geteuid():
        return f"owned by another user (uid {st.st_uid})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"writable by {'others' if st.st_mode & stat.S_IWOTH else 'its group'} (mode {st.st_mode & 0o777:o})"
    return None


def _usable(path: str, version: str | None) -> str | None:
    """None if `path` (made 0700 if missing) and its Warp version subfolder, where present, are
    the user's own, private to writing and writable by the user; else why not."""
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
    except OSError as exc:
        return exc.strerror or str(exc)
    for folder in (path, os.path.join(path, version)) if version else (path,):
        if folder != path and not os.path.lexists(folder):
            continue
        why = unsafe(folder)
        if why is not None:
            return f"{folder} is {why}" if folder != path else why
    if not os.access(path, os.W_OK | os.X_OK):
        return "no permission to write there"
    return None


def private_fallback() -> str:
    """`<tempdir>/skeleton_blobs-warp-<uid>`, made 0700 in one step; a new private folder of a
    unique name when that one is not the user's own and private (someone else made it)."""
    uid = os.geteuid() if POSIX else 0
    path = os.path.join(tempfile.gettempdir(), f"skeleton_blobs-warp-{uid}")
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    except OSError:
        return tempfile.mkdtemp(prefix=f"skeleton_blobs-warp-{uid}-")
    if unsafe(path, follow_links=False) is None:
        return path
    return tempfile.mkdtemp(prefix=f"skeleton_blobs-warp-{uid}-")


def choose(notice=None, version: str | None = None, folder: str | None = None) -> str:
    """The kernel cache folder to give Warp: `folder`, else default_folder(), when it is usable,
    else a private fallback, and notice() says why in one line. `version` is Warp's (its
    subfolder is checked too). Raises SceneError when no folder can be written at all."""
    notice = notice or _stderr
    path = folder or default_folder()
    why = _usable(path, version)
    if why is None:
        return path
    try:
        fallback = private_fallback()
    except OSError as exc:
        raise SceneError(f"kernel cache: {path} cannot be written safely ({why}), and no private temporary folder "
                         f"could be made ({exc.strerror or exc}); set SKELETON_BLOBS_KERNEL_CACHE to a "
                         "folder of your own") from None
    notice(f"skeleton_blobs: the kernel cache {path} cannot be written safely ({why}); "
           f"using {fallback} (set SKELETON_BLOBS_KERNEL_CACHE to a folder of your own)")
    return fallback


# --- loading --------------------------------------------------------------------------------------
def _load_checked(wp, module, device: str):
    """Load `module` on `device` as a launch would (wp.load_module) and look up every kernel's
    entry point: a swapped object loads but lacks them, which would fail only at a launch."""
    wp.load_module(module, device=device)
    dev = wp.get_device(device)
    execs = [e for e in module.execs.values() if e.device == dev]
    if not execs:
        raise RuntimeError(f"module {module.name} did not load")
    for exec_ in execs:
        for kernel in list(module.kernels.values()):
            if getattr(kernel, "is_generic", False):
                continue  # a template: its overloads are checked where they are used
            if not exec_.get_kernel_hooks(kernel).forward:
                raise RuntimeError(f"kernel {kernel.key} is missing from the compiled module")


def entry_folders(wp, module) -> list:
    """The cache folders that hold `module`'s compiled forms (one per block size loaded)."""
    names = {module.get_module_identifier(block_dim) for block_dim in (None, 1, 256)}
    return sorted(p for p in (os.path.join(wp.config.kernel_cache_dir, n) for n in names) if os.path.isdir(p))


def load_module(wp, module, device: str, notice=None):
    """Load `module` on `device`; where its cache entry is damaged, drop the entry, say so once,
    and compile the module again."""
    try:
        _load_checked(wp, module, device)
        return
    except Exception as exc:  # Warp raises plain Exceptions (and JSON errors) for a bad entry
        entries = entry_folders(wp, module)
        if not entries:
            raise
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    (notice or _stderr)(f"skeleton_blobs: the compiled kernels in {', '.join(entries)} could not be loaded "
                        f"({reason}); compiling them again")
    for entry in entries:
        shutil.rmtree(entry, ignore_errors=True)
    module.unload()
    _load_checked(wp, module, device)
