"""CPU and CUDA draw the same picture (skips cleanly where there is no CUDA device)."""

import numpy as np
import pytest

from skeleton_blobs.backend.renderer import Renderer, cuda_available
from conftest import make_scene, ortho_camera, persp_camera
from test_render import compare_images, random_blobs

pytestmark = [pytest.mark.cuda, pytest.mark.skipif(not cuda_available(), reason="no CUDA device")]


@pytest.fixture(scope="module")
def gpu():
    return Renderer("cuda")


@pytest.mark.parametrize("model", ["dual_layer", "single_layer", "single_layer_scaled"])
@pytest.mark.parametrize("seed", [31, 32, 33])
def test_cpu_and_cuda_agree(renderer, gpu, model, seed):
    cam = persp_camera(eye=(4, -9, 3), lens=40) if seed % 2 else ortho_camera(eye=(-3, -9, 4), scale=7.0)
    scene = make_scene(model, random_blobs(seed, n=16, box=1.8), camera=cam, width=160, height=120, samples=2)
    a, b = renderer.render(scene), gpu.render(scene)
    iou, owner, depth = compare_images(b, a)
    assert iou >= 0.999 and owner >= 0.999 and depth <= 1e-4, (iou, owner, depth)
    both = (a.object_id > 0) & (b.object_id > 0)
    assert np.median(np.abs(a.rgba - b.rgba)) < 1e-3
    assert b.device.startswith("cuda")
