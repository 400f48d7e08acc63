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


def _compile_cpu(cache: Path):
    """Compile the CPU modules into the kernel cache `cache`, exactly as a Renderer on the CPU
    loads them, those it loads when first needed included (a fresh process: this one may have them
    loaded already, and Warp's CPU launches take their own block size, so the loader's choices are
    the ones to ship)."""
    import subprocess

    pkg = package_name()
    code = (f"import sys; sys.path[:0] = {sys.path!r}; "
            f"from {pkg}.backend.renderer import Renderer, kernel_modules; from {pkg}.backend import mesh; "
            "r = Renderer('cpu'); r.lit_kernel(); "
            "[r.wp.load_module(m, device='cpu') for m in kernel_modules(r.wp, 'cpu') + mesh.warp_modules()]")
    env = dict(os.environ, SKELETON_BLOBS_KERNEL_CACHE=str(cache), SKELETON_BLOBS_PREBUILT="none")
    env.pop("WARP_CACHE_PATH", None)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"compiling the CPU kernels failed:\n{done.stderr.strip()}")


def build(out: str | os.PathLike, cpu: bool = True, ptx_arch: int | None = PTX_ARCH,
          cubin_archs=CUBIN_ARCHS, log=print) -> Path:
    """Compile the Renderer's modules and write them, with their index, to
    out/<warp version>/ (replacing what was there). CPU objects are for this platform; CUDA
    targets compile through NVRTC and need no GPU. Returns that folder."""
    from . import mesh
    from .device import warp
    from .renderer import kernel_modules

    wp = warp()
    pkg = package_name()
    version_dir = Path(out) / wp.__version__
    work = Path(tempfile.mkdtemp(prefix="skeleton_blobs_kernels_"))
    try:
        compiled = work / "cache" / wp.__version__  # Warp versions the folder it is given
        if cpu:
            log("compiling the CPU kernels")
            _compile_cpu(work / "cache")
        if ptx_arch or cubin_archs:
            for module in kernel_modules(wp, "cuda") + mesh.warp_modules():
                mdir = compiled / module.get_module_identifier()
                if ptx_arch:
                    log(f"compiling {module.name} to PTX (sm_{ptx_arch})")
                    wp.compile_aot_module(module, arch=ptx_arch, module_dir=mdir, use_ptx=True)
                for arch in cubin_archs or ():
                    log(f"compiling {module.name} to CUBIN (sm_{arch})")
                    wp.compile_aot_module(module, arch=arch, module_dir=mdir, use_ptx=False)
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
