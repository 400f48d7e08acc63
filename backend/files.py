"""Writing files so that a failed or interrupted run never replaces an existing output.

Every output is written to a temporary file beside it and renamed over the output only once every
output of the run is written (`write_all`). Temporaries, and the staging folders of headless and
farm renders, carry a mark only this tool makes: `~sb+HOST+NS+PID+` (the host name, the PID
namespace and the process), as in `.NAME.~sb+HOST+NS+PID+XXXX.partial.EXT`. A later run removes
only names of that form: of this host and namespace when their process is gone, of another host
or namespace (a farm node writing into the same folder) only once untouched for a day. Written
files get the mode the umask gives a new file, like any tool's output.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import socket
import tempfile
import time

PARTIAL = ".partial"
RUN_MARK = "~sb"  # what only this tool puts in a temporary's name
STALE_ELSEWHERE_S = 24 * 3600  # a temporary of another host or namespace, untouched this long, is dead
_RUN_TAG = re.compile(re.escape(RUN_MARK) + r"\+(?P<host>[A-Za-z0-9-]+)\+(?P<ns>\d+)\+(?P<pid>\d+)\+")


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
    """Whether the process pid of this host and namespace still runs."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's, and alive
        return True
    return True


def _pid_namespace() -> int:
    """The PID namespace's inode on Linux (two containers may share a host name), else 0."""
    try:
        return os.stat("/proc/self/ns/pid").st_ino
    except OSError:
        return 0


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9-]+", "-", socket.gethostname())[:60].strip("-") or "host"


def run_tag() -> str:
    """This process's mark for the temporaries it makes: `~sb+HOST+NS+PID+`."""
    return f"{RUN_MARK}+{_host()}+{_pid_namespace()}+{os.getpid()}+"


def stale(path: str, tag: re.Match) -> bool:
    """Whether the temporary at `path`, whose name carries `tag` (a _RUN_TAG match), belongs to a
    run that is gone: of this host and namespace, its process ended; elsewhere, untouched a day."""
    if tag["host"] == _host() and int(tag["ns"]) == _pid_namespace():
        return not pid_alive(int(tag["pid"]))
    try:
        return time.time() - os.lstat(path).st_mtime > STALE_ELSEWHERE_S
    except OSError:
        return False


def _remove_stale_named(folder: str, head: str, tail: str) -> list[str]:
    """Remove the entries of `folder` whose names are the regex `head`, run_tag()'s form, a
    tempfile's random letters and the regex `tail`, and which belong to runs that are gone
    (`stale`). Files and folders; nothing of another name is ever touched. Returns the names."""
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    pattern = re.compile(head + _RUN_TAG.pattern + r"[A-Za-z0-9_]+" + tail)
    for name in names:
        m = pattern.fullmatch(name)
        path = os.path.join(folder, name)
        if m is None or not stale(path, m):
            continue
        try:
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.unlink(path)
            removed.append(name)
        except OSError:
            pass
    return removed


def remove_stale(folder: str, prefix: str) -> list[str]:
    """Remove the entries of `folder` named `prefix` + run_tag() + XXXX (make_staging's) that
    belong to runs that are gone (`stale`). Returns the names removed."""
    return _remove_stale_named(folder, re.escape(prefix), "")


def _partial_prefix(base: str) -> str:
    return f".{base}."


def remove_stale_partials(folder: str) -> list[str]:
    """Remove the temporaries of runs that are gone (killed mid-write), `_temporary`'s names
    `.NAME.` + run_tag() + XXXX + `.partial` and the output's extension. Returns their names."""
    return _remove_stale_named(folder, r"\..+?\.", re.escape(PARTIAL) + r"(\.[^.]*)?")


def make_staging(folder: str, prefix: str) -> str:
    """A new staging folder in `folder` named `prefix` + run_tag() + XXXX (mkdtemp: private)."""
    return tempfile.mkdtemp(prefix=prefix + run_tag(), dir=folder)


def _temporary(path: str) -> str:
    folder = os.path.dirname(path)
    base, ext = os.path.splitext(os.path.basename(path))
    fd, tmp = tempfile.mkstemp(prefix=_partial_prefix(base) + run_tag(), suffix=f"{PARTIAL}{ext}", dir=folder)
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
