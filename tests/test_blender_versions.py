"""The extension zip installs, enables and renders in each Blender it supports, in a fresh process
with an empty kernel cache: 4.2 LTS (the declared minimum) and 5.0, each in an environment of its
own, and the main environment's 5.2 LTS (which also runs the whole suite). The zip ships the CPU
kernels, so that first F12 compiles nothing.

tools/env.sh sets SKELETON_BLOBS_BPY42 and SKELETON_BLOBS_BPY50 to their Pythons (the zip is built
without the large wheels, since those environments have warp-lang and OpenEXR already)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skeleton_blobs.backend.output import read_exr

REPO = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.blender, pytest.mark.slow]


@pytest.fixture(scope="module")
def zip_path(tmp_path_factory):
    pytest.importorskip("bpy")  # the build uses the main environment's Blender tool
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, str(REPO / "tools" / "build_extension.py"), "--no-wheels", "--kernels", "cpu",
                    "--out", str(dist)], check=True, capture_output=True)
    return next(dist.glob("skeleton_blobs-*.zip"))


@pytest.mark.parametrize("variable,version", [("SKELETON_BLOBS_BPY42", "4.2"), ("SKELETON_BLOBS_BPY50", "5.0"),
                                              (None, "5.2")])
def test_the_extension_installs_and_renders_in(tmp_path, zip_path, variable, version):
    python = os.environ.get(variable) if variable else sys.executable
    if not python:
        pytest.skip(f"{variable} not set (tools/env.sh sets it)")
    # a fresh user folder and no cache override: the add-on's own kernel cache, empty
    env = {k: v for k, v in os.environ.items()
           if k not in ("SKELETON_BLOBS_KERNEL_CACHE", "WARP_CACHE_PATH", "SKELETON_BLOBS_PREBUILT")}
    env.update(BLENDER_USER_RESOURCES=str(tmp_path / "user"), PYTHONPATH="")
    p = subprocess.run([python, str(REPO / "tests" / "blender_version_check.py"), str(zip_path), str(tmp_path)],
                       capture_output=True, text=True, env=env, timeout=600)
    lines = [line for line in p.stdout.splitlines() if line.startswith("RESULT ")]
    assert p.returncode == 0 and lines, p.stdout[-3000:] + p.stderr[-3000:]
    info = json.loads(lines[-1][7:])
    assert info["blender"].startswith(version)
    assert info["install"] == ["FINISHED"] and info["enabled"] and info["written"]
    # the shipped kernels (the renderer's three modules and more), no compile
    assert info["compiled"] == 0 and info["seeded"] >= 3
    ch = read_exr(str(tmp_path / "f12.exr"))
    ids = next(v for k, v in ch.items() if k.endswith("BlobID.X"))
    assert set(np.unique(ids)) == {0.0, 1.0, 2.0}
    # the scene's meshes beside the blobs, read through this Blender's mesh API, one of them textured
    assert info["written_meshes"] and info["program"] == 0 and info["unread"] == [], info
    ch = read_exr(str(tmp_path / "f12_meshes.exr"))
    index = next(v for k, v in ch.items() if k.endswith(("IndexOB.X", "Object Index.X")))
    assert {5.0, 6.0, 7.0} <= set(np.unique(index).tolist())
