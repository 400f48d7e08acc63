"""What a warp's 32 rays cost one another, modelled from counts: lanes in step or one after another.

    python tools/simt_model.py [--case "512x512 50p"] [--tiles 8] [--scale 1] [--json F]

A GPU warp runs its 32 lanes in step only where they follow the same path. Inside `eval_cell`
each lane walks the runs of its own cell, and a run that is skipped (`cell_runs` mask) or not
near costs a lane little while a near run with k colliding neighbours costs it k loop turns of
deformation terms. This counts, on the CPU and in a copy of the tracer (tools/ray_work.py's
counting copy with one more log), for every lane of the frame's heaviest tiles, what each cell
item of each evaluation cost it: 0 skipped, 1 evaluated, 2 + k near with k neighbours. From
those, per tile (one warp):

- "apart": the sum over its lanes, what the warp costs if its lanes run one after another;
- "in step": per evaluation (the n-th of each lane) and per cell item (the j-th), the most any
  lane pays, summed: what it costs if lanes meet again at every cell item;
- "slowest lane": the most one lane pays.

The units are loop turns, not cycles. Against the GPU's per-warp cycles (tools/gpu_profile.py)
they say which of the two the hardware is closer to, and how much a warp whose lanes are kept
in step could gain. The counts do not depend on the machine.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ray_work  # noqa: E402  (its counting copy of the tracer)

EVALS, ITEMS = 48, 32  # per lane: evaluations and cell items per evaluation logged (more are left out)
NEAR = "        if near != 0:\n            g = deformed_fields(sd, par_i, nb, p0, p1, p2, n, r2, near)\n"
LOG = (f"        if slot >= 0:\n            row = sd.log_row[slot / 32]\n"
       f"            ev = sd.count[slot * 9] + sd.count[slot * 9 + 1]\n"
       f"            if row >= 0 and ev < {EVALS} and q - first < {ITEMS}:\n"
       f"                sd.log[((row * 32 + slot % 32) * {EVALS} + ev) * {ITEMS} + q - first] = "
       f"wp.where(near != 0, 2 + nb[1], 1)\n")


def model_package(dest: Path) -> Path:
    """ray_work's counting copy, with each evaluated cell item's cost logged for chosen tiles."""
    ray_work.counting_package(dest)
    path = dest / "skeleton_blobs" / "backend" / "kernels.py"
    src = path.read_text()
    field = "    count: wp.array(dtype=int)\n"
    if src.count(NEAR) != 1 or src.count(field) != 1:
        raise SystemExit("simt_model: kernels.py has changed, the item log does not fit it")
    src = src.replace(field, field + "    log_row: wp.array(dtype=int)\n    log: wp.array(dtype=int)\n")
    path.write_text(src.replace(NEAR, LOG + NEAR))
    return dest


def costs(case: str, tiles: int, scale: int = 1):
    """(tile indices, per tile x lane x evaluation x item costs, (width, height)) of the case's
    heaviest tiles."""
    from skeleton_blobs.backend import bench
    from skeleton_blobs.backend.camera import camera_matrices
    from skeleton_blobs.backend.renderer import Renderer

    name, p, lines, w, h, scaled = next(c for c in ray_work.CASES if c[0] == case)
    if scaled:  # the 1080p cases at 1/scale of the resolution, as ray_work takes them
        w, h = w // scale, h // scale
    r = Renderer("cpu")
    wp = r.wp
    scene = bench.generate_scene(p, lines, w, h, seed=p * 131 + lines).validate()
    sd = r.upload(r.prepare(scene))
    cd = r.camera_data(camera_matrices(scene.camera, w, h), w, h)
    n = r.tile_threads(w, h)
    rows = np.full(n // 32, -1, np.int32)
    sd.log_row = wp.array(rows, dtype=int, device="cpu")
    sd.log = wp.zeros(1, dtype=int, device="cpu")
    sd.count = wp.zeros(n * ray_work.SLOTS, dtype=int, device="cpu")
    r.launch(sd, cd, 1)  # first pass: the items per tile pick the heaviest
    items = sd.count.numpy().reshape(-1, 32, ray_work.SLOTS)[..., 2].sum(axis=1)
    picked = np.argsort(items)[::-1][:tiles]
    rows[picked] = np.arange(len(picked))
    sd.log_row = wp.array(rows, dtype=int, device="cpu")
    sd.log = wp.zeros(len(picked) * 32 * EVALS * ITEMS, dtype=int, device="cpu")
    sd.count = wp.zeros(n * ray_work.SLOTS, dtype=int, device="cpu")
    r.launch(sd, cd, 1)
    wp.synchronize_device("cpu")
    return picked, sd.log.numpy().reshape(len(picked), 32, EVALS, ITEMS), (w, h)


def model(log) -> dict:
    """The three costs of one tile's log (lanes x evaluations x items)."""
    return {"apart": int(log.sum()), "in step": int(log.max(axis=0).sum()), "slowest lane": int(log.sum(axis=(1, 2)).max())}


def run(args):
    picked, log, (w, h) = costs(args.case, args.tiles, args.scale)
    rows = [{"tile": int(t), **model(log[k])} for k, t in enumerate(picked)]
    print(f"# simt_model, {args.case} at {w}x{h}: the {len(rows)} tiles with the most cell items; loop turns of eval_cell "
          f"if the warp's lanes run one after another (apart), meet at every cell item (in step), the slowest lane")
    for row in rows:
        print(f"tile {row['tile']:6d}: apart {row['apart']:6d}, in step {row['in step']:5d}, slowest lane "
              f"{row['slowest lane']:5d} (apart / in step {row['apart'] / max(row['in step'], 1):.1f})", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"case": args.case, "size": [w, h], "rows": rows}, indent=1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", default="512x512 50p", choices=[c[0] for c in ray_work.CASES])
    ap.add_argument("--tiles", type=int, default=8)
    ap.add_argument("--scale", type=int, default=1, help="1080p cases at 1/scale of the resolution")
    ap.add_argument("--json")
    ap.add_argument("--modelled", action="store_true", help=argparse.SUPPRESS)  # inside the copy's process
    args = ap.parse_args(argv)
    if args.modelled:
        run(args)
        return 0
    return ray_work.run_in_copy(model_package, __file__, argv, "--modelled")


if __name__ == "__main__":
    sys.exit(main())
