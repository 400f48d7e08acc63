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

Over the whole frame it also gives the lanes together per cell item that ray_work's CUDA count
(`lanes per item`) would read if every warp were in step, and if the heaviest 0.1-3% of tiles
ran their lanes apart and the rest in step.

The units are loop turns, not cycles. Against the GPU's per-warp cycles (tools/gpu_profile.py)
they say which of the two the hardware is closer to, and how much a warp whose lanes are kept
in step could gain. The counts do not depend on the machine.
"""

import argparse
import json
import re
import sys
import textwrap
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ray_work  # noqa: E402  (its counting copy of the tracer)

EVALS, ITEMS = 48, 32  # per lane: evaluations and cell items per evaluation logged (more are left out)
# where the log goes: before eval_cell's deformed fields of a near run, at that line's indentation
NEAR = re.compile(r"^( *)if near != 0:\n\1    g = deformed_fields\(", re.M)
LOG = (f"if slot >= 0:\n    ev = sd.count[slot * 9] + sd.count[slot * 9 + 1]\n"
       f"    if ev < {EVALS} and q - first < {ITEMS}:\n"
       f"        if sd.lanes.shape[0] > 1:\n"
       f"            wp.atomic_add(sd.lanes, ((slot / 32) * {EVALS} + ev) * {ITEMS} + q - first, 1)\n"
       f"        row = sd.log_row[slot / 32]\n"
       f"        if row >= 0:\n"
       f"            sd.log[((row * 32 + slot % 32) * {EVALS} + ev) * {ITEMS} + q - first] = "
       f"wp.where(near != 0, 2 + nb[1], 1)\n")


def model_package(dest: Path) -> Path:
    """ray_work's counting copy, with each evaluated cell item's cost logged for chosen tiles."""
    ray_work.counting_package(dest)
    path = dest / "skeleton_blobs" / "backend" / "kernels.py"
    src = path.read_text()
    field = "    count: wp.array(dtype=int)\n"
    near = NEAR.findall(src)
    if len(near) != 1 or src.count(field) != 1:
        raise SystemExit("simt_model: kernels.py has changed, the item log does not fit it")
    src = src.replace(field, field + "    lanes: wp.array(dtype=int)\n    log_row: wp.array(dtype=int)\n"
                      "    log: wp.array(dtype=int)\n")
    at = NEAR.search(src).start()
    path.write_text(src[:at] + textwrap.indent(LOG, near[0]) + src[at:])
    return dest


def costs(case: str, tiles: int, scale: int = 1):
    """The case's frame counted twice: first every tile's lanes per (evaluation, cell item),
    tiles x evaluations x items (the lanes that would run that item together if in step), then
    each cell item's cost per lane in the heaviest tiles. Returns (their tile indices, their
    costs as tiles x lanes x evaluations x items, the lane counts, the cell items in all,
    (width, height))."""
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

    def counted(lanes: int, rows: np.ndarray, log: int):
        sd.lanes = wp.zeros(lanes, dtype=int, device="cpu")
        sd.log_row = wp.array(rows, dtype=int, device="cpu")
        sd.log = wp.zeros(log, dtype=int, device="cpu")
        sd.count = wp.zeros(n * ray_work.SLOTS, dtype=int, device="cpu")
        r.launch(sd, cd, 1)
        wp.synchronize_device("cpu")

    rows = np.full(n // 32, -1, np.int32)
    counted(n // 32 * EVALS * ITEMS, rows, 1)
    lanes = sd.lanes.numpy().reshape(n // 32, EVALS, ITEMS)
    all_items = int(sd.count.numpy().reshape(-1, ray_work.SLOTS)[:, 2].sum())
    picked = np.argsort(lanes.sum(axis=(1, 2)))[::-1][:tiles]  # the most cell items first
    rows[picked] = np.arange(len(picked))
    counted(1, rows, len(picked) * 32 * EVALS * ITEMS)
    return picked, sd.log.numpy().reshape(len(picked), 32, EVALS, ITEMS), lanes, all_items, (w, h)


def frame_lanes(lanes, fractions=(0.001, 0.003, 0.01, 0.03)) -> dict:
    """Lanes together per cell item over the frame (as ray_work's `lanes per item` counts them on
    CUDA) if every warp's lanes were in step at each (evaluation, item), and if the heaviest
    fractions of its tiles ran their lanes apart (one lane per item) and the rest in step, with
    the share of the items those tiles hold."""
    n = lanes.reshape(len(lanes), -1).astype(np.float64)
    items, sq = n.sum(axis=1), (n * n).sum(axis=1)  # per tile: lane-items, and their lanes together summed
    total = max(items.sum(), 1.0)
    order = np.argsort(items)[::-1]
    out = {"in step": float(sq.sum() / total), "heaviest apart": []}
    for frac in fractions:
        k = max(1, int(len(order) * frac))
        top, rest = order[:k], order[k:]
        out["heaviest apart"].append({"tiles": frac, "items": float(items[top].sum() / total),
                                      "lanes per item": float((sq[rest].sum() + items[top].sum()) / total)})
    return out


def model(log) -> dict:
    """The three costs of one tile's log (lanes x evaluations x items)."""
    return {"apart": int(log.sum()), "in step": int(log.max(axis=0).sum()),
            "slowest lane": int(log.sum(axis=(1, 2)).max())}


def run(args):
    picked, log, lanes, all_items, (w, h) = costs(args.case, args.tiles, args.scale)
    rows = [{"tile": int(t), **model(log[k])} for k, t in enumerate(picked)]
    frame = frame_lanes(lanes)
    print(f"# simt_model, {args.case} at {w}x{h}: the {len(rows)} tiles with the most cell items; loop turns of "
          f"eval_cell if the warp's lanes run one after another (apart), meet at every cell item (in step), the "
          f"slowest lane")
    for row in rows:
        print(f"tile {row['tile']:6d}: apart {row['apart']:6d}, in step {row['in step']:5d}, slowest lane "
              f"{row['slowest lane']:5d} (apart / in step {row['apart'] / max(row['in step'], 1):.1f})", flush=True)
    logged = int(lanes.sum())
    print(f"over the frame ({logged} of {all_items} cell items logged): lanes per item {frame['in step']:.1f} "
          f"in step; "
          + ", ".join(f"{a['lanes per item']:.1f} with the heaviest "
                      f"{100 * a['tiles']:.1f}% of tiles apart ({100 * a['items']:.1f}% of items)"
                      for a in frame["heaviest apart"]), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"case": args.case, "size": [w, h], "rows": rows, "frame": frame,
                                               "logged items": logged, "items": all_items}, indent=1))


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
