"""Registers, local-memory frame and code size of the CUDA kernels, with no GPU.

    python tools/cuda_resources.py [--arch 90] [--caps 255,168,128,96s]

Warp's NVRTC compiles the kernel module to a cubin ahead of time; this reads each kernel's
register count (EIATTR_REGCOUNT) and frame size (EIATTR_FRAME_SIZE: local memory, spills
included) from the cubin's `.nv.info` records and the size of its `.text` section. With
--caps, the render kernel is also built with `cuda_max_registers` caps, to see what a cap
would spill before trying it on a GPU with tools/gpu_tune.py.

It also counts, in the render kernel's machine code, the places where a warp's lanes wait for
one another: BSSY/BSYNC pairs (a reconvergence region: lanes that split inside it meet again at
its BSYNC), BREAK (a lane leaving such a region early) and VOTE (a warp vote such as
`__any_sync`). They are told apart by the low 12 bits of each 16-byte instruction (sm_70 and
later); the count is printed only where every BSSY's target is a BSYNC, which checks that
reading. A variant that keeps lanes in step should show more regions or votes than the tree.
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
BSSY, BSYNC, BREAK, VOTE = 0x945, 0x941, 0x942, 0x806  # sm_70+ opcodes, low 12 bits


def _elf_sections(data):
    """[(name, offset, size, info)] of an ELF64 file's sections."""
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    secs = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    names_at = secs[shstrndx][4]

    def name(sec):
        start = names_at + sec[0]
        return data[start:data.index(b"\0", start)].decode()

    return [(name(sec), sec[4], sec[5], sec[7]) for sec in secs]


def cubin_kernels(paths):
    """{kernel name: (registers, frame bytes, code bytes, sync counts)} over ELF cubins, each read
    once (sync counts: _sync_counts)."""
    out = {}
    for path in paths:
        data = Path(path).read_bytes()
        secs = _elf_sections(data)
        syncs = _sync_counts(data, secs)
        out.update({k: v + (syncs.get(k),) for k, v in _resources(data, secs).items()})
    return out


def _resources(data, secs):
    """{kernel name: (registers, frame bytes, code bytes)} of a cubin's bytes and sections."""
    attrs = {}  # (attribute, symbol index) -> value, from the global .nv.info
    for n, at, size, _ in secs:
        if n == ".nv.info":
            p, end = at, at + size
            while p < end:
                fmt, attr = data[p], data[p + 1]
                if fmt == EIFMT_SVAL:
                    rec = struct.unpack_from("<H", data, p + 2)[0]
                    if attr in (EIATTR_REGCOUNT, EIATTR_FRAME_SIZE) and rec >= 8:
                        sym, value = struct.unpack_from("<II", data, p + 4)
                        attrs[attr, sym] = value
                    p += 4 + rec
                else:
                    p += 4
    out = {}
    for n, _, size, info in secs:
        if n.startswith(".text."):  # sh_info of a kernel's text section is its symbol's index
            sym = info & 0xFFFFFF
            out[n[len(".text."):]] = (attrs.get((EIATTR_REGCOUNT, sym)), attrs.get((EIATTR_FRAME_SIZE, sym)), size)
    return out


def _sync_counts(data, secs):
    """{kernel name: {"BSSY", "BREAK", "VOTE": count}} of an sm_70+ cubin's bytes and sections, or
    None for a kernel whose BSSY targets are not all BSYNCs (the opcodes were not read right)."""
    out = {}
    for n, at, size, _ in secs:
        if not n.startswith(".text."):
            continue
        code = [int.from_bytes(data[i:i + 16], "little") for i in range(at, at + size - 15, 16)]
        ops = [x & 0xFFF for x in code]
        regions = [k for k, op in enumerate(ops) if op == BSSY]
        ok = ops.count(BSYNC) == len(regions) and all(_bssy_target(code[k], k, ops) for k in regions)
        out[n[len(".text."):]] = {"BSSY": len(regions), "BREAK": ops.count(BREAK), "VOTE": ops.count(VOTE)} if ok else None
    return out


def _bssy_target(x, k, ops):
    """Whether BSSY x, the k-th instruction, names a BSYNC: its target is a signed offset in
    32-bit words from the BSSY, in bits 34-81."""
    words = (x >> 34) & ((1 << 48) - 1)
    words -= (words >> 47) << 48
    t, rest = divmod(k * 16 + words * 4, 16)
    return rest == 0 and 0 <= t < len(ops) and ops[t] == BSYNC


def report(module, arch):
    wp = warp()
    rows = cubin_kernels(wp.compile_aot_module(module, arch=arch, module_dir=tempfile.mkdtemp(), use_ptx=False))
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
        for kname, (regs, frame, code, sync) in sorted(report(module, args.arch).items()):
            waits = ("; " + ", ".join(f"{k} {v}" for k, v in sync.items())) if sync else "; BSSY not read"
            print(f"{kname.rsplit('_', 4)[0]:<22} {regs} registers, frame {frame} bytes, code {code} bytes{waits}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
