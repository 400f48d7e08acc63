"""Is the slow warp of a small frame slow on its own? The chain of one warp, taken apart on a GPU.

    python tools/lone_warp.py [--device cuda] [--builds 128f,168f,255f] [--reps 4] [--json F]

At 512x512 with 50 points the frame lasts as long as its slowest warp (tools/gpu_profile.py).
This separates what that warp's time is made of:

1. the frame, traced as the render kernel traces it, each warp's cycles (SM counter) read: the
   slowest tiles and a median one are picked;
2. each picked tile traced alone (a launch of 32 threads, so nothing else runs on its SM), `reps`
   times in one launch: the first pass with cold caches, the last with warm ones. Alone and in
   the frame the same, the warp's own chain is the time; alone much faster, the frame's other
   warps slow it (issue slots, caches). And each of the tile's rays alone, one lane of a warp of
   its own: the slowest of them against the tile says what the tile's lanes cost one another
   (SIMT divergence: a warp runs the union of its lanes' paths);
3. the evaluation alone: each of the tile's hit rays calls `eval_cell` at its hit, with
   `--eval-points` points (3, as the marcher), `reps * 8` times one after another (each call's
   points depend on the last result at the hit point, the one sure to be within a bound), in
   a kernel of a few hundred instructions: cycles per call and per cell item there, against the
   cycles per call inside the tracer (from 2 and the counts of tools/ray_work.py), say whether
   the tracer's surroundings (its code size, its spills) make each evaluation slower.

Each build (kernels.build_options: cap, f for fast math) is a module of its own. Needs CUDA for
the timers (zeros on the CPU). Run it on the GPU machine (skeleton_blobs importable, as
tools/gpu_visit.sh makes it).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import warp as wp

from skeleton_blobs.backend import kernels
from skeleton_blobs.backend.bench import generate_scene
from skeleton_blobs.backend.camera import camera_matrices
from skeleton_blobs.backend.renderer import Renderer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gpu_profile import timed_frame, timer  # noqa: E402  (the frame's per-warp timing, the timers)


def lone_trace(sd: kernels.SceneData, cam: kernels.CameraData, first: int, reps: int,
               cyc_first: wp.array(dtype=wp.int64), cyc_last: wp.array(dtype=wp.int64),
               hit_t: wp.array(dtype=float), hit: wp.array(dtype=int)):
    """Threads first .. first + dim - 1 of the frame's tile order, each ray traced reps times."""
    tid = wp.tid()
    px, py = kernels.tile_pixel(first + tid, cam.width)
    owner = int(-2)
    t = float(0.0)
    c_first = wp.int64(0)
    c_last = wp.int64(0)
    if px < cam.width and py < cam.height:
        o, d, t0, t1, cosv = kernels.camera_ray(cam, float(px) + 0.5, float(py) + 0.5)
        acc = float(0.0)
        for r in range(reps):
            c0 = timer(0)
            t, owner = kernels.trace(sd, o, d, t0 + acc * 1.0e-30, t1)  # one inlined trace, a chain of passes
            c_last = timer(0) - c0
            if r == 0:
                c_first = c_last
            acc += t
    cyc_first[tid] = c_first
    cyc_last[tid] = c_last
    hit_t[tid] = t
    hit[tid] = owner


def lone_ray(sd: kernels.SceneData, cam: kernels.CameraData, first: int, cyc: wp.array(dtype=wp.int64)):
    """Ray first + w of the tile order traced by lane 0 of warp w, the other lanes idle: each ray's
    own chain, without the other rays of its tile (one block of 32 per warp, so on SMs of their own)."""
    tid = wp.tid()
    lane = tid % 32
    ray = tid / 32
    c = wp.int64(0)
    if lane == 0:
        px, py = kernels.tile_pixel(first + ray, cam.width)
        if px < cam.width and py < cam.height:
            o, d, t0, t1, cosv = kernels.camera_ray(cam, float(px) + 0.5, float(py) + 0.5)
            c0 = timer(0)
            t, owner = kernels.trace(sd, o, d, t0, t1)
            c = timer(0) - c0
            if owner == -5:  # never: keeps the trace from being dropped as unused
                c = wp.int64(-1)
    if lane == 0:
        cyc[ray] = c


def eval_loop(sd: kernels.SceneData, cam: kernels.CameraData, first: int, reps: int, n: int,
              hit_t: wp.array(dtype=float), hit: wp.array(dtype=int), cyc: wp.array(dtype=wp.int64),
              items: wp.array(dtype=int), sink: wp.array(dtype=float)):
    """eval_cell at each hit ray's hit (n points, dt / 4 apart), reps calls in a chain through the
    first point's result: an unused point's NO_HIT (-1e30) in the chain would move the points
    off the surface."""
    tid = wp.tid()
    px, py = kernels.tile_pixel(first + tid, cam.width)
    c = wp.int64(0)
    n_items = int(0)
    acc = float(0.0)
    if px < cam.width and py < cam.height and hit[tid] >= 0:
        o, d, t0, t1, cosv = kernels.camera_ray(cam, float(px) + 0.5, float(py) + 0.5)
        t = hit_t[tid]
        p = o + d * t
        cell = kernels.cell_id(sd, kernels.cell_coords(sd, p))
        n_items = sd.cell_start[cell + 1] - sd.cell_start[cell]
        step = d * (0.25 * sd.dt)
        c0 = timer(0)
        for r in range(reps):
            q = p + d * (acc * 1.0e-30)
            g, owner = kernels.eval_cell(sd, cell, q, q + step, q + step * 2.0, n, 0)
            acc += g[0] + float(owner[0])
        c = timer(0) - c0
    cyc[tid] = c
    items[tid] = n_items
    sink[tid] = acc


_kernels = {}


def launch_twice(fn, spec, dim, inputs, device):
    """fn built as build spec names it (one module per function and spec), launched twice in
    blocks of 32 (one warp each; the second launch, with warm caches and code, counts)."""
    key = (fn.__name__, spec)
    if key not in _kernels:
        _kernels[key] = wp.kernel(fn, **kernels.build_options(spec))
    for _ in range(2):
        wp.launch(_kernels[key], dim=dim, inputs=inputs, device=device, block_dim=32)
    wp.synchronize_device(device)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--builds", default="128f,168f,255f")
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--points", type=int, default=50)
    ap.add_argument("--tiles", type=int, default=3, help="how many of the slowest tiles")
    ap.add_argument("--eval-points", type=int, default=3, choices=(1, 2, 3),
                    help="points per eval_cell call in the evaluation alone")
    ap.add_argument("--json")
    args = ap.parse_args(argv)

    r = Renderer(args.device)
    w = h = args.size
    scene = generate_scene(args.points, 0, w, h, seed=args.points * 131)
    sd = r.upload(r.prepare(scene))
    cd = r.camera_data(camera_matrices(scene.camera, w, h), w, h)
    dev = r.device
    _, _, cyc, hit = timed_frame(r, sd, cd, w, h)  # (the timers before and after: unused here)
    tiles = len(cyc)
    warp_cyc = cyc.max(axis=1)
    tile_hits = (hit >= 0).sum(axis=1)
    order = np.lexsort((tile_hits, warp_cyc))[::-1]  # the slowest first; ties (no timers: the CPU) by hits
    picked = [int(t) for t in order[:args.tiles]] + [int(order[len(order) // 2])]
    print(f"# lone_warp on {wp.get_device(dev).name}, {w}x{w} {args.points}p: {tiles} tiles; cycles "
          f"(SM counter), in the frame ({kernels.CUDA_RENDER_BUILD}) and alone (each build)", flush=True)
    rows = []
    for tile in picked:
        row = {"tile": tile, "frame_cycles": int(warp_cyc[tile]), "builds": {}}
        hits = int(tile_hits[tile])
        line = f"tile {tile:5d} ({hits:2d} hits): in the frame {warp_cyc[tile]:8d}"
        for spec in args.builds.split(","):
            outs = [wp.zeros(32, dtype=wp.int64, device=dev) for _ in range(2)]
            ht = wp.zeros(32, dtype=float, device=dev)
            hh = wp.zeros(32, dtype=int, device=dev)
            launch_twice(lone_trace, spec, 32, [sd, cd, tile * 32, args.reps, *outs, ht, hh], dev)
            first, last = (int(a.numpy().max()) for a in outs)
            lone = wp.zeros(32, dtype=wp.int64, device=dev)
            launch_twice(lone_ray, spec, 32 * 32, [sd, cd, tile * 32, lone], dev)
            ray_max = int(lone.numpy().max())
            ev_cyc = wp.zeros(32, dtype=wp.int64, device=dev)
            items = wp.zeros(32, dtype=int, device=dev)
            sink = wp.zeros(32, dtype=float, device=dev)
            calls = args.reps * 8
            launch_twice(eval_loop, spec, 32, [sd, cd, tile * 32, calls, args.eval_points, ht, hh, ev_cyc, items, sink], dev)
            per_call = int(ev_cyc.numpy().max()) / calls
            max_items = int(items.numpy().max())
            per_item = per_call / max(max_items, 1)
            row["builds"][spec] = {"alone_first": first, "alone_last": last, "slowest_ray_alone": ray_max,
                                   "eval_cell_cycles_per_call": per_call, "cell_items_at_hit_max": max_items,
                                   "cycles_per_item": per_item}
            line += (f" | {spec}: alone {first:8d} first, {last:8d} warm; its slowest ray alone {ray_max:8d}; "
                     f"eval_cell alone {per_call:7.0f}/call ({max_items} items, {per_item:5.0f}/item)")
        print(line, flush=True)
        rows.append(row)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"device": wp.get_device(dev).name, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
