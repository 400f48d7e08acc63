"""The preflight: exit 0 on a working set-up, non-zero when a render here would not be ours."""

import os
import subprocess
import sys

import pytest

from conftest import REPO

pytestmark = pytest.mark.blender


def doctor(*args, env=None):
    return subprocess.run([sys.executable, "-m", "skeleton_blobs", "doctor", *map(str, args)], capture_output=True,
                          text=True, env={**os.environ, **(env or {})}, timeout=600)


@pytest.mark.slow
def test_a_working_set_up_is_ready():
    p = doctor("--blend", REPO / "sample_scenes" / "two_points.blend", "--device", "cpu")
    assert p.returncode == 0, p.stdout + p.stderr
    out = p.stdout
    assert "ok    engine: Skeleton Blobs" in out and "ok    kernels:" in out and out.strip().endswith("result: ready")


@pytest.mark.slow
def test_a_file_saved_with_another_engine_would_not_be_ours(tmp_path):
    script = ("import bpy; bpy.ops.wm.open_mainfile(filepath=%r); "
              "bpy.context.scene.render.engine = 'BLENDER_WORKBENCH'; "
              "bpy.ops.wm.save_as_mainfile(filepath=%r)" % (str(REPO / "sample_scenes" / "two_points.blend"),
                                                              str(tmp_path / "other.blend")))
    subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, timeout=300)
    p = doctor("--blend", tmp_path / "other.blend", "--device", "cpu")
    assert p.returncode == 1, p.stdout + p.stderr
    assert "FAIL  engine: the scene 'Scene' renders with BLENDER_WORKBENCH, not Skeleton Blobs" in p.stdout


def test_a_broken_device_setting_is_refused(capsys):
    from skeleton_blobs.cli import main

    assert main(["doctor", "--device", "cuda:abc"]) == 2
    assert "--device: expected auto, cpu, cuda or cuda:N" in capsys.readouterr().err


@pytest.mark.slow
def test_in_blender_without_the_extension_the_check_fails_and_with_it_passes(tmp_path):
    """A worker's `blender -b file.blend --python-exit-code 2 --python-expr ...` (here: bpy from
    PyPI, the add-on registered or not) exits non-zero where the extension is missing."""
    check = "import bpy; bpy.ops.wm.open_mainfile(filepath=%r); bpy.ops.skeleton_blobs.doctor()" % str(
        REPO / "sample_scenes" / "two_points.blend")
    without = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=300,
                             cwd=tmp_path, env={**os.environ, "PYTHONPATH": ""})
    assert without.returncode != 0 and "skeleton_blobs" in without.stderr
    with_it = subprocess.run([sys.executable, "-c", "import skeleton_blobs; skeleton_blobs.register(); " + check],
                             capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert with_it.returncode == 0, with_it.stdout[-2000:] + with_it.stderr[-2000:]
    assert "ok    engine: Skeleton Blobs" in with_it.stdout
