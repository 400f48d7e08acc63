"""Building the kernels the package ships (prebuilt.py seeds them): the CPU objects compiled in a
fresh process exactly as a Renderer loads them, the CUDA PTX and CUBINs through NVRTC (no GPU
needed), written with their index to `<out>/<warp version>/`.
`python -m skeleton_blobs kernels --build [DIR]` (tools/build_extension.py) runs it."""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from .prebuilt import CUBIN_ARCHS, INDEX, PACKAGE_MARK, PTX_ARCH, SOURCE_SUFFIXES, package_name, sha256_file


def _env(cache: Path) -> dict:
    """A compiling process's environment: its own kernel cache, no shipped kernels."""
    env = dict(os.environ, SKELETON_BLOBS_KERNEL_CACHE=str(cache), SKELETON_BLOBS_PREBUILT="none")
    env.pop("WARP_CACHE_PATH", None)
    return env


def _cpu_job(cache: Path) -> tuple:
    """(what, argv, env) compiling the CPU modules into the kernel cache `cache`, exactly as a
    Renderer on the CPU loads them, those it loads when first needed included (a fresh process:
    this one may have them loaded already, and Warp's CPU launches take their own block size, so
    the loader's choices are the ones to ship)."""
    pkg = package_name()
    code = (f"import sys; sys.path[:0] = {sys.path!r}; "
            f"from {pkg}.backend.renderer import Renderer, kernel_modules; from {pkg}.backend import mesh; "
            "r = Renderer('cpu'); "
            "[r.wp.load_module(m, device='cpu') for m in kernel_modules(r.wp, 'cpu') + mesh.warp_modules()]")
    return "the CPU kernels", [sys.executable, "-c", code], _env(cache)


def cuda_modules(wp) -> list:
    """The CUDA modules the package ships, in a fixed order: the ones a Renderer loads when first
    needed first (the lit and full frame kernels: the longest compiles), so that a build's
    processes, started in this order, finish close together."""
    from . import mesh
    from .renderer import kernel_modules

    return list(reversed(kernel_modules(wp, "cuda") + mesh.warp_modules()))


def compile_cuda_module(compiled: str, arch: int, ptx: bool, index: int) -> None:
    """Compile CUDA module `index` (cuda_modules) for one target (PTX or a CUBIN of sm_arch) into
    compiled/<module>/, through NVRTC (no GPU needed): a _cuda_job's process runs this."""
    from .device import warp

    wp = warp()
    module = cuda_modules(wp)[index]
    wp.compile_aot_module(module, arch=arch, module_dir=Path(compiled) / module.get_module_identifier(), use_ptx=ptx)


def _cuda_job(cache: Path, compiled: Path, arch: int, ptx: bool, index: int, name: str) -> tuple:
    """(what, argv, env) compiling CUDA module `index` (cuda_modules) for one target: one process a
    module and target, so that the cores share a target's long compiles."""
    pkg = package_name()
    code = (f"import sys; sys.path[:0] = {sys.path!r}; "
            f"from {pkg}.backend.prebuilt_build import compile_cuda_module; "
            f"compile_cuda_module({str(compiled)!r}, {int(arch)}, {bool(ptx)}, {int(index)})")
    return f"{'PTX' if ptx else 'CUBIN'} (sm_{arch}) of {name}", [sys.executable, "-c", code], _env(cache)


def run_jobs(jobs: list, workers: int, log=print) -> None:
    """Run the (what, argv, env) jobs as processes, up to `workers` at once (Warp's builds are
    safe between processes); a failed one stops the others and raises, naming it."""
    import subprocess
    import time

    pending, running = list(jobs), []
    try:
        while pending or running:
            while pending and len(running) < max(1, workers):
                what, argv, env = pending.pop(0)
                log(f"compiling {what}")
                err = tempfile.TemporaryFile("w+")  # (a file: a pipe left unread could fill and stall it)
                running.append((what, subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=err), err))
            for item in list(running):
                what, proc, err = item
                if proc.poll() is None:
                    continue
                running.remove(item)
                err.seek(0)
                message = err.read().strip()
                err.close()
                if proc.returncode != 0:
                    raise RuntimeError(f"compiling {what} failed:\n{message}")
            if running:
                time.sleep(0.2)
    finally:
        for _, proc, err in running:
            proc.kill()
            proc.wait()
            err.close()


def build(out: str | os.PathLike, cpu: bool = True, ptx_arch: int | None = PTX_ARCH,
          cubin_archs=CUBIN_ARCHS, log=print, workers: int | None = None) -> Path:
    """Compile the Renderer's modules and write them, with their index, to
    out/<warp version>/ (replacing what was there). CPU objects are for this platform; CUDA
    targets compile through NVRTC and need no GPU, each module of each target in a process of its
    own, `workers` at once (default: one per CPU core). Returns that folder."""
    from .device import warp

    wp = warp()
    pkg = package_name()
    version_dir = Path(out) / wp.__version__
    work = Path(tempfile.mkdtemp(prefix="skeleton_blobs_kernels_"))
    try:
        compiled = work / "cache" / wp.__version__  # Warp versions the folder it is given
        targets = ([(ptx_arch, True)] if ptx_arch else []) + [(arch, False) for arch in cubin_archs or ()]
        names = [m.name.rsplit(".", 1)[-1] for m in cuda_modules(wp)] if targets else []
        jobs = [_cuda_job(work / f"cuda_{arch}_{ptx}_{i}", compiled, arch, ptx, i, name)
                for i, name in enumerate(names) for arch, ptx in targets]
        workers = workers or os.cpu_count() or 1
        if cpu:  # (after the longest CUDA compiles have started)
            jobs.insert(min(len(jobs), max(1, workers)), _cpu_job(work / "cache"))
        run_jobs(jobs, workers, log)
        staged = work / "out"
        staged.mkdir()
        files = {}
        for mdir in sorted(p for p in compiled.iterdir() if p.is_dir()) if compiled.is_dir() else ():
            name = mdir.name.replace(pkg, PACKAGE_MARK)
            for f in sorted(mdir.iterdir()):
                if f.suffix in SOURCE_SUFFIXES or not f.is_file():
                    continue
                rel = f"{name}/{f.name.replace(pkg, PACKAGE_MARK)}"
                (staged / name).mkdir(exist_ok=True)
                shutil.copy2(f, staged / rel)
                files[rel] = sha256_file(f)
        with open(staged / INDEX, "w", encoding="utf-8") as f:
            json.dump({"warp": wp.__version__, "files": files}, f, indent=1, sort_keys=True)
            f.write("\n")
        if version_dir.exists():
            shutil.rmtree(version_dir)
        version_dir.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(staged), str(version_dir))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return version_dir
