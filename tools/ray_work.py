"""How much work each ray of the tracer does, counted: the evidence for the tracer's optimisations.

    python tools/ray_work.py [--safe 0,3] [--points 2x1] [--scale 4] [--only NAME] [--json F]

For each of the issue's target cases (512x512 with 10 and 50 points; 1920x1080 with 60, 1 000
and 10 000 skeletons, at 1/scale of the resolution), the CPU renders one frame with a counting
copy of `kernels.trace` and reports per ray the evaluations while marching and while bisecting,
the cell items (runs) evaluated and the loop turns, and per warp (one 8x4 tile) its slowest
ray's, since a GPU warp runs as long as its slowest ray. Each --safe look-ahead
(Renderer.safe_step) is counted on its own, so settings compare on the same rays.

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


PACKAGE = Path(__file__).resolve().parents[1]
CASES = [("512x512 10p", 10, 0, 512, 512, False), ("512x512 50p", 50, 0, 512, 512, False),
         ("1080p 60", 50, 10, 1920, 1080, True), ("1080p 1000", 800, 200, 1920, 1080, True),
         ("1080p 10000", 8000, 2000, 1920, 1080, True)]

# (the text in kernels.py, what replaces it): counters at slot * 4 + 0 marching evaluations,
# + 1 bisection evaluations, + 2 cell items, + 3 loop turns; slot is the thread (tile order)
PATCH = [
    ("    cell_items: wp.array(dtype=wp.vec3i)  # object, first segment, segment count (a run near the cell)\n",
     "    cell_items: wp.array(dtype=wp.vec3i)  # object, first segment, segment count (a run near the cell)\n"
     "    count: wp.array(dtype=int)\n"),
    ("skip: int, ahead: float,\n              d: wp.vec3):", "skip: int, ahead: float,\n              d: wp.vec3, slot: int):"),
    ("        item = sd.cell_items[q]\n        i = item[0]\n",
     "        item = sd.cell_items[q]\n        if slot >= 0:\n            wp.atomic_add(sd.count, slot * 4 + 2, 1)\n"
     "        i = item[0]\n"),
    ("p, p, p, 1, 0, 0.0, p)", "p, p, p, 1, 0, 0.0, p, -1)"),
    ("t_end: float, part: int, parts: int):\n", "t_end: float, part: int, parts: int, slot: int):\n"),
    ("    while True:\n        t = float(0.0)\n",
     "    while True:\n        wp.atomic_add(sd.count, slot * 4 + 3, 1)\n        t = float(0.0)\n"),
    ("n, cell_skip, ahead, d)\n", "n, cell_skip, ahead, d, slot)\n        wp.atomic_add(sd.count, slot * 4 + bisecting, 1)\n"),
    ("trace(sd, o, d, t0, t1, 0, 1)", "trace(sd, o, d, t0, t1, 0, 1, first_thread + wp.tid())"),
    ("trace(sd, o, d, t0, t1, part, parts)", "trace(sd, o, d, t0, t1, part, parts, -1)"),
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
    # the parts kernel's rays are not counted (slot -1): the counted frame is marched in one part
    src = src.replace("wp.atomic_add(sd.count, slot * 4 + 3, 1)", "if slot >= 0:\n            wp.atomic_add(sd.count, slot * 4 + 3, 1)")
    src = src.replace("        wp.atomic_add(sd.count, slot * 4 + bisecting, 1)\n",
                      "        if slot >= 0:\n            wp.atomic_add(sd.count, slot * 4 + bisecting, 1)\n")
    path.write_text(src)
    return dest


def count(renderer, scene, w, h):
    """Per-ray counters (rays in tile order, 4 each) of one frame."""
    from skeleton_blobs.backend.camera import camera_matrices

    wp = renderer.wp
    sd = renderer.upload(renderer.prepare(scene))
    cd = renderer.camera_data(camera_matrices(scene.camera, w, h), w, h)
    sd.count = wp.zeros(renderer.tile_threads(w, h) * 4, dtype=int, device="cpu")
    renderer.launch(sd, cd, 1)
    wp.synchronize()
    return sd.count.numpy().reshape(-1, 32, 4)


def summary(c) -> dict:
    evals = c[..., 0] + c[..., 1]
    return {"march": float(c[..., 0].mean()), "bisect": float(c[..., 1].mean()), "items": float(c[..., 2].mean()),
            "turns": float(c[..., 3].mean()), "max ray evals": int(evals.max()), "max ray items": int(c[..., 2].max()),
            "warp max items": float(c[..., 2].max(axis=1).mean()), "warp max turns": float(c[..., 3].max(axis=1).mean())}


def run(args):
    """The counting itself, in a process whose skeleton_blobs is the counting copy."""
    from skeleton_blobs.backend import bench
    from skeleton_blobs.backend.renderer import Renderer

    r = Renderer("cpu")
    r.march_points, r.bisect_split = (int(v) for v in args.points.split("x"))
    r.ray_parts = 1
    rows = []
    print("# per ray: evaluations marching / bisecting, cell items, loop turns; the slowest ray's evaluations "
          "and items; per warp, its slowest ray's items and turns (mean over warps)", flush=True)
    for name, p, lines, w, h, scaled in CASES:
        if args.only and not any(o in name for o in args.only):
            continue
        if scaled:
            w, h = w // args.scale, h // args.scale
        scene = bench.generate_scene(p, lines, w, h, seed=p * 131 + lines).validate()
        for safe in [int(s) for s in args.safe.split(",") if s]:
            r.safe_step = safe
            row = {"case": f"{name} @{w}x{h}", "safe": safe, **summary(count(r, scene, w, h))}
            rows.append(row)
            print(f"{row['case']:<22} safe {safe}: march {row['march']:.2f} bisect {row['bisect']:.2f} "
                  f"items {row['items']:.2f} turns {row['turns']:.2f} | slowest ray {row['max ray evals']} evals, "
                  f"{row['max ray items']} items | warp {row['warp max items']:.1f} items, "
                  f"{row['warp max turns']:.2f} turns", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--safe", default="0,3", help="safe-step look-aheads to count (Renderer.safe_step)")
    ap.add_argument("--points", default="2x1", help="points setting MxS (Renderer.march_points, bisect_split)")
    ap.add_argument("--scale", type=int, default=4, help="1080p cases at 1/scale of the resolution")
    ap.add_argument("--only", action="append", help="case names to run (substring)")
    ap.add_argument("--json")
    ap.add_argument("--counting", action="store_true", help=argparse.SUPPRESS)  # inside the copy's process
    args = ap.parse_args(argv)
    if args.counting:
        run(args)
        return 0
    # a process of its own: Warp knows its modules by name, so the copy must not meet the real package
    with tempfile.TemporaryDirectory(prefix="skeleton_blobs_ray_work_") as tmp:
        copy = counting_package(Path(tmp))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(copy), *filter(None, [os.environ.get("PYTHONPATH")])]))
        argv = list(sys.argv[1:] if argv is None else argv)
        return subprocess.run([sys.executable, __file__, *argv, "--counting"], env=env).returncode


if __name__ == "__main__":
    sys.exit(main())
