"""How much work each ray of the tracer does, counted: the evidence for the tracer's optimisations.

    python tools/ray_work.py [--device cpu|cuda] [--points 2x1,1x0] [--scale 4] [--only NAME] [--json F]

For each of the issue's target cases (512x512 with 10 and 50 points; 1920x1080 with 60, 1 000
and 10 000 skeletons, at 1/scale of the resolution), the device renders one frame with a counting
copy of `kernels.trace` and reports per ray the evaluations while marching and while bisecting,
the cell items (runs) evaluated and the loop turns; per warp (one 8x4 tile) its slowest ray's,
since a GPU warp runs as long as its slowest ray, and the sum over its rays' cell items, which is
what a warp whose rays ran one after the other would take. Each --points setting
(Renderer.march_points and bisect_split) is counted on its own, so settings compare on the same
rays. On CUDA it also counts how many of a warp's lanes run each loop turn and each cell item
together (__activemask): 32 for a warp that stays together, near 1 for one whose rays run one
after the other; and, from the SM's cycle counter, the warp that traces longest: its cycles and
the most any of its lanes spent in eval_cell and in cell_runs while marching (the counters' atomics are
timed with them, so these say where the time goes, not how long a frame takes).

The copy is the package's own backend, put in a temporary folder with counters added to
kernels.py: an extra SceneData array, and one atomic add for each loop turn, each evaluation
and each cell item. The patch names the lines it changes and fails if one is missing, so it
cannot count a tracer other than the one in the tree. The counts do not depend on the machine;
they are the numbers behind BENCHMARKS.md's "counted per ray" figures.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


PACKAGE = Path(__file__).resolve().parents[1]
CASES = [("512x512 10p", 10, 0, 512, 512, False), ("512x512 50p", 50, 0, 512, 512, False),
         ("1080p 60", 50, 10, 1920, 1080, True), ("1080p 1000", 800, 200, 1920, 1080, True),
         ("1080p 10000", 8000, 2000, 1920, 1080, True)]

# (the text in kernels.py, what replaces it): counters at slot * 9 + 0 marching evaluations,
# + 1 bisection evaluations, + 2 cell items, + 3 loop turns, + 4 lanes running each turn together,
# + 5 lanes running each cell item together, + 6 SM cycles in eval_cell, + 7 in cell_runs while marching, + 8 in
# trace (CUDA; 0 on the CPU); slot is the thread (tile order)
SLOTS = 9
ACTIVE_LANES = '''@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return __popc(__activemask()) + 0 * x;
#else
    return 1 + 0 * x;
#endif
""")
def active_lanes(x: int) -> int:
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    long long c;
    asm volatile("mov.u64 %0, %%clock64;" : "=l"(c));
    return c + 0 * x;
#else
    return 0 * x;
#endif
""")
def cycles(x: int) -> wp.int64:
    ...


@wp.func
def trace('''
PATCH = [
    ("@wp.func\ndef trace(", ACTIVE_LANES),
    ("    cell_items: wp.array(dtype=wp.vec3i)  # object, first segment, segment count (a run near the cell)\n",
     "    cell_items: wp.array(dtype=wp.vec3i)  # object, first segment, segment count (a run near the cell)\n"
     "    count: wp.array(dtype=int)\n"),
    ("n: int, skip: int):\n", "n: int, skip: int, slot: int):\n"),
    ("        item = sd.cell_items[q]\n        i = item[0]\n",
     "        item = sd.cell_items[q]\n        if slot >= 0:\n            wp.atomic_add(sd.count, slot * 9 + 2, 1)\n"
     "            wp.atomic_add(sd.count, slot * 9 + 5, active_lanes(q))\n"
     "        i = item[0]\n"),
    ("p, p, p, 1, 0)", "p, p, p, 1, 0, -1)"),
    ("t_start: float, t_end: float):\n", "t_start: float, t_end: float, slot: int):\n"),
    ("    while live != 0:\n        t = float(0.0)\n",
     "    while live != 0:\n        wp.atomic_add(sd.count, slot * 9 + 3, 1)\n"
     "        wp.atomic_add(sd.count, slot * 9 + 4, active_lanes(k))\n        t = float(0.0)\n"),
    ("        g, owner = eval_cell(sd, cell, p, o + d * t1, o + d * t2, n, cell_skip)\n",
     "        c_ev = cycles(k)\n        g, owner = eval_cell(sd, cell, p, o + d * t1, o + d * t2, n, cell_skip, slot)\n"
     "        wp.atomic_add(sd.count, slot * 9 + 6, int(cycles(k) - c_ev))\n"
     "        wp.atomic_add(sd.count, slot * 9 + bisecting, 1)\n"),
    ("                entry, skip = cell_runs(sd, cell, p, d, cell_exit(sd, cell, c, o, d, t, grid_in, grid_out) - t)\n",
     "                c_be = cycles(k)\n"
     "                entry, skip = cell_runs(sd, cell, p, d, cell_exit(sd, cell, c, o, d, t, grid_in, grid_out) - t)\n"
     "                wp.atomic_add(sd.count, slot * 9 + 7, int(cycles(k) - c_be))\n"),
    ("                    entry, skip = cell_runs(sd, cell, pj, d, cell_exit(sd, cell, c, o, d, tj, grid_in, grid_out) - tj)\n",
     "                    c_be = cycles(k)\n"
     "                    entry, skip = cell_runs(sd, cell, pj, d, cell_exit(sd, cell, c, o, d, tj, grid_in, grid_out) - tj)\n"
     "                    wp.atomic_add(sd.count, slot * 9 + 7, int(cycles(k) - c_be))\n"),
    ("        t, owner = trace(sd, o, d, t0, t1)\n",
     "        c_tr = cycles(s)\n        t, owner = trace(sd, o, d, t0, t1, first_thread + wp.tid())\n"
     "        wp.atomic_add(sd.count, (first_thread + wp.tid()) * 9 + 8, int(cycles(s) - c_tr))\n"),
]


def counting_package(dest: Path) -> Path:
    """A copy of the package's backend under dest/skeleton_blobs with the counters patched in."""
    root = dest / "skeleton_blobs"
    root.mkdir(parents=True)
    shutil.copy(PACKAGE / "__init__.py", root / "__init__.py")
    shutil.copytree(PACKAGE / "backend", root / "backend", ignore=shutil.ignore_patterns("__pycache__"))
    path = root / "backend" / "kernels.py"
    src = path.read_text()
    for old, new in PATCH:
        if src.count(old) != 1:
            raise SystemExit(f"ray_work: kernels.py has changed, {old.strip()[:60]!r} is not there once")
        src = src.replace(old, new)
    path.write_text(src)
    return dest


def count(renderer, scene, w, h):
    """Per-ray counters (rays in tile order, SLOTS each) of one frame."""
    from skeleton_blobs.backend.camera import camera_matrices

    wp = renderer.wp
    sd = renderer.upload(renderer.prepare(scene))
    cd = renderer.camera_data(camera_matrices(scene.camera, w, h), w, h)
    sd.count = wp.zeros(renderer.tile_threads(w, h) * SLOTS, dtype=int, device=renderer.device)
    renderer.launch(sd, cd, 1)
    wp.synchronize_device(renderer.device)
    return sd.count.numpy().reshape(-1, 32, SLOTS)


def summary(c) -> dict:
    evals = c[..., 0] + c[..., 1]
    items, turns = c[..., 2], c[..., 3]
    # the warp that traces longest (its slowest lane's cycles; zeros on the CPU) and, for it, the
    # cycles its lanes spent at most in eval_cell and in cell_runs, and its slowest lane's items
    slow = int(np.argmax(c[..., 8].max(axis=1)))
    sw = c[slow]
    lane = int(np.argmax(sw[:, 8]))
    timed = {"slow warp cycles": int(sw[:, 8].max()), "slow warp eval_cell cycles": int(sw[:, 6].max()),
             "slow warp cell_runs cycles": int(sw[:, 7].max()), "slow warp lane items": int(sw[lane, 2]),
             "slow warp lane turns": int(sw[lane, 3]), "slow warp lane evals": int(sw[lane, 0] + sw[lane, 1]),
             # the same warp's lanes together per turn and per cell item (32: in step; near 1: one after another)
             "slow warp lanes per turn": float(sw[:, 4].sum() / max(sw[:, 3].sum(), 1)),
             "slow warp lanes per item": float(sw[:, 5].sum() / max(sw[:, 2].sum(), 1)),
             "slow warp sum items": int(sw[:, 2].sum())}
    worst = np.unravel_index(int(np.argmax(evals)), evals.shape)  # the ray with the most evaluations
    return {**timed, "march": float(c[..., 0].mean()), "bisect": float(c[..., 1].mean()), "items": float(items.mean()),
            "turns": float(turns.mean()), "max ray evals": int(evals.max()), "max ray items": int(items.max()),
            "max ray march": int(c[worst][0]), "max ray bisect": int(c[worst][1]),
            "warp max items": float(items.max(axis=1).mean()), "warp max turns": float(turns.max(axis=1).mean()),
            "warp sum items": float(items.sum(axis=1).mean()), "max warp sum items": int(items.sum(axis=1).max()),
            # lanes that ran each turn / each cell item together, averaged over turns / items
            "lanes per turn": float(c[..., 4].sum() / max(turns.sum(), 1)),
            "lanes per item": float(c[..., 5].sum() / max(items.sum(), 1))}


def run(args):
    """The counting itself, in a process whose skeleton_blobs is the counting copy."""
    from skeleton_blobs.backend import bench
    from skeleton_blobs.backend.renderer import Renderer

    r = Renderer(args.device)
    rows = []
    print("# per ray: evaluations marching / bisecting, cell items, loop turns; the slowest ray's evaluations "
          "and items; per warp, its slowest ray's items and turns and the sum of its rays' items (mean over "
          "warps); lanes together per turn and per item (CUDA)", flush=True)
    for name, p, lines, w, h, scaled in CASES:
        if args.only and not any(o in name for o in args.only):
            continue
        if scaled:
            w, h = w // args.scale, h // args.scale
        scene = bench.generate_scene(p, lines, w, h, seed=p * 131 + lines).validate()
        for spec in [s for s in args.points.split(",") if s]:
            r.march_points, r.bisect_split = (int(v) for v in spec.split("x"))
            row = {"case": f"{name} @{w}x{h}", "points": spec, **summary(count(r, scene, w, h))}
            rows.append(row)
            print(f"{row['case']:<22} points {spec}: march {row['march']:.2f} bisect {row['bisect']:.2f} items "
                  f"{row['items']:.2f} turns {row['turns']:.2f} | slowest ray {row['max ray evals']} evals "
                  f"({row['max ray march']} marching, {row['max ray bisect']} bisecting), "
                  f"{row['max ray items']} items | warp {row['warp max items']:.1f} items, "
                  f"{row['warp max turns']:.2f} turns, sum {row['warp sum items']:.0f} (max "
                  f"{row['max warp sum items']}) | lanes per turn {row['lanes per turn']:.1f}, per item "
                  f"{row['lanes per item']:.1f}" + (f" | slowest warp {row['slow warp cycles']} cycles, eval_cell "
                  f"{row['slow warp eval_cell cycles']}, cell_runs {row['slow warp cell_runs cycles']} (at most, "
                  f"over its lanes); its slowest lane {row['slow warp lane evals']} evals, {row['slow warp lane items']} "
                  f"items, {row['slow warp lane turns']} turns; its lanes together per turn {row['slow warp lanes per turn']:.1f}, "
                  f"per item {row['slow warp lanes per item']:.1f} ({row['slow warp sum items']} items in all)"
                  if row['slow warp cycles'] else ""), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--points", default="2x1", help="points settings MxS to count (Renderer.march_points, "
                                                     "bisect_split), e.g. 1x0,2x1")
    ap.add_argument("--scale", type=int, default=4, help="1080p cases at 1/scale of the resolution")
    ap.add_argument("--only", action="append", help="case names to run (substring)")
    ap.add_argument("--json")
    ap.add_argument("--counting", action="store_true", help=argparse.SUPPRESS)  # inside the copy's process
    args = ap.parse_args(argv)
    if args.counting:
        run(args)
        return 0
    return run_in_copy(counting_package, __file__, argv, "--counting")


def run_in_copy(make_copy, script, argv, flag):
    """Run `script` again with `flag` added, in a process whose skeleton_blobs is the copy that
    make_copy(folder) writes (the package under folder/skeleton_blobs): Warp knows its modules by
    name, so the copy must not meet the real package in one process. Its exit status."""
    with tempfile.TemporaryDirectory(prefix="skeleton_blobs_copy_") as tmp:
        copy = make_copy(Path(tmp))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(copy), *filter(None, [os.environ.get("PYTHONPATH")])]))
        argv = list(sys.argv[1:] if argv is None else argv)
        return subprocess.run([sys.executable, script, *argv, flag], env=env).returncode


if __name__ == "__main__":
    sys.exit(main())
