"""Tuning runs for the CUDA render kernel: block size and register cap, and the launch overhead.

    python tools/gpu_tune.py [--device cuda] [--blocks 64,128,256] [--caps 255,168,128,96s] [--grid]
                             [--points 1x0,2x1,3x1] [--json F]

For each of the issue's target cases (512x512 with 50 points; 1920x1080 with 60, 1 000 and
10 000 skeletons), the median kernel time over 15 launches by CUDA events (wall clock on the
CPU device), for every block size with the kernel as built, and for every register cap at the
Renderer's block size (with --grid: for every pair of the two), and for every points setting
MxS (--points: M lattice points per evaluation while marching, S = 1 for two bisection steps per
evaluation; Renderer.march_points and bisect_split) with the kernel as built, each with its
picture against the 1x0 setting. "As built" is the build the Renderer launches (on CUDA
kernels.CUDA_RENDER_BUILD). Then the read-back at 1920x1080,
split into its copies: device -> pinned host buffer (colour alone, all four outputs) and pinned
buffer -> a new numpy array. A cap builds the same kernel function with `cuda_max_registers` in a
module of its own. The winner belongs in `kernels.CUDA_RENDER_BUILD` and `Renderer.block_dim`;
each build's picture is compared with the kernel as built (fast math moves a few grazing pixels),
the block size changes none.

Run it on the GPU machine from tools/gpu_visit.sh (skeleton_blobs importable, as set-up or
gpu_visit.sh make it). Needs no bpy.
"""

import argparse
import json
import statistics
import sys
import time

import numpy as np

from skeleton_blobs.backend import kernels
from skeleton_blobs.backend.bench import generate_scene
from skeleton_blobs.backend.camera import camera_matrices
from skeleton_blobs.backend.renderer import Renderer

CASES = [("512x512 50p", 50, 0, 512, 512), ("1080p 60", 50, 10, 1920, 1080),
         ("1080p 1000", 800, 200, 1920, 1080), ("1080p 10000", 8000, 2000, 1920, 1080)]


def kernel_ms(r, sd, cd, repeats=15):
    """Median kernel time (CUDA events; wall clock on the CPU) and median wall time, in ms."""
    wp = r.wp
    cuda = r.device != "cpu"
    r.launch(sd, cd, 1)
    wp.synchronize_device(r.device)
    gpu, wall = [], []
    for _ in range(repeats):
        ev = (wp.Event(enable_timing=True), wp.Event(enable_timing=True)) if cuda else None
        t0 = time.perf_counter()
        if cuda:
            wp.record_event(ev[0])
        r.launch(sd, cd, 1)
        if cuda:
            wp.record_event(ev[1])
        wp.synchronize_device(r.device)
        wall.append((time.perf_counter() - t0) * 1e3)
        if cuda:
            gpu.append(wp.get_event_elapsed_time(*ev))
    return statistics.median(gpu or wall), statistics.median(wall)


def launch_overhead_us(r, sd, scene, repeats=200):
    """Python's side of one render launch, and launch to synchronise, over a 1x1 image (us)."""
    wp = r.wp
    cd = r.camera_data(camera_matrices(scene.camera, 1, 1), 1, 1)
    r.launch(sd, cd, 1)
    wp.synchronize_device(r.device)
    py, total = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r.launch(sd, cd, 1)
        t1 = time.perf_counter()
        wp.synchronize_device(r.device)
        py.append((t1 - t0) * 1e6)
        total.append((time.perf_counter() - t0) * 1e6)
    return statistics.median(py), statistics.median(total)


def readback_ms(r, sd, scene, w=1920, h=1080, repeats=15):
    """Median ms of each copy of the read-back, after a finished launch at w x h."""
    wp = r.wp
    cd = r.camera_data(camera_matrices(scene.camera, w, h), w, h)
    out = r.launch(sd, cd, 1)
    wp.synchronize_device(r.device)
    host = r._host.arrays  # the renderer's pinned buffers

    def timed(fn):
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t0) * 1e3)
        return statistics.median(ts)

    def to_pinned(count):
        for src, dst in list(zip(out, host))[:count]:
            wp.copy(dst, src)
        wp.synchronize_device(r.device)

    return {"colour to pinned": timed(lambda: to_pinned(1)), "all four to pinned": timed(lambda: to_pinned(4)),
            "pinned colour to new numpy": timed(lambda: host[0].numpy().copy()),
            "pinned colour to reused numpy": _reused_copy_ms(host[0].numpy(), timed)}


def _reused_copy_ms(src, timed):
    dst = np.empty_like(src)
    np.copyto(dst, src)
    return timed(lambda: np.copyto(dst, src))


def _differing(pic, ref) -> int:
    """Pixels whose object differs between two pictures, plus those whose depth does."""
    return int((pic.object_id != ref.object_id).sum() + (pic.depth != ref.depth).sum())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--blocks", default="64,128,256")
    ap.add_argument("--caps", default="255,168,128",
                    help="register caps to build besides the kernel as built (255: none; with s: spill to shared "
                         "memory; with f: fast math)")
    ap.add_argument("--grid", action="store_true", help="every block size with every cap")
    ap.add_argument("--points", default="",
                    help="points settings MxS to time: M lattice points per evaluation while marching (1-3), "
                         "S=1 for two bisection steps per evaluation")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    r = Renderer(args.device)
    wp = r.wp
    blocks = [int(b) for b in args.blocks.split(",")]
    builds = {"built": r.render_kernel}
    for cap in args.caps.split(","):
        if cap not in ("", "none", "built"):
            k = kernels.render_kernel_build(cap)
            wp.load_module(k.module, device=r.device)
            builds[cap] = k
    default_block = r.block_dim
    rows = []
    print(f"# gpu_tune on {wp.get_device(r.device).name}, Warp {wp.__version__}; ms per frame, kernel alone; "
          f"'block B': as built ({kernels.CUDA_RENDER_BUILD if r.device != 'cpu' else 'CPU'}), 'cap C': built with cap C (255: none, "
          f"s: spills to shared memory, f: fast math)", flush=True)
    for name, p, lines, w, h in CASES:
        scene = generate_scene(p, lines, w, h, seed=p * 131 + lines)
        sd = r.upload(r.prepare(scene))
        cd = r.camera_data(camera_matrices(scene.camera, w, h), w, h)
        row = {"case": name}
        r.render_kernel = builds["built"]
        for b in blocks:
            r.block_dim = b
            row[f"block {b}"] = kernel_ms(r, sd, cd)[0]
            if args.grid:
                for cap, k in builds.items():
                    if cap != "built":
                        r.render_kernel = k
                        row[f"block {b} cap {cap}"] = kernel_ms(r, sd, cd)[0]
                r.render_kernel = builds["built"]
        r.block_dim = default_block
        for cap, k in builds.items():
            if cap != "built" and not args.grid:
                r.render_kernel = k
                row[f"cap {cap}"] = kernel_ms(r, sd, cd)[0]
        r.render_kernel = builds["built"]
        # each build's picture against the kernel as built: pixels whose object differs, depth
        ref = r.read_back(r.launch(sd, cd, 1), w, h)
        for cap, k in builds.items():
            if cap != "built":
                r.render_kernel = k
                pic = r.read_back(r.launch(sd, cd, 1), w, h)
                both = (pic.object_id > 0) & (ref.object_id > 0)
                rel = np.abs(pic.depth[both] - ref.depth[both]) / ref.depth[both]
                row[f"{cap} owner differs"] = float((pic.object_id != ref.object_id).mean())
                row[f"{cap} depth err max"] = float(rel.max()) if both.any() else 0.0
        r.render_kernel = builds["built"]
        # points per evaluation (the kernel as built): times, and pictures against one point at a time
        specs = [s for s in args.points.split(",") if s]
        default_points = r.march_points, r.bisect_split
        if specs:
            r.march_points, r.bisect_split = 1, 0
            one_point = r.read_back(r.launch(sd, cd, 1), w, h)
        for spec in specs:
            r.march_points, r.bisect_split = (int(v) for v in spec.split("x"))
            row[f"points {spec}"] = kernel_ms(r, sd, cd)[0]
            row[f"points {spec} differs"] = _differing(r.read_back(r.launch(sd, cd, 1), w, h), one_point)
        r.march_points, r.bisect_split = default_points
        rows.append(row)
        print(f"{name:<13}" + "  ".join(f"{k}: {v:.3g}" for k, v in row.items() if k != "case"), flush=True)
    py, total = launch_overhead_us(r, sd, scene)
    print(f"launch overhead (1x1 image): Python side {py:.1f} us, launch to synchronise {total:.1f} us")
    readback = readback_ms(r, sd, scene) if r.device != "cpu" else {}
    if readback:
        print("read-back at 1920x1080: " + ", ".join(f"{k} {v:.3f} ms" for k, v in readback.items()), flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"device": wp.get_device(r.device).name, "rows": rows, "default_block": default_block,
                       "launch_python_us": py, "launch_sync_us": total, "readback_ms": readback}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
