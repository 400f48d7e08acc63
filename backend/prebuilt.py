"""Kernels shipped compiled, so that the first render on a machine does not wait for a compile.

The extension carries Warp's own cache entries for the modules the Renderer loads
(`renderer.kernel_modules`), and Warp's sparse marching cubes that a mesh loads
(`mesh.warp_modules`):
the CPU object of each module (built for the platform's baseline CPU, `kernels.data.CPU_FLAGS`,
so one object fits every CPU of that platform), the CUDA PTX that Warp loads on any GPU whose
driver is at least as new as Warp's CUDA toolkit, and CUBINs for the architectures the wheel
supports, which Warp loads under an older driver. At start-up `seed` copies the entries that
the kernel cache lacks into it; Warp then finds them as if it had compiled them.

Nothing here decides whether a kernel fits: Warp names every cache entry by the module's content
hash (the kernels' code and options), the Warp version, and for the CPU the LLVM version and the
target triple, and it looks only for the name it needs. A shipped entry for another platform, a
changed kernel or another Warp is simply never looked up, and Warp compiles that module as it
always does. Each file is checked against the SHA-256 the build recorded before it enters the
cache, and a cache file already there is never replaced.

Layout: `<package>/kernels_prebuilt/<warp version>/` holds Warp's folders and files, with the
package's import name (which Blender's extension system prefixes, `bl_ext.user_default.`)
written as PACKAGE_MARK, and `index.json` ({"warp": version, "files": {path: sha256}}).
`python -m skeleton_blobs kernels --build [DIR]` (prebuilt_build.py; tools/build_extension.py runs it) writes it.
SKELETON_BLOBS_PREBUILT names another folder of that layout, or "none" to ship nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE_MARK = "@pkg@"
INDEX = "index.json"
# the CUDA targets: PTX for the oldest architecture the toolkit takes (what Warp loads on a
# driver at least as new as its toolkit, on every GPU), and CUBINs for a driver older than that
PTX_ARCH = 75
CUBIN_ARCHS = (75, 80, 86, 89, 90, 100, 120)
SOURCE_SUFFIXES = (".cpp", ".cu")  # Warp writes the generated source beside the binary; loading needs none


def package_name() -> str:
    """The import name of this package: skeleton_blobs, or bl_ext.<repository>.skeleton_blobs."""
    return __name__.rsplit(".backend.", 1)[0]


def default_folder() -> Path:
    return Path(__file__).resolve().parent.parent / "kernels_prebuilt"


def folder() -> Path | None:
    """Where the shipped kernels are looked for (None: nowhere)."""
    env = os.environ.get("SKELETON_BLOBS_PREBUILT")
    if env is not None and env.strip().lower() in ("", "none", "0", "off"):
        return None
    return Path(env) if env else default_folder()


@dataclass
class SeedReport:
    folder: str | None = None  # the shipped kernels for this Warp, if any
    copied: int = 0  # files copied into the cache now
    present: int = 0  # files the cache already had
    rejected: list = field(default_factory=list)  # files whose checksum did not match (not copied)
    error: str | None = None  # why nothing could be seeded (an unreadable index, a cache not writable)

    @property
    def shipped(self) -> int:
        return self.copied + self.present + len(self.rejected)

    def summary(self) -> str:
        if self.error:
            return f"shipped kernels not used: {self.error}"
        if self.folder is None:
            return "no shipped kernels for this Warp"
        text = f"{self.shipped} shipped kernel files ({self.copied} copied into the cache now)"
        if self.rejected:
            text += f"; {len(self.rejected)} failed their checksum and were left out (those modules compile)"
        return text


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_index(version_dir: Path, warp_version: str) -> dict:
    with open(version_dir / INDEX, encoding="utf-8") as f:
        index = json.load(f)
    files = index.get("files") if isinstance(index, dict) else None
    if index.get("warp") != warp_version or not isinstance(files, dict):
        raise ValueError(f"{version_dir / INDEX} is not an index of kernels for Warp {warp_version}")
    for rel, digest in files.items():
        parts = Path(rel).parts
        if (len(parts) != 2 or any(p in ("", ".", "..") for p in parts) or os.path.isabs(rel)
                or not isinstance(digest, str)):
            raise ValueError(f"{version_dir / INDEX}: bad entry {rel!r}")
    return files


def seed(cache_dir: str, warp_version: str, notice=None) -> SeedReport:
    """Copy the shipped kernel files for `warp_version` that `cache_dir` (Warp's versioned kernel
    cache folder) lacks into it. Never raises: a problem leaves the cache as it was (Warp then
    compiles), and notice() gets one line when something was wrong with the shipped files."""
    report = SeedReport()
    root = folder()
    if root is None:
        return report
    version_dir = root / warp_version
    if not (version_dir / INDEX).is_file():
        return report
    report.folder = str(version_dir)
    try:
        files = _read_index(version_dir, warp_version)
    except (OSError, ValueError, AttributeError) as exc:
        report.error = str(exc)
        if notice:
            notice(f"skeleton_blobs: {report.summary()}")
        return report
    pkg = package_name()
    for rel, digest in sorted(files.items()):
        src = version_dir / rel
        dst = Path(cache_dir) / rel.replace(PACKAGE_MARK, pkg)
        if dst.exists():
            report.present += 1
            continue
        tmp = None
        try:
            dst.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".partial", dir=dst.parent)
            with os.fdopen(fd, "wb") as out, open(src, "rb") as f:
                shutil.copyfileobj(f, out)
            if sha256_file(Path(tmp)) != digest:
                report.rejected.append(rel)
                continue
            os.replace(tmp, dst)
            tmp = None
            report.copied += 1
        except OSError as exc:
            report.error = f"{dst}: {exc.strerror or exc}"
            break
        finally:
            if tmp is not None:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
    if notice and (report.error or report.rejected):
        notice(f"skeleton_blobs: {report.summary()}")
    return report


def describe_folder(version_dir: Path, warp_version: str) -> tuple[Path, dict]:
    """(version_dir, files) of an index of shipped kernels; ValueError if it cannot be read."""
    try:
        return version_dir, _read_index(version_dir, warp_version)
    except (OSError, AttributeError) as exc:
        raise ValueError(f"{version_dir / INDEX}: {exc}") from None


def describe(wp) -> tuple[Path | None, dict]:
    """(folder, files) of the kernels shipped for this Warp; (None, {}) when there are none.
    Raises ValueError for an index that cannot be read."""
    root = folder()
    version_dir = root / wp.__version__ if root else None
    if version_dir is None or not (version_dir / INDEX).is_file():
        return None, {}
    return describe_folder(version_dir, wp.__version__)
