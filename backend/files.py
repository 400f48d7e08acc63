"""Writing files so that a failed or interrupted run never replaces an existing output.

Every output is written to a temporary file beside it, `.NAME.PID.XXXX.partial.EXT`, and renamed
over the output only once every output of the run is written (`write_all`). A temporary that a
killed run left behind (its process gone) is removed by the next run that writes there. Written
files get the mode the umask gives a new file, like any tool's output.
"""

from __future__ import annotations

import errno
import os
import re
import tempfile

PARTIAL = ".partial"


class OutputError(OSError):
    """An output cannot be written: the message names the file and the reason."""

    def __str__(self) -> str:
        return f"{self.filename}: {self.strerror}"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_output(path: str, what: str = "output") -> str:
    """The absolute path of an output that can be written, or OutputError saying why not: it is
    a directory or not a regular file, its folder is a file, or no folder on the way can be
    written. Nothing is created."""
    full = os.path.abspath(path)
    if os.path.isdir(full):
        raise OutputError(errno.EISDIR, f"the {what} is a directory", path)
    if os.path.exists(full) and not os.path.isfile(full):  # a FIFO, a device such as /dev/null
        raise OutputError(errno.EINVAL, f"the {what} exists and is not a regular file", path)
    folder = os.path.dirname(full)
    probe = folder
    while not os.path.exists(probe):
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    if not os.path.isdir(probe):
        raise OutputError(errno.ENOTDIR, f"cannot write the {what}: {probe} is not a folder", path)
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(errno.EACCES, f"cannot write the {what}: no permission to write in {probe}", path)
    return full


def pid_alive(pid: int) -> bool:
    """Whether the process pid still runs (a temporary of a run that is gone can be removed)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's, and alive
        return True
    return True


def remove_stale_partials(folder: str) -> list[str]:
    """Remove the temporaries of runs that are gone (killed mid-write). Returns their names."""
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        m = re.fullmatch(r"\..+\.(\d+)\.[^.]+" + re.escape(PARTIAL) + r"(\.[^.]*)?", name)
        if m and not pid_alive(int(m.group(1))):
            try:
                os.unlink(os.path.join(folder, name))
                removed.append(name)
            except OSError:
                pass
    return removed


def _temporary(path: str) -> str:
    folder = os.path.dirname(path)
    base, ext = os.path.splitext(os.path.basename(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.{os.getpid()}.", suffix=f"{PARTIAL}{ext}", dir=folder)
    os.close(fd)
    return tmp


def _as_output_error(exc: BaseException, path: str) -> OutputError:
    if isinstance(exc, OutputError):
        return exc
    if isinstance(exc, OSError):
        return OutputError(exc.errno, exc.strerror or str(exc), path)
    return OutputError(None, f"cannot write it ({exc})", path)


def write_all(outputs) -> None:
    """outputs: (path, write) pairs; write(tmp_path) writes one file. Every path is checked, then
    every file written to its temporary, then all are renamed into place. If anything fails
    (a full disk, an interrupt), no output is touched and no temporary is left."""
    outputs = [(check_output(path), write, path) for path, write in outputs]
    if len({full for full, _, _ in outputs}) < len(outputs):
        raise OutputError(errno.EINVAL, "the same file is given for two outputs", outputs[-1][2])
    temps = []
    try:
        for full, write, given in outputs:
            folder = os.path.dirname(full)
            try:
                os.makedirs(folder, exist_ok=True)
                remove_stale_partials(folder)
                tmp = _temporary(full)
            except OSError as exc:
                raise _as_output_error(exc, given) from None
            temps.append(tmp)
            try:
                write(tmp)
                os.chmod(tmp, 0o666 & ~_umask())
            except (OSError, RuntimeError) as exc:  # OpenEXR reports a failed write as RuntimeError
                raise _as_output_error(exc, given) from None
        for tmp, (full, _, given) in zip(temps, outputs):
            try:
                os.replace(tmp, full)
            except OSError as exc:
                raise _as_output_error(exc, given) from None
    except BaseException:
        for tmp in temps:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        raise


def atomic_write(path: str, write) -> None:
    """write(tmp_path), then the result moved over `path` only if it succeeded (write_all of one)."""
    write_all([(path, write)])
