"""Registers, local-memory frame and code size of the CUDA kernels, with no GPU.

    python tools/cuda_resources.py [--arch 90] [--caps 255,168,128,96s]

Warp's NVRTC compiles the kernel module to a cubin ahead of time; this reads each kernel's
register count (EIATTR_REGCOUNT) and frame size (EIATTR_FRAME_SIZE: local memory, spills
included) from the cubin's `.nv.info` records and the size of its `.text` section. With
--caps, the render kernel is also built with `cuda_max_registers` caps, to see what a cap
would spill before trying it on a GPU with tools/gpu_tune.py.
"""

import argparse
import struct
import sys
import tempfile
from pathlib import Path

from skeleton_blobs.backend import kernels
from skeleton_blobs.backend.renderer import warp

EIATTR_FRAME_SIZE = 0x12
EIATTR_REGCOUNT = 0x2F
EIFMT_SVAL = 4  # a record with a 16-bit size and a payload; the others have a 16-bit value


def cubin_resources(path):
    """{kernel name: (registers, frame bytes, code bytes)} of an ELF cubin."""
    data = Path(path).read_bytes()
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    secs = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    names_at = secs[shstrndx][4]

    def name(sec):
        start = names_at + sec[0]
        return data[start:data.index(b"\0", start)].decode()

    attrs = {}  # (attribute, symbol index) -> value, from the global .nv.info
    for sec in secs:
        if name(sec) == ".nv.info":
            p, end = sec[4], sec[4] + sec[5]
            while p < end:
                fmt, attr = data[p], data[p + 1]
                if fmt == EIFMT_SVAL:
                    size = struct.unpack_from("<H", data, p + 2)[0]
                    if attr in (EIATTR_REGCOUNT, EIATTR_FRAME_SIZE) and size >= 8:
                        sym, value = struct.unpack_from("<II", data, p + 4)
                        attrs[attr, sym] = value
                    p += 4 + size
                else:
                    p += 4
    out = {}
    for sec in secs:
        n = name(sec)
        if n.startswith(".text."):  # sh_info of a kernel's text section is its symbol's index
            sym = sec[7] & 0xFFFFFF
            out[n[len(".text."):]] = (attrs.get((EIATTR_REGCOUNT, sym)), attrs.get((EIATTR_FRAME_SIZE, sym)), sec[5])
    return out


def report(module, arch):
    wp = warp()
    rows = {}
    for path in wp.compile_aot_module(module, arch=arch, module_dir=tempfile.mkdtemp(), use_ptx=False):
        rows.update(cubin_resources(path))
    return {k: v for k, v in rows.items() if k.endswith("_cuda_kernel_forward")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arch", type=int, default=90)
    ap.add_argument("--caps", default="none")
    args = ap.parse_args(argv)
    builds = [("the kernels module", kernels), ("render_kernel as decorated (the CPU's)", kernels.render_kernel.module),
              (f"render_kernel as the renderer builds it on CUDA ({kernels.CUDA_RENDER_BUILD})",
               kernels.render_kernel_build(kernels.CUDA_RENDER_BUILD).module)]
    for cap in args.caps.split(","):
        if cap not in ("", "none", "built"):
            builds.append((f"render_kernel capped at {cap}", kernels.render_kernel_build(cap).module))
    for label, module in builds:
        print(f"# sm_{args.arch}, {label}")
        for kname, (regs, frame, code) in sorted(report(module, args.arch).items()):
            print(f"{kname.rsplit('_', 4)[0]:<22} {regs} registers, frame {frame} bytes, code {code} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
