"""CPU pictures pinned bit for bit: a refactor of the backend must not move a pixel.

`tests/data/golden.npz` holds every output (colour, depth, normal, blob id) of the scenes below,
rendered on the CPU. A change that is meant to alter the picture rewrites it, in a commit of its
own that says why:

    .venv/bin/python tests/test_golden.py --write
"""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from conftest import make_scene, ortho_camera, persp_camera  # noqa: E402

GOLDEN = Path(__file__).parent / "data" / "golden.npz"
OUTPUTS = ("rgba", "depth", "normal", "object_id")


def _blobs(seed, n, lines, box):
    """test_render.random_blobs with colours, kept as a frozen copy: the golden file depends on
    its every number, so a change to the other must not move these scenes."""
    r = np.random.default_rng(seed)
    blobs = []
    for _ in range(n):
        p = r.uniform(-box, box, 3)
        if r.random() < lines:
            pts = np.array([p, p + r.normal(scale=0.8, size=3), p + r.normal(scale=0.8, size=3)])
            blobs.append((pts, r.uniform(0.25, 0.5), {"cyclic": bool(r.random() < 0.3),
                                                     "color": tuple(r.uniform(0.1, 0.9, 3))}))
        else:
            blobs.append((p, r.uniform(0.3, 0.8), {"color": tuple(r.uniform(0.1, 0.9, 3))}))
    return blobs


def scenes():
    """name -> a validated scene. Small images, every model, both camera kinds, jittered samples,
    and one scene large enough (200 skeletons) that its preparation runs on the Warp device."""
    from skeleton_blobs.backend.bench import generate_scene

    out = {}
    for model in ("dual_layer", "single_layer", "single_layer_scaled"):
        blobs = _blobs(11, 9, 0.35, 1.6)
        out[f"{model}_persp"] = make_scene(model, blobs, camera=persp_camera(eye=(3, -9, 2)), width=40, height=32,
                                           samples=4)
        out[f"{model}_ortho"] = make_scene(model, blobs, camera=ortho_camera(scale=6.5), width=37, height=29)
    out["scale_200"] = generate_scene(160, 40, 48, 27, seed=3, frame=1)
    return out


def render_all(renderer):
    return {name: renderer.render(scene) for name, scene in scenes().items()}


def test_cpu_pictures_are_bit_identical_to_the_golden_file(renderer):
    golden = np.load(GOLDEN)
    for name, res in render_all(renderer).items():
        for out in OUTPUTS:
            want = golden[f"{name}/{out}"]
            got = getattr(res, out)
            assert got.shape == want.shape, (name, out)
            assert np.array_equal(got, want), f"{name}: {out} differs in {np.sum(got != want)} values"


if __name__ == "__main__" and "--write" in sys.argv:
    import os

    os.environ.setdefault("SKELETON_BLOBS_KERNEL_CACHE", str(Path(__file__).resolve().parents[1] / ".cache" / "warp"))
    from skeleton_blobs.backend.renderer import Renderer

    data = {f"{name}/{out}": getattr(res, out) for name, res in render_all(Renderer("cpu")).items() for out in OUTPUTS}
    GOLDEN.parent.mkdir(exist_ok=True)
    np.savez_compressed(GOLDEN, **data)
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size} bytes, {len(data)} arrays)")
elif __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
