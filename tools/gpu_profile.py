"""Where a frame's time goes on a GPU: how long each warp of the render kernel's tracer runs.

    python tools/gpu_profile.py [--device cuda] [--json F]

For each of the issue's target cases, a copy of the render kernel's ray (the same `trace`, the
same tiles, the same block size, the renderer's settings) reads the SM's cycle counter and the GPU's global timer before
and after tracing. Per warp (one 8x4 tile) that gives its time in cycles; over the frame, when
warps start and end. It prints the kernel's span, the distribution of warp times (median, p90,
p99, max: the frame cannot end before its slowest warp) and how much of the span the slowest
warp covers, which separates a latency-bound frame (a few slow warps, idle SMs at the end)
from a throughput-bound one. The timers need CUDA; on the CPU the numbers are zeros.

Run it on the GPU machine (skeleton_blobs importable, as tools/gpu_visit.sh makes it).
"""

import argparse
import json
import sys

import numpy as np
import warp as wp

from skeleton_blobs.backend import kernels
from skeleton_blobs.backend.bench import generate_scene
from skeleton_blobs.backend.camera import camera_matrices
from skeleton_blobs.backend.renderer import Renderer

CASES = [("512x512 50p", 50, 0, 512, 512), ("256x256 50p", 50, 0, 256, 256), ("1080p 60", 50, 10, 1920, 1080),
         ("1080p 1000", 800, 200, 1920, 1080), ("1080p 10000", 8000, 2000, 1920, 1080)]


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    long long c;
    if (which == 0)
        asm volatile("mov.u64 %0, %%clock64;" : "=l"(c));
    else
        asm volatile("mov.u64 %0, %%globaltimer;" : "=l"(c));
    return c;
#else
    return 0;
#endif
""")
def timer(which: int) -> wp.int64:
    """0: the SM's cycle counter; 1: the GPU's global timer (ns). Zero on the CPU."""
    ...


@wp.kernel(**kernels.build_options(kernels.CUDA_RENDER_BUILD))  # as the renderer's frame kernel on CUDA
def timed_trace_kernel(sd: kernels.SceneData, cam: kernels.CameraData, ns0: wp.array(dtype=wp.int64),
                       ns1: wp.array(dtype=wp.int64), cyc: wp.array(dtype=wp.int64), hit: wp.array(dtype=int)):
    tid = wp.tid()
    px, py = kernels.tile_pixel(tid, cam.width)
    t_ns = timer(1)
    c0 = timer(0)
    owner = int(-2)
    if px < cam.width and py < cam.height:
        o, d, t0, t1, cosv = kernels.camera_ray(cam, float(px) + 0.5, float(py) + 0.5)
        t, owner = kernels.trace(sd, o, d, t0, t1)
    cyc[tid] = timer(0) - c0
    ns1[tid] = timer(1)
    ns0[tid] = t_ns
    hit[tid] = owner


def timed_frame(r, sd, cd, w, h):
    """The frame traced by timed_trace_kernel (warmed, the third launch kept): per tile (one
    warp) x lane, the global timer before and after tracing (ns), the SM cycles and the owner hit
    (-1 none, -2 outside the image)."""
    tiles = -(-w // kernels.TILE_W) * -(-h // kernels.TILE_H)
    n = tiles * kernels.TILE_W * kernels.TILE_H
    arrs = [wp.zeros(n, dtype=wp.int64, device=r.device) for _ in range(3)]
    hit = wp.zeros(n, dtype=int, device=r.device)
    for _ in range(3):
        wp.launch(timed_trace_kernel, dim=n, inputs=[sd, cd, *arrs, hit], device=r.device, block_dim=r.block_dim)
    wp.synchronize_device(r.device)
    return tuple(a.numpy().reshape(tiles, 32) for a in (*arrs, hit))


def profile(r, sd, cd, w, h):
    ns0, ns1, cyc, hits = timed_frame(r, sd, cd, w, h)
    tiles = len(cyc)
    span_ns = float(ns1.max() - ns0.min())
    warp_cyc = cyc.max(axis=1).astype(np.float64)  # a warp runs as long as its slowest lane
    warp_ns = (ns1.max(axis=1) - ns0.min(axis=1)).astype(np.float64)
    start = (ns0.min(axis=1) - ns0.min()).astype(np.float64)
    slowest = int(np.argmax(warp_cyc))
    q = lambda a, p: float(np.percentile(a, p))
    return {
        "warps": int(tiles), "span_us": span_ns / 1e3,
        "warp_cycles": {"median": q(warp_cyc, 50), "p90": q(warp_cyc, 90), "p99": q(warp_cyc, 99),
                        "max": float(warp_cyc.max()), "mean": float(warp_cyc.mean())},
        "slowest_warp_us": float(warp_ns[slowest]) / 1e3, "slowest_share_of_span": float(warp_ns[slowest] / max(span_ns, 1.0)),
        "slowest_tile_hits": int((hits[slowest] >= 0).sum()),
        "last_warp_start_us": float(start.max() / 1e3),
        "warps_started_after_half_span": float((start > span_ns / 2).mean()),
        "lane_cycles_over_warp_cycles": float(cyc.mean() / warp_cyc.mean()) if warp_cyc.mean() else 0.0,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    r = Renderer(args.device)
    rows = []
    print(f"# gpu_profile on {wp.get_device(r.device).name}: per-warp trace time (cycles), kernel span (us)", flush=True)
    for name, p, lines, w, h in CASES:
        scene = generate_scene(p, lines, w, h, seed=p * 131 + lines)
        sd = r.upload(r.prepare(scene))
        cd = r.camera_data(camera_matrices(scene.camera, w, h), w, h)
        row = {"case": name, **profile(r, sd, cd, w, h)}
        rows.append(row)
        c = row["warp_cycles"]
        print(f"{name:<13} span {row['span_us']:8.1f} us, {row['warps']} warps; warp cycles median {c['median']:.0f} "
              f"p90 {c['p90']:.0f} p99 {c['p99']:.0f} max {c['max']:.0f}; slowest warp {row['slowest_warp_us']:.1f} us "
              f"({100 * row['slowest_share_of_span']:.0f}% of the span, {row['slowest_tile_hits']} hits); last warp "
              f"starts at {row['last_warp_start_us']:.1f} us; lane/warp cycles {row['lane_cycles_over_warp_cycles']:.2f}",
              flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"device": wp.get_device(r.device).name, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
