"""Bake Dynamics in Blender (addon/dynamics.py, docs/math.md section 13): the operator writes the
active blobs' keyframes, which F12 renders; re-baking replaces only those keys; Clear Dynamics
removes them; the headless `simulate` command writes the same animation into a new .blend."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from conftest import REPO  # noqa: E402
from helpers_blender import add_camera, new_curve, new_empty  # noqa: E402

pytestmark = pytest.mark.blender


def drop_scene(frames=36):
    """A passive blob, an active one dropped on it from above, and the scene's range."""
    scene = bpy.context.scene
    scene.skeleton_blobs.device = "CPU"
    scene.frame_start, scene.frame_end = 1, frames
    base = new_empty("Base", (0, 0, 0), 0.5)
    ball = new_empty("Ball", (0, 0, 1.6), 0.4)
    base.skeleton_blob.body = "PASSIVE"
    ball.skeleton_blob.body = "ACTIVE"
    ball.skeleton_blob.restitution = 0.2
    return scene, base, ball


def keys(ob, path="location", index=2):
    from skeleton_blobs.addon.dynamics import _existing_fcurve

    fc = _existing_fcurve(ob, path, index)
    if fc is None:
        return np.zeros((0, 2))
    co = np.zeros(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def test_bake_writes_keys_that_rest_the_ball_on_the_base_and_f12_renders_them(addon, tmp_path):
    scene, base, ball = drop_scene()
    assert "UNDO" in bpy.types.SKELETON_BLOBS_OT_bake_dynamics.bl_options
    assert bpy.ops.skeleton_blobs.bake_dynamics() == {"FINISHED"}
    z = keys(ball)
    assert np.array_equal(z[:, 0], np.arange(1, 37)) and z[0, 1] == pytest.approx(1.6)
    assert z[-1, 1] == pytest.approx(0.9, rel=0.05)  # at rest on the base, the surfaces touching
    assert len(keys(base)) == 0  # a passive blob gets no keys
    scene.frame_set(36)
    assert ball.matrix_world.translation.z == pytest.approx(z[-1, 1], abs=1e-5)
    # F12 of the baked frame: the ball on the base, in the picture
    add_camera(loc=(0, -8, 0.5), rot=(math.pi / 2, 0, 0), ortho=4.0)
    scene.render.engine = "SKELETON_BLOBS"
    scene.render.resolution_x = scene.render.resolution_y = 48
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    settings = scene.render.image_settings
    settings.file_format, settings.color_mode = "PNG", "RGBA"
    scene.render.filepath = str(tmp_path / "baked.png")
    bpy.ops.render.render(write_still=True)
    from PIL import Image

    alpha = np.asarray(Image.open(tmp_path / "baked.png"), np.float32)[..., 3] / 255.0
    rows = np.flatnonzero(alpha.max(axis=1) > 0.5)  # image rows, top down: 4 units over 48 px
    top = 0.5 + 2.0 - rows.min() * 4.0 / 48  # the highest covered row's height
    assert top == pytest.approx(0.9 + 0.4, abs=0.15)


def test_rebake_replaces_only_the_baked_keys_and_clear_removes_them(addon):
    scene, base, ball = drop_scene(24)
    ball.location = (0, 0, 1.6)
    ball.keyframe_insert("location", frame=100)  # a key of the artist's, outside the range
    assert bpy.ops.skeleton_blobs.bake_dynamics() == {"FINISHED"}
    first = keys(ball)
    assert len(first) == 25 and first[-1, 0] == 100
    ball.skeleton_blob.restitution = 0.9
    assert bpy.ops.skeleton_blobs.bake_dynamics() == {"FINISHED"}
    again = keys(ball)
    assert len(again) == 25 and again[-1, 0] == 100  # replaced, not added; the artist's key kept
    assert not np.allclose(again[:24, 1], first[:24, 1])  # a bouncier ball
    assert bpy.ops.skeleton_blobs.clear_dynamics() == {"FINISHED"}
    assert keys(ball)[:, 0].tolist() == [100.0]


def test_a_line_blob_is_pushed_and_turned(addon):
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 24
    scene.use_gravity = False
    rod = new_curve("Rod", "POLY", [(-1, 0, 0), (1, 0, 0)], 0.3)
    puck = new_empty("Puck", (0.8, -1.5, 0), 0.3)
    rod.skeleton_blob.body = puck.skeleton_blob.body = "ACTIVE"
    rod.skeleton_blob.friction = puck.skeleton_blob.friction = 0.0
    puck.skeleton_blob.initial_velocity = (0, 3, 0)
    assert bpy.ops.skeleton_blobs.bake_dynamics() == {"FINISHED"}
    scene.frame_set(24)
    assert rod.location.y > 0.1 and abs(rod.rotation_euler.z) > 0.05


def test_no_active_blob_is_a_clear_error(addon):
    drop_scene()
    bpy.data.objects["Ball"].skeleton_blob.body = "PASSIVE"
    with pytest.raises(RuntimeError, match="no blob has an Active body"):
        bpy.ops.skeleton_blobs.bake_dynamics()


@pytest.mark.slow
def test_the_headless_simulate_command_writes_the_same_animation(addon, tmp_path):
    scene, base, ball = drop_scene(24)
    src = tmp_path / "drop.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    out = tmp_path / "baked.blend"
    run = subprocess.run([sys.executable, "-m", "skeleton_blobs", "simulate", str(src), "--out", str(out)],
                         cwd=str(REPO.parent), capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(REPO.parent)})
    assert run.returncode == 0, run.stderr[-2000:]
    assert "baked 1 blob over frames 1-24" in run.stdout
    assert bpy.ops.skeleton_blobs.bake_dynamics() == {"FINISHED"}
    here = keys(bpy.data.objects["Ball"])
    bpy.ops.wm.open_mainfile(filepath=str(out))
    there = keys(bpy.data.objects["Ball"])
    assert np.allclose(here, there, atol=1e-6)
    # the command refuses to overwrite its input
    bad = subprocess.run([sys.executable, "-m", "skeleton_blobs", "simulate", str(src), "--out", str(src)],
                         cwd=str(REPO.parent), capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(REPO.parent)})
    assert bad.returncode == 2 and "scene file itself" in bad.stderr


def test_a_jiggling_blob_overshoots_its_own_keys_and_rebakes_against_them(addon):
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 48
    blob = new_empty("Jelly", (0, 0, 0), 0.4)
    blob.skeleton_blob.body = "ACTIVE"
    blob.skeleton_blob.jiggle, blob.skeleton_blob.jiggle_damping = 2.0, 0.2
    blob.keyframe_insert("location", frame=1)
    blob.location.x = 2.0
    blob.keyframe_insert("location", frame=6)  # a quick move the spring lags and overshoots
    assert bpy.ops.skeleton_blobs.bake_dynamics() == {"FINISHED"}
    x = keys(blob, index=0)
    assert len(x) == 48 and x[:, 1].max() > 2.2 and x[-1, 1] == pytest.approx(2.0, abs=0.05)
    assert keys(blob, index=2)[:, 1].min() > -1e-3  # the spring holds it up: no gravity sag
    kept = blob.skeleton_blob.keyed_action
    assert kept is not None and kept.use_fake_user
    assert bpy.ops.skeleton_blobs.bake_dynamics() == {"FINISHED"}  # again: against its own keys
    assert np.allclose(keys(blob, index=0), x, atol=1e-5)
    assert bpy.ops.skeleton_blobs.clear_dynamics() == {"FINISHED"}
    assert blob.skeleton_blob.keyed_action is None and len(keys(blob, index=0)) == 2
