"""What dilated tiles would do to the slowest warp and to the frame's work, modelled from counts.

    python tools/tile_model.py [--only "512x512 50p"] [--scale 1] [--points 3x1]
                               [--dilations 1x1,2x2,4x2,8x4,16x4,64x1] [--json F]

A frame lasts at least as long as its slowest warp, and at 512x512 with 50 points it lasts
little more (BENCHMARKS.md, visit 10): one 8x4 tile over a contact, most of whose 32 rays are
slow. A dilated tile (the `dl` variant's `Renderer.tile_dilation`, dx x dy) gives a warp the
pixels of a (kernels.TILE_W dx) x (kernels.TILE_H dy) block whose offsets are its own modulo dx
and dy, its lanes dx and dy pixels apart, so that a cluster of slow rays is spread over dx * dy
warps; the price is less alike rays in each warp, so more work in all.

This counts every ray's cell items and loop turns once, with plain tiles (tools/ray_work.py's
counting copy of the tracer; a ray's counts do not depend on which thread traces it), lays the
rays out as each dilation would, and models each warp's cycles as

    slowest ray + DIVERGENCE * (sum over its other rays),  a ray = ITEM_CYCLES * items + TURN_CYCLES * turns

with the constants taken from the H100 (visit 10, tools/lone_warp.py): about 2 200 cycles per
cell item and 1 200 per loop turn, and a slowest tile that took 765 132 cycles alone against
311 361 for its slowest ray, which with its rays' counts gives DIVERGENCE. It prints, per
dilation, the slowest warp's modelled cycles and the sum over all warps, each against plain
tiles. One tile fixed the divergence constant, so take the ratios as a lead to time
(tools/gpu_tune.py --dilations in the dl tree), not as a prediction of milliseconds.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ray_work  # noqa: E402  (its counting copy of the tracer)

ITEM_CYCLES, TURN_CYCLES = 2200.0, 1200.0
DIVERGENCE = 0.082  # visit 10's slowest tile: (765 132 / 311 361 - 1) * slowest / (sum - slowest), in these units


def ray_costs(c: np.ndarray) -> np.ndarray:
    """Modelled cycles of each ray from ray_work's counters (warps x 32 x slots)."""
    return c[..., 2] * ITEM_CYCLES + c[..., 3] * TURN_CYCLES


def cost_image(cost: np.ndarray, width: int) -> np.ndarray:
    """Rays in plain-tile thread order (warps x lanes) -> an image of whole tiles (rows x columns)."""
    from skeleton_blobs.backend.kernels import TILE_H, TILE_W

    tiles_x = -(-width // TILE_W)
    t = cost.reshape(-1, tiles_x, TILE_H, TILE_W)  # tile rows, tiles, lane rows, lanes
    return t.transpose(0, 2, 1, 3).reshape(t.shape[0] * TILE_H, tiles_x * TILE_W)


def dilated_warps(img: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """The warps (n x TILE_W * TILE_H) of a dx x dy dilation over an image padded with zero-cost
    pixels to whole blocks, as kernels.tile_pixel of the dl variant lays them out."""
    from skeleton_blobs.backend.kernels import TILE_H, TILE_W

    bh, bw = TILE_H * dy, TILE_W * dx
    h, w = img.shape
    pad = np.zeros((-(-h // bh) * bh, -(-w // bw) * bw))
    pad[:h, :w] = img
    # axes: block row, lane row, wy, block, lane, wx
    b = pad.reshape(pad.shape[0] // bh, TILE_H, dy, pad.shape[1] // bw, TILE_W, dx)
    return b.transpose(0, 3, 2, 5, 1, 4).reshape(-1, TILE_W * TILE_H)


def warp_cycles(warps: np.ndarray) -> np.ndarray:
    slowest = warps.max(axis=1)
    return slowest + DIVERGENCE * (warps.sum(axis=1) - slowest)


def run(args):
    from skeleton_blobs.backend import bench
    from skeleton_blobs.backend.renderer import Renderer

    r = Renderer("cpu")
    r.march_points, r.bisect_split = (int(v) for v in args.points.split("x"))
    dilations = [tuple(int(v) for v in s.split("x")) for s in args.dilations.split(",") if s]
    rows = []
    print(f"# tile_model: modelled cycles of the slowest warp and of all warps together, per tile dilation, "
          f"against plain tiles (1x1); points {args.points}", flush=True)
    for name, p, lines, w, h, scaled in ray_work.CASES:
        if not any(o in name for o in args.only):
            continue
        if scaled:
            w, h = w // args.scale, h // args.scale
        scene = bench.generate_scene(p, lines, w, h, seed=p * 131 + lines).validate()
        img = cost_image(ray_costs(ray_work.count(r, scene, w, h)), w)
        base = None
        for dx, dy in dilations:
            cyc = warp_cycles(dilated_warps(img, dx, dy))
            row = {"case": f"{name} @{w}x{h}", "dilation": f"{dx}x{dy}", "slowest warp": float(cyc.max()),
                   "all warps": float(cyc.sum()), "warps": int(cyc.size)}
            base = base or row
            rows.append(row)
            print(f"{row['case']:<22} {row['dilation']:>5}: slowest warp {row['slowest warp'] / 1e3:6.0f}k cycles "
                  f"({base['slowest warp'] / row['slowest warp']:.2f}x shorter), all warps "
                  f"{row['all warps'] / 1e6:7.1f}M ({row['all warps'] / base['all warps']:.2f}x the work)", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", action="append", help="case names to run (substring; default 512x512 50p and 1080p 60)")
    ap.add_argument("--scale", type=int, default=1, help="1080p cases at 1/scale of the resolution")
    ap.add_argument("--points", default="3x1", help="Renderer.march_points x bisect_split to count with")
    ap.add_argument("--dilations", default="1x1,2x2,4x2,8x4,16x4,64x1")
    ap.add_argument("--json")
    ap.add_argument("--counting", action="store_true", help=argparse.SUPPRESS)  # inside the copy's process
    args = ap.parse_args(argv)
    args.only = args.only or ["512x512 50p", "1080p 60"]
    if args.counting:
        run(args)
        return 0
    return ray_work.run_in_copy(ray_work.counting_package, __file__, argv, "--counting")


if __name__ == "__main__":
    sys.exit(main())
