"""prepare.device: the whole preparation on the device gives prepare()'s frame, bit for bit on the
CPU, and the same pictures; the scenes it hands back to prepare() are prepared there."""

import numpy as np
import pytest

from skeleton_blobs.backend.bench import generate_scene
from skeleton_blobs.backend.checks import SceneError
from skeleton_blobs.backend.prepare import NumpyOps, prepare
from skeleton_blobs.backend.prepare.device import DevicePrepare
from skeleton_blobs.backend.prepare.ops import DeviceOps

from conftest import make_scene, persp_camera

MODELS = ["single_layer_scaled", "single_layer", "dual_layer"]
# segments of every kind: a point, an open line, a closed line, a long line, two lines that touch
CURVES = [
    ([[0.0, 0.0, 0.0]], 0.6),
    ([[0.9, 0.0, 0.0], [1.6, 0.4, 0.0], [2.2, 0.0, 0.3]], 0.4),
    ([[0.0, 0.7, 0.0], [0.8, 0.9, 0.0], [0.5, 1.6, 0.2], [-0.2, 1.2, 0.0]], 0.35, {"cyclic": True}),
    (np.c_[np.linspace(-2, 2, 20), np.full(20, -0.7), 0.3 * np.sin(np.linspace(0, 6, 20))], 0.3),
    ([[-1.5, 0.0, 0.0], [-1.0, 0.6, 0.0]], 0.4),
    ([[-1.2, 0.5, 0.4], [-0.4, 0.5, 0.4]], 0.3),
]


def _frames_equal(a, b):
    """Every field of two prepare.Frames, exactly: (name, why) of the first that differs."""
    for name, want in vars(a).items():
        got = getattr(b, name)
        if isinstance(want, np.ndarray):
            if want.shape != got.shape or want.dtype != got.dtype or not np.array_equal(want, got):
                return name, f"{want.shape} {want.dtype} vs {got.shape} {got.dtype}"
        elif want != got:
            return name, f"{want!r} vs {got!r}"
    return None


@pytest.mark.parametrize("model", MODELS)
def test_the_device_frame_is_prepares_bit_for_bit(model):
    """Generated points and lines and every kind of curve: each field of the device's frame is the
    host's (prepare with the same device pair search), bit for bit, on the CPU."""
    scenes = [generate_scene(240, 60, 32, 32, seed=11, model=model),
              make_scene(model=model, blobs=CURVES).validate()]
    for scene in scenes:
        ops = DeviceOps("cpu")
        got = DevicePrepare(ops).frame(scene)
        assert got is not None
        want = prepare(scene, DeviceOps("cpu"))
        assert len(want.pairs) >= 0.75 * scene.num_objects  # the scenes collide
        assert _frames_equal(want, got.host()) is None


def test_the_device_frame_agrees_with_numpys_pair_search():
    """Against the numpy reference (whose distances are computed another way, to the last bit or
    so): the same pairs, neighbours and grid, the values to float64 rounding."""
    scene = generate_scene(400, 100, 32, 32, seed=2)
    want = prepare(scene, NumpyOps)
    got = DevicePrepare(DeviceOps("cpu")).frame(scene).host()
    for name in ("pairs", "obj_nbr", "nbr_obj", "obj_seg", "grid_dims", "cell_start", "cell_items"):
        assert np.array_equal(getattr(want, name), getattr(got, name)), name
    for name in ("pair_delta", "obj_bound", "nbr_par", "nbr_coef"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-6, atol=1e-12, err_msg=name)


def test_a_wide_sparse_scene_gets_the_coarser_grid_prepare_gives():
    """Blobs spread so thin that cells of 1.5 median bounds would be too many, with no empty
    stretch to cut off as a far list: the device path coarsens the cells as prepare does (the
    million-point benchmark case)."""
    rng = np.random.default_rng(3)
    scene = make_scene(blobs=[(rng.uniform(-60, 60, 3), 0.12) for _ in range(1500)]
                       + [([[0, 0, 0], [0.2, 0, 0]], 0.12), ([[0.1, 0.1, 0]], 0.12)], width=8, height=8).validate()
    got = DevicePrepare(DeviceOps("cpu")).frame(scene)
    assert got is not None
    want = prepare(scene, DeviceOps("cpu"))
    assert want.grid_cell > 1.5 * 1.25 * np.median(want.obj_bound) and len(want.pairs) >= 1
    assert _frames_equal(want, got.host()) is None


def test_an_animation_refits_the_tree_and_keeps_the_frames():
    """Frame after frame of the same skeletons the segments' BVH is refitted, not rebuilt: each
    frame is still the one a fresh preparation gives."""
    ops = DeviceOps("cpu")
    dev = DevicePrepare(ops)
    for f in range(3):
        scene = generate_scene(160, 40, 32, 32, seed=4, frame=f)
        got = dev.frame(scene).host()
        assert ops._tree[4] == f  # refits of the kept tree
        assert _frames_equal(DevicePrepare(DeviceOps("cpu")).frame(scene).host(), got) is None


def test_the_renderer_draws_the_same_picture_from_either_preparation(renderer):
    scene = generate_scene(300, 60, 96, 54, seed=6)
    pictures = []
    for device_frames in (True, False):
        renderer.tuning.device_frames = device_frames
        renderer.forget_frame()
        pictures.append(renderer.render(scene))
    renderer.tuning.device_frames = None
    a, b = pictures
    assert (a.object_id > 0).mean() > 0.1
    for name in ("rgba", "depth", "normal", "object_id"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_scenes_the_device_path_hands_back_are_prepared_on_the_host(renderer):
    """A far list, a blob with too many neighbours, values float32 cannot hold and tapered lines
    go through prepare(): the same picture, the same errors."""
    from helpers import cluster_blobs

    cam = persp_camera(eye=(0, -12, 2), lens=35)
    parked = make_scene(blobs=cluster_blobs(far=[(1e5, 0, 0)]), camera=cam, width=32, height=24).validate()
    dev = DevicePrepare(DeviceOps("cpu"))
    assert dev.frame(parked) is None  # the grid cannot span it: prepare's far list
    renderer.tuning.device_frames = True
    try:
        renderer.forget_frame()
        a = renderer.render(parked)
        renderer.tuning.device_frames = False
        renderer.forget_frame()
        b = renderer.render(parked)
        assert np.array_equal(a.object_id, b.object_id) and np.array_equal(a.depth, b.depth)
        tapered = make_scene(blobs=[([[0, 0, 0], [1, 0, 0]], 0.4, {"widths": np.array([1.0, 0.5])}),
                                    ([[0.5, 0.5, 0]], 0.4)]).validate()
        assert not DevicePrepare.takes(tapered)
        crowd = make_scene(blobs=[(np.zeros(3) + 1e-3 * k, 0.5) for k in range(1100)], width=8, height=8).validate()
        assert dev.frame(crowd) is None
        renderer.tuning.device_frames = True
        with pytest.raises(SceneError, match="collides with 1099 other blobs"):
            renderer.scene_data(crowd)
        narrow = make_scene(model="dual_layer", blobs=[(np.array([0.5 * k, 0, 0]), 0.4) for k in range(200)],
                            w=1e-14).validate()  # bulges float32 cannot hold
        assert dev.frame(narrow) is None
        with pytest.raises(SceneError, match="single precision cannot hold"):
            renderer.scene_data(narrow)
    finally:
        renderer.tuning.device_frames = None
