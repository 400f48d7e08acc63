"""Kernel time against the grid's cell width (prepare.CELL_BOUNDS, in median bounds rho+).

    python tools/cell_sweep.py [--device cuda] [--widths 1,1.5,2,3]

The issue's four target cases, each prepared with every cell width and timed as tools/gpu_tune.py
times a frame (CUDA events, median of 15), with the pixels whose object or depth differs from
the default width's picture (the lattice is the same, so none should).
"""

import argparse
import sys
from pathlib import Path

from skeleton_blobs.backend import prepare
from skeleton_blobs.backend.bench import generate_scene
from skeleton_blobs.backend.camera import camera_matrices
from skeleton_blobs.backend.renderer import Renderer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gpu_tune import CASES, _differing, kernel_ms  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--widths", default="1,1.5,2,3")
    args = ap.parse_args(argv)
    r = Renderer(args.device)
    default = prepare.CELL_BOUNDS
    print(f"# cell_sweep on {r.wp.get_device(r.device).name}: kernel ms per cell width (median bounds)", flush=True)
    for name, p, lines, w, h in CASES:
        scene = generate_scene(p, lines, w, h, seed=p * 131 + lines)
        cd = r.camera_data(camera_matrices(scene.camera, w, h), w, h)
        row, ref = [], None
        widths = [float(x) for x in args.widths.split(",") if x]
        for width in [default] + [x for x in widths if x != default]:
            prepare.CELL_BOUNDS = width
            sd = r.upload(r.prepare(scene))
            ms = kernel_ms(r, sd, cd)[0]
            pic = r.read_back(r.launch(sd, cd, 1), w, h)
            if ref is None:
                ref = pic
            row.append(f"{width:g}: {ms:.3f} ms ({_differing(pic, ref)} differ)")
        prepare.CELL_BOUNDS = default
        print(f"{name:<13}" + "  ".join(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
