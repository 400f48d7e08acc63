"""The declared minimum holds: the extension installs and renders in bpy 4.2 LTS.

tools/test.sh sets SKELETON_BLOBS_BPY42 to a Python with bpy 4.2.0 (built without the large
wheels, since that environment has warp-lang and OpenEXR already)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skeleton_blobs.backend.output import read_exr

REPO = Path(__file__).resolve().parents[1]
PY42 = os.environ.get("SKELETON_BLOBS_BPY42")

pytestmark = [pytest.mark.blender, pytest.mark.slow,
              pytest.mark.skipif(not PY42, reason="SKELETON_BLOBS_BPY42 not set (tools/test.sh sets it)")]


def test_installs_and_renders_in_blender_4_2(tmp_path):
    pytest.importorskip("bpy")  # the build uses the main environment's Blender tool
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, str(REPO / "tools" / "build_extension.py"), "--no-wheels", "--out", str(dist)],
                   check=True, capture_output=True)
    zip_path = next(dist.glob("skeleton_blobs-*.zip"))
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"), PYTHONPATH="")
    p = subprocess.run([PY42, str(REPO / "tests" / "blender42_check.py"), str(zip_path), str(tmp_path)],
                       capture_output=True, text=True, env=env, timeout=600)
    lines = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")]
    assert p.returncode == 0 and lines, p.stdout[-3000:] + p.stderr[-3000:]
    info = json.loads(lines[-1][7:])
    assert info["blender"].startswith("4.2")
    assert info["install"] == ["FINISHED"] and info["enabled"] and info["written"]
    ch = read_exr(str(tmp_path / "f12.exr"))
    ids = next(v for k, v in ch.items() if k.endswith("BlobID.X"))
    assert set(np.unique(ids)) == {0.0, 1.0, 2.0}
