"""The extension zip installs, enables and renders in the other Blenders it supports: 4.2 LTS (the
declared minimum) and 5.0, each in an environment of its own; the main environment's 5.2 LTS runs
the whole suite, the install included (test_blender_addon.py).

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


@pytest.mark.parametrize("variable,version", [("SKELETON_BLOBS_BPY42", "4.2"), ("SKELETON_BLOBS_BPY50", "5.0")])
def test_the_extension_installs_and_renders_in(tmp_path, variable, version):
    python = os.environ.get(variable)
    if not python:
        pytest.skip(f"{variable} not set (tools/env.sh sets it)")
    pytest.importorskip("bpy")  # the build uses the main environment's Blender tool
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, str(REPO / "tools" / "build_extension.py"), "--no-wheels", "--out", str(dist)],
                   check=True, capture_output=True)
    zip_path = next(dist.glob("skeleton_blobs-*.zip"))
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"), PYTHONPATH="")
    p = subprocess.run([python, str(REPO / "tests" / "blender_version_check.py"), str(zip_path), str(tmp_path)],
                       capture_output=True, text=True, env=env, timeout=600)
    lines = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")]
    assert p.returncode == 0 and lines, p.stdout[-3000:] + p.stderr[-3000:]
    info = json.loads(lines[-1][7:])
    assert info["blender"].startswith(version)
    assert info["install"] == ["FINISHED"] and info["enabled"] and info["written"]
    ch = read_exr(str(tmp_path / "f12.exr"))
    ids = next(v for k, v in ch.items() if k.endswith("BlobID.X"))
    assert set(np.unique(ids)) == {0.0, 1.0, 2.0}
