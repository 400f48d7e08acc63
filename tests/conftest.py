"""Shared fixtures. Every test process uses one Warp kernel cache, so kernels compile once."""

import os
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
# a suite started as a background job of a non-interactive shell inherits SIGINT ignored, and so
# would every command it starts: the signal tests need Ctrl-C at its default in the children
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
os.environ.setdefault("SKELETON_BLOBS_KERNEL_CACHE", str(REPO / ".cache" / "warp"))
# bpy reads this once, at import: extension installs in the tests go to a throw-away folder
if "BLENDER_USER_RESOURCES" not in os.environ:
    import tempfile

    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="skeleton_blobs_blender_user_")

from skeleton_blobs.backend import BlobObject, Camera, Deformation, RenderSettings, Scene  # noqa: E402
from skeleton_blobs.backend.camera import look_at  # noqa: E402
from skeleton_blobs.backend.parameters import surface_radius_params  # noqa: E402


def make_scene(model="single_layer_scaled", blobs=(), camera=None, width=64, height=64, samples=1, **dfm):
    """blobs: (points, radius) or (points, radius, extra) with extra a dict of BlobObject fields."""
    scene = Scene(model=model, deformation=Deformation(**dfm), render=RenderSettings(width, height, samples))
    for n, b in enumerate(blobs):
        points, radius = b[0], b[1]
        extra = dict(b[2]) if len(b) > 2 else {}
        params = extra.pop("params", None) or surface_radius_params(model, radius, scene.deformation.iso)
        scene.objects.append(BlobObject(name=f"b{n}", points=np.atleast_2d(np.asarray(points, float)),
                                        params=params, **extra))
    scene.camera = camera or ortho_camera()
    scene.validate()  # bad test data fails here; the renderer validates what it is given
    return scene


def ortho_camera(eye=(0, -10, 0), target=(0, 0, 0), scale=6.0, up=(0, 0, 1)):
    return Camera(type="ORTHO", matrix_world=look_at(eye, target, up), ortho_scale=scale, clip_start=0.1,
                  clip_end=30.0)


def persp_camera(eye=(0, -10, 0), target=(0, 0, 0), lens=50.0, up=(0, 0, 1)):
    return Camera(type="PERSP", matrix_world=look_at(eye, target, up), lens=lens, clip_start=0.1, clip_end=50.0)


@pytest.fixture(scope="session")
def renderer():
    from skeleton_blobs.backend.renderer import Renderer

    return Renderer("cpu", notice=lambda m: None)


@pytest.fixture
def addon():
    """The package registered directly in bpy (not through the extension system), on factory settings."""
    bpy = pytest.importorskip("bpy")
    import skeleton_blobs

    bpy.ops.wm.read_factory_settings(use_empty=True)
    skeleton_blobs.register()
    yield
    skeleton_blobs.unregister()


def pytest_configure(config):
    config.addinivalue_line("markers", "blender: needs bpy (from PyPI)")
    config.addinivalue_line("markers", "cuda: needs a CUDA device")
    config.addinivalue_line("markers", "slow: a subprocess, an extension build or an ahead-of-time compile; "
                                       "tools/test.sh --fast leaves these out")


sys.path.insert(0, str(Path(__file__).parent))
