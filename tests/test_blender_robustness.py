"""The .blend path and the add-on under bad input: no crash, no traceback, one line and exit 2 on
the command line, a report in Blender, and every earlier output as it was."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

bpy = pytest.importorskip("bpy")

from skeleton_blobs.addon.headless import STAGING  # noqa: E402

from conftest import REPO  # noqa: E402
from helpers_blender import add_camera, new_empty, setup_two_blobs  # noqa: E402

pytestmark = pytest.mark.blender


def cli(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, "-m", "skeleton_blobs", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, cwd=cwd, timeout=600)


def one_line_refusal(p, needle):
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr[-3000:]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in p.stderr, p.stderr[-3000:]
    assert needle in lines[0], lines[0]


def save_scene(tmp_path, name, build):
    """A .blend of setup_two_blobs, changed by build(scene), rendered by the engine on the CPU."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = setup_two_blobs()
    scene.render.engine = "SKELETON_BLOBS"
    scene.frame_start, scene.frame_end = 1, 4
    build(scene)
    path = tmp_path / f"{name}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def old_frames(out, names=("frame_0001.exr", "frame_0001.png", "frame_0002.exr")):
    out.mkdir(exist_ok=True)
    for n in names:
        (out / n).write_bytes(b"old " + n.encode())
    return {n: (out / n).read_bytes() for n in names}


def unchanged(out, before):
    assert {n: (out / n).read_bytes() for n in before} == before
    assert sorted(os.listdir(out)) == sorted(before), os.listdir(out)  # nothing new, no staging left


def fail_at_frame_3(scene):
    b = bpy.data.objects["B"]
    b.skeleton_blob.radius = 1.0
    b.skeleton_blob.keyframe_insert("radius", frame=2)
    b.skeleton_blob.radius = 1e-4  # frame 3: 1e-4 beside a radius of 1: the marching step is refused
    b.skeleton_blob.keyframe_insert("radius", frame=3)

@pytest.mark.slow
def test_a_range_that_fails_at_frame_3_replaces_nothing(addon, tmp_path):
    path = save_scene(tmp_path, "fail3", fail_at_frame_3)
    out = tmp_path / "out"
    before = old_frames(out)
    p = cli("render", path, "--out", out, "--device", "cpu", "--png")
    one_line_refusal(p, "steps across")
    unchanged(out, before)
    # the same range without the failure writes every frame, over the old ones, with the umask's mode
    good = save_scene(tmp_path, "good", lambda s: None)
    old_mask = os.umask(0o022)
    try:
        p = cli("render", good, "--out", out, "--device", "cpu", "--png")
    finally:
        os.umask(old_mask)
    assert p.returncode == 0, p.stderr[-2000:]
    assert sorted(os.listdir(out)) == [f"frame_000{i}.{e}" for i in range(1, 5) for e in ("exr", "png")]
    assert (out / "frame_0001.exr").read_bytes() != before["frame_0001.exr"]
    assert {oct(os.stat(out / f).st_mode & 0o777) for f in os.listdir(out)} == {oct(0o644)}


@pytest.mark.slow
@pytest.mark.parametrize("case,build,needle", [
    ("zero_scale_camera", lambda s: setattr(s.camera, "scale", (0, 0, 0)), "singular"),
    ("nan_camera", lambda s: setattr(s.camera, "location", (math.nan, 0, 0)), "camera.matrix_world"),
    ("over_the_limit", lambda s: (setattr(s.render, "resolution_x", 20000), setattr(s.render, "resolution_y", 20000)),
     "Resolution X: must be between 1 and 16384"),  # the panel's name for render.width
])
def test_engine_errors_give_one_line_and_exit_2(addon, tmp_path, case, build, needle):
    path = save_scene(tmp_path, case, build)
    out = tmp_path / "out"
    before = old_frames(out)
    one_line_refusal(cli("render", path, "--out", out, "--device", "cpu", "--frames", "1-2"), needle)
    unchanged(out, before)


@pytest.mark.slow
@pytest.mark.parametrize("args,needle", [
    (["--width", "100000"], "--width: must be between 1 and 16384"),
    (["--width", "-5"], "--width: must be between 1 and"),
    (["--width", "2"], "--width: a .blend renders from 4 to"),
    (["--frames", "2000000-2000001"], "--frames: Blender's frames go from 0 to 1048574"),
    (["--frames", "12345678901234567890"], "--frames: expected A-B or A"),
    (["--device", "cuda:abc"], "--device: expected auto, cpu, cuda or cuda:N"),
    (["--device", "cuda:1"], "--device: a .blend renders on auto, cpu or cuda"),
    (["--samples", "4"], "--samples: set the samples in the .blend"),
])
def test_bad_arguments_for_a_blend_write_nothing(tmp_path, args, needle):
    out = tmp_path / "out"
    before = old_frames(out)
    one_line_refusal(cli("render", REPO / "sample_scenes" / "two_points.blend", "--out", out, *args), needle)
    unchanged(out, before)

@pytest.mark.slow
def test_out_must_be_a_folder_and_not_the_scene(tmp_path):
    scene = tmp_path / "copy.blend"
    scene.write_bytes((REPO / "sample_scenes" / "two_points.blend").read_bytes())
    one_line_refusal(cli("render", scene, "--out", scene), "is a file; a .blend renders into a folder")
    assert scene.read_bytes() == (REPO / "sample_scenes" / "two_points.blend").read_bytes()
    under = tmp_path / "copy.blend" / "frames"
    one_line_refusal(cli("render", scene, "--out", under), "is not a folder")

@pytest.mark.slow
def test_ctrl_c_during_an_animation_keeps_every_old_frame(addon, tmp_path):
    def slow(scene):
        scene.render.resolution_x, scene.render.resolution_y = 480, 300
        scene.skeleton_blobs.samples = 16
        scene.frame_end = 60

    path = save_scene(tmp_path, "slow", slow)
    out = tmp_path / "out"
    before = old_frames(out)
    p = subprocess.Popen([sys.executable, "-m", "skeleton_blobs", "render", str(path), "--out", str(out),
                          "--device", "cpu"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    staged = []
    while time.time() < deadline and not staged:  # wait until a frame is written (into the staging folder)
        time.sleep(0.2)
        staged = [f for d in os.listdir(out) if d.startswith(STAGING)
                  for f in os.listdir(out / d)] if out.exists() else []
    assert staged, "no frame was rendered"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=240)
    assert p.returncode == 130, err[-3000:]
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "interrupted: no output was replaced"
    unchanged(out, before)

@pytest.mark.slow
def test_a_kernel_cache_that_cannot_be_made_falls_back_with_a_message(tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder would go")
    out = tmp_path / "out"
    p = cli("render", REPO / "sample_scenes" / "two_points.blend", "--out", out, "--frames", "12", "--device", "cpu",
            "--width", "32", "--height", "18", env={"XDG_CACHE_HOME": str(blocker / "cache"),
                                                    "SKELETON_BLOBS_KERNEL_CACHE": "", "WARP_CACHE_PATH": ""})
    assert p.returncode == 0, p.stderr[-3000:]
    said = p.stdout + p.stderr  # the engine's warning goes through Blender's reports (stdout headless)
    assert "the kernel cache" in said and "cannot be written" in said
    assert os.listdir(out) == ["frame_0012.exr"]


def test_any_engine_exception_ends_the_result_and_is_reported(addon, tmp_path, monkeypatch):
    """Not only SceneError: whatever goes wrong after the result began, the result is ended (an
    unended one takes Blender down) and the render fails with the error's text."""
    from skeleton_blobs.addon import runtime

    scene = setup_two_blobs()
    scene.render.engine = "SKELETON_BLOBS"
    scene.render.filepath = str(tmp_path / "x.png")

    def broken(*a, **k):
        raise PermissionError(13, "Permission denied", "/nonexistent/.cache")

    monkeypatch.setattr(runtime, "get_renderer", broken)
    with pytest.raises(RuntimeError, match="Skeleton Blobs: PermissionError"):
        bpy.ops.render.render(write_still=True)
    assert not (tmp_path / "x.png").exists()
    monkeypatch.undo()
    bpy.ops.render.render(write_still=True)  # and the next render works
    assert (tmp_path / "x.png").exists()

def test_a_compositor_output_outside_out_is_named(addon, tmp_path, capsys):
    from skeleton_blobs.addon.headless import _warn_outputs_outside

    scene = setup_two_blobs()
    if hasattr(scene, "compositing_node_group"):  # Blender 5.0
        tree = bpy.data.node_groups.new("comp", "CompositorNodeTree")
        scene.compositing_node_group = tree
    else:
        scene.use_nodes = True
        tree = scene.node_tree
    node = tree.nodes.new("CompositorNodeOutputFile")
    node.name = "Beauty"
    inside = tmp_path / "out" / "extra"
    for target, warned in ((tmp_path / "elsewhere", True), (inside, False)):
        setattr(node, "base_path" if hasattr(node, "base_path") else "directory", str(target))
        _warn_outputs_outside(scene, str(tmp_path / "out"))
        err = capsys.readouterr().err
        assert ("warning: the compositor's File Output node 'Beauty' writes to " + str(target) in err) == warned, err


# --- the add-on ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("folder", ["under_a_file", "no_permission"])
def test_turntable_into_a_folder_it_cannot_write(addon, tmp_path, folder):
    setup_two_blobs()
    if folder == "under_a_file":
        (tmp_path / "file").write_text("x")
        target = tmp_path / "file" / "turntable"
    else:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        target = locked / "turntable"
        if os.access(locked, os.W_OK):  # root writes anywhere: nothing to refuse
            pytest.skip("permissions do not bind this user")
    with pytest.raises(RuntimeError, match="cannot write the turntable"):  # an ERROR report, the operator cancelled
        bpy.ops.skeleton_blobs.turntable(directory=str(target), frames=2)
    assert not target.exists()


def test_python_edits_reach_update_image_and_export(addon, tmp_path):
    from skeleton_blobs.backend.sceneio import load_scene

    setup_two_blobs()
    path = tmp_path / "a.json"
    assert bpy.ops.skeleton_blobs.export_json(filepath=str(path)) == {"FINISHED"}
    bpy.data.objects["A"].skeleton_blob.radius = 0.4  # a script's edit: no depsgraph update follows
    assert bpy.ops.skeleton_blobs.export_json(filepath=str(path)) == {"FINISHED"}
    assert load_scene(str(path)).rho[0] == pytest.approx(0.4)
    assert bpy.ops.skeleton_blobs.update_image() == {"FINISHED"}
    img = bpy.data.images["Skeleton Blobs"]
    small = sum(1 for a in list(img.pixels)[3::4] if a > 0)
    bpy.data.objects["A"].skeleton_blob.radius = 1.0
    assert bpy.ops.skeleton_blobs.update_image() == {"FINISHED"}
    assert sum(1 for a in list(img.pixels)[3::4] if a > 0) > small


def test_export_and_image_leave_out_what_a_render_leaves_out(addon, tmp_path):
    from skeleton_blobs.backend.sceneio import load_scene

    setup_two_blobs()
    bpy.data.objects["B"].hide_render = True
    coll = bpy.data.collections.new("hidden")
    bpy.context.scene.collection.children.link(coll)
    coll.hide_render = True
    c = new_empty("C", (0, 0, 2), 0.5)
    bpy.context.scene.collection.objects.unlink(c)
    coll.objects.link(c)
    path = tmp_path / "a.json"
    assert bpy.ops.skeleton_blobs.export_json(filepath=str(path)) == {"FINISHED"}
    assert json.loads(path.read_text())["objects"][0]["name"] == "A" and load_scene(str(path)).num_objects == 1
    from skeleton_blobs.addon.live import image

    assert image.image_scene(bpy.context.evaluated_depsgraph_get()).names == ("A",)
    # the viewport still shows every visible blob
    from skeleton_blobs.addon import gather

    dg = bpy.context.evaluated_depsgraph_get()
    model, dfm = gather.scene_settings_snapshot(bpy.context.scene)
    assert sorted(o.name for o in gather.gather_objects(dg, model, dfm)) == ["A", "B", "C"]


def test_a_nan_overlay_resolution_is_drawn_at_full(addon):
    from skeleton_blobs.addon.live import overlay

    assert overlay.scaled_size(200, 100, float("nan")) == (200, 100)
    assert overlay.scaled_size(200, 100, float("inf")) == (200, 100)
    assert overlay.scaled_size(200, 100, 0.5) == (100, 50)
    assert overlay.factor(float("nan"), 0.0) == 0.0


@pytest.mark.parametrize("scale,said", [(1e20, "has too large a scale and is skipped"),
                                        (float("inf"), "and is skipped"), (0.0, "has zero scale and is skipped")])
def test_an_empty_of_extreme_scale_is_skipped_with_the_usual_warning(addon, scale, said):
    from skeleton_blobs.addon import gather

    new_empty("odd", (0, 0, 0), 1.0, scale=scale)
    new_empty("fine", (3, 0, 0), 1.0)
    msgs = []
    dg = bpy.context.evaluated_depsgraph_get()
    model, dfm = gather.scene_settings_snapshot(bpy.context.scene)
    objs = gather.gather_objects(dg, model, dfm, report=lambda t, m: msgs.append(m))
    assert [o.name for o in objs] == ["fine"]
    assert len(msgs) == 1 and msgs[0].startswith("Skeleton Blobs: odd ") and msgs[0].endswith(said), msgs


def test_a_python_edit_of_a_blob_reaches_the_depsgraph_and_export(addon, tmp_path):
    """ob.skeleton_blob.radius = 0.3 from a script: the evaluated object (what the overlay, the
    Image and the Live Mesh read) and Export both see it, as F12 does."""
    from skeleton_blobs.addon import gather
    from skeleton_blobs.backend.parameters import surface_radius_params

    ob = new_empty("E", (0, 0, 0), 1.0)
    add_camera()
    scene = bpy.context.scene
    dg = bpy.context.evaluated_depsgraph_get()
    assert ob.evaluated_get(dg).skeleton_blob.radius == pytest.approx(1.0)
    ob.skeleton_blob.radius = 0.3
    dg = bpy.context.evaluated_depsgraph_get()
    assert ob.evaluated_get(dg).skeleton_blob.radius == pytest.approx(0.3)
    model, dfm = gather.scene_settings_snapshot(scene)
    want = surface_radius_params(model, 0.3, dfm.iso)["width"]
    assert gather.gather_objects(dg, model, dfm)[0].params["width"] == pytest.approx(want, rel=1e-6)
    ob.skeleton_blob.radius = 0.5
    path = tmp_path / "scene.json"
    assert bpy.ops.skeleton_blobs.export_json(filepath=str(path)) == {"FINISHED"}
    width = json.loads(path.read_text())["objects"][0]["params"]["width"]
    assert width == pytest.approx(surface_radius_params(model, 0.5, dfm.iso)["width"], rel=1e-6)


def test_a_library_overrides_blob_edit_survives_save_and_reload(addon, tmp_path):
    """A character linked from a library and overridden: its blob's settings can be edited on
    the override (and keyed there), and the edit is what the saved file reloads."""
    lib = tmp_path / "character.blend"
    col = bpy.data.collections.new("Character")
    bpy.context.scene.collection.children.link(col)
    ob = bpy.data.objects.new("Arm", None)
    col.objects.link(ob)
    ob.skeleton_blob.enabled, ob.skeleton_blob.radius = True, 0.5
    bpy.ops.wm.save_as_mainfile(filepath=str(lib))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(str(lib), link=True) as (src, dst):
        dst.collections = ["Character"]
    linked = dst.collections[0]
    scene = bpy.context.scene
    instancer = bpy.data.objects.new("Character", None)
    instancer.instance_type, instancer.instance_collection = "COLLECTION", linked
    scene.collection.objects.link(instancer)
    override = linked.override_hierarchy_create(scene, bpy.context.view_layer, reference=instancer)
    arm = next(o for o in override.all_objects if o.name.startswith("Arm"))
    assert arm.override_library is not None and arm.library is None
    arm.skeleton_blob.radius = 0.8
    arm.skeleton_blob.keyframe_insert("stiffness", frame=1)
    path = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    arm = next(o for o in bpy.data.objects if o.name.startswith("Arm") and o.override_library is not None)
    assert arm.skeleton_blob.radius == pytest.approx(0.8)
    assert arm.skeleton_blob.enabled
