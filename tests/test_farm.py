"""Past one machine: the Flamenco job type (flamenco/skeleton_blobs_render.js, compiled with node
against stand-ins for Flamenco's job-compiler API) and rendering over a local Ray cluster (farm.py)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from skeleton_blobs.addon.headless import STAGING
from skeleton_blobs.backend.output import read_exr

from conftest import REPO

pytestmark = pytest.mark.slow
NODE = shutil.which("node")
JOB_TYPE = REPO / "flamenco" / "skeleton_blobs_render.js"
SCENE = REPO / "sample_scenes" / "two_points.blend"


def compile_job(tmp_path, **settings):
    if NODE is None:
        pytest.skip("node is not installed")
    job = {"settings": {"frames": "1-240", "chunk_size": 24, "device": "CPU", "render_output_root": "/render",
                        "add_path_components": 0, "render_output_path": "/render/shot/{timestamp}/frame_######",
                        "blendfile": str(SCENE), **settings}, "created": "2026-12-19T10:00:00Z"}
    (tmp_path / "job.json").write_text(json.dumps(job))
    p = subprocess.run([NODE, str(REPO / "tests" / "flamenco" / "harness.js"), str(JOB_TYPE),
                        str(tmp_path / "job.json")],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def expr_of(task):
    args = task["commands"][0]["parameters"]["args"]
    return args[args.index("--python-expr") + 1]


def test_flamenco_job_compiles_into_preflight_chunks_and_a_frame_check(tmp_path):
    job = compile_job(tmp_path)
    assert job["job_type"]["label"] == "Skeleton Blobs Render"
    names = [t["name"] for t in job["tasks"]]
    assert names[0] == "preflight" and names[-1] == "check-frames"
    renders = job["tasks"][1:-1]
    assert [t["name"] for t in renders] == [f"render-{a}-{a + 23}" for a in range(1, 241, 24)]
    for t in renders:
        cmd = t["commands"][0]
        assert cmd["name"] == "blender-render" and t["dependencies"] == ["preflight"]
        args = cmd["parameters"]["args"]
        assert args[:2] == ["--python-exit-code", "2"] and "bpy.ops.skeleton_blobs.doctor()" in expr_of(t)
        assert args[-2] == "--render-frame" and ".." in args[-1]
        assert args[args.index("--render-output") + 1] == "/render/shot/20261219T100000/frame_######"
        assert 's.skeleton_blobs.device = "CPU"' in expr_of(t) and "OPEN_EXR_MULTILAYER" in expr_of(t)
    assert job["tasks"][-1]["dependencies"] == [t["name"] for t in renders]
    odd = compile_job(tmp_path, frames="1-10, 20", chunk_size=4, device="SCENE")
    assert [t["name"] for t in odd["tasks"][1:-1]] == ["render-1-4", "render-5-8", "render-9-10,20"]
    assert "skeleton_blobs.device" not in expr_of(odd["tasks"][1])


def test_flamenco_preflight_fails_without_the_extension_and_passes_with_it(tmp_path):
    job = compile_job(tmp_path)
    expr = expr_of(job["tasks"][0])
    run = lambda *extra: subprocess.run([sys.executable, str(REPO / "tests" / "flamenco" / "blender.py"), *extra,  # noqa: E731
                                         str(SCENE), expr], capture_output=True, text=True, cwd=tmp_path)
    without = run()
    assert without.returncode == 2 and "skeleton_blobs" in without.stderr
    with_it = run("--with-addon")
    assert with_it.returncode == 0, with_it.stdout[-2000:] + with_it.stderr[-2000:]


def test_flamenco_frame_check_notices_a_missing_frame(tmp_path):
    out = tmp_path / "render"
    job = compile_job(tmp_path, frames="1-12", chunk_size=4, render_output_path=str(out / "frame_######"))
    expr = expr_of(job["tasks"][-1])
    out.mkdir()
    for f in range(1, 13):
        (out / f"frame_{f:06d}.exr").write_bytes(b"exr")
    check = lambda: subprocess.run([sys.executable, "-c", expr], capture_output=True, text=True)  # noqa: E731
    assert check().returncode == 0
    (out / "frame_000007.exr").unlink()
    p = check()
    assert p.returncode != 0 and "frame_000007.exr" in p.stderr


def run_harness(tmp_path, **settings):
    job = {"settings": {"frames": "1-24", "chunk_size": 24, "device": "CPU", "render_output_root": "/render",
                        "add_path_components": 0, "render_output_path": "/render/shot/frame_######",
                        "blendfile": str(SCENE), **settings}, "created": "2026-12-19T10:00:00Z"}
    (tmp_path / "job.json").write_text(json.dumps(job))
    return subprocess.run([NODE, str(REPO / "tests" / "flamenco" / "harness.js"), str(JOB_TYPE),
                           str(tmp_path / "job.json")], capture_output=True, text=True)


def test_flamenco_checks_a_5000_frame_shot(tmp_path):
    out = tmp_path / "render"
    job = compile_job(tmp_path, frames="1-5000", chunk_size=50, render_output_path=str(out / "frame_######"))
    args = job["tasks"][-1]["commands"][0]["parameters"]["args"]
    assert sum(len(a) + 1 for a in args) < 8192  # Linux takes at most 128 KiB in one argument
    out.mkdir()
    for f in range(1, 5001):
        (out / f"frame_{f:06d}.exr").write_bytes(b"exr")
    (out / "frame_004321.exr").unlink()
    p = subprocess.run([sys.executable, "-c", expr_of(job["tasks"][-1])], capture_output=True, text=True)
    assert p.returncode != 0 and "4999 of 5000 frames present" in p.stdout and "frame_004321.exr" in p.stderr


def test_flamenco_refuses_a_device_outside_its_choices(tmp_path):
    if NODE is None:
        pytest.skip("node is not installed")
    p = run_harness(tmp_path, device="CPU'\nimport os; os.system('touch /tmp/owned')\n'")
    assert p.returncode != 0 and "device must be one of SCENE, AUTO, CPU, CUDA" in p.stderr
    for device in ("SCENE", "AUTO", "CPU", "CUDA"):
        assert run_harness(tmp_path, device=device).returncode == 0
    expr = expr_of(compile_job(tmp_path, device="CUDA")["tasks"][1])
    assert 's.skeleton_blobs.device = "CUDA"' in expr


def test_flamenco_negative_frames(tmp_path):
    out = tmp_path / "render"
    job = compile_job(tmp_path, frames="-5--1, 2-3", chunk_size=3, render_output_path=str(out / "frame_####"))
    renders = job["tasks"][1:-1]
    assert [t["name"] for t in renders] == ["render--5--3", "render--2--1,2", "render-3"]
    commands = [c["parameters"]["args"] for t in renders for c in t["commands"]]
    for args in commands:
        if "--render-frame" in args:
            assert not args[args.index("--render-frame") + 1].startswith("-")  # Blender: "from the end"
        else:
            expr = args[args.index("--python-expr") + 1]
            assert args[-1] == "--render-anim" and "s.frame_start, s.frame_end = " in expr
    ranges = [a[a.index("--python-expr") + 1].rsplit("= ", 1)[1] for a in commands if a[-1] == "--render-anim"]
    assert ranges == ["-5, -3", "-2, -1"]
    assert [a[-1] for a in commands if "--render-frame" in a] == ["2", "3"]
    out.mkdir()
    for f in (-5, -4, -3, -2, -1, 2, 3):
        (out / f"frame_{'-' if f < 0 else ''}{abs(f):04d}.exr").write_bytes(b"exr")
    p = subprocess.run([sys.executable, "-c", expr_of(job["tasks"][-1])], capture_output=True, text=True)
    assert p.returncode == 0 and "7 of 7 frames present" in p.stdout, p.stderr


# --- Ray --------------------------------------------------------------------------------------

def ray_render(out, *extra, **kw):
    return subprocess.Popen([sys.executable, "-m", "skeleton_blobs", "render", str(SCENE), "--out", str(out),
                             "--frames", "1-24", "--width", "48", "--height", "27", "--device", "cpu", "--ray",
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    pytest.importorskip("ray")
    out = tmp_path_factory.mktemp("single")
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", str(SCENE), "--out", str(out), "--frames",
                        "1-24", "--width", "48", "--height", "27", "--device", "cpu"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]
    return out


def same_frames(a, b):
    names = sorted(os.listdir(a))
    assert names == [f"frame_{f:04d}.exr" for f in range(1, 25)] == sorted(os.listdir(b))
    for n in names:
        x, y = read_exr(str(a / n)), read_exr(str(b / n))
        assert x.keys() == y.keys()
        for k in x:
            assert np.array_equal(x[k], y[k]), (n, k)


def staged_frames(out_dir):
    """The frames finished so far, in the job's staging folder (they reach out_dir at the end)."""
    return [f for d in os.listdir(out_dir) if d.startswith(STAGING) and os.path.isdir(out_dir / d)
            for f in os.listdir(out_dir / d) if f.startswith("frame_") and f.endswith(".exr")]


def test_ray_frames_equal_a_single_process_render(reference, tmp_path):
    p = ray_render(tmp_path / "ray", "--workers", "2", "--chunk", "4")
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, out[-2000:] + err[-2000:]
    same_frames(reference, tmp_path / "ray")


def test_ray_loses_no_frame_when_a_worker_dies(reference, tmp_path):
    out_dir = tmp_path / "ray"
    p = ray_render(out_dir, "--workers", "2", "--chunk", "6")
    pids = []
    first = p.stdout.readline()
    while first and not first.startswith("workers:"):
        first = p.stdout.readline()
    pids = [int(x) for x in first.split(":", 1)[1].split(",")]
    deadline = time.time() + 300
    while time.time() < deadline and not staged_frames(out_dir):  # the job's first frame is done
        time.sleep(0.05)
    os.kill(pids[0], signal.SIGKILL)  # mid-chunk: its chunk has frames left
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, out[-2000:] + err[-2000:]
    assert f"worker {pids[0]} died" in out
    same_frames(reference, out_dir)  # every frame once, whole; no staging folder left


def test_ray_resume_keeps_finished_frames(reference, tmp_path):
    out_dir = tmp_path / "ray"
    out_dir.mkdir()
    for f in (1, 2, 3, 10):
        shutil.copy2(reference / f"frame_{f:04d}.exr", out_dir / f"frame_{f:04d}.exr")
    before = {f: (out_dir / f"frame_{f:04d}.exr").stat().st_mtime_ns for f in (1, 2, 3, 10)}
    p = ray_render(out_dir, "--workers", "2", "--resume")
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, out[-2000:] + err[-2000:]
    assert {f: (out_dir / f"frame_{f:04d}.exr").stat().st_mtime_ns for f in (1, 2, 3, 10)} == before
    assert "skipping 4 frame(s)" in out
    same_frames(reference, out_dir)


def failing_blend(tmp_path, frame):
    """two_points.blend with a Peak (m) above the Iso Value from `frame` on: that frame fails."""
    path = tmp_path / "fails.blend"
    code = (f"import bpy, skeleton_blobs; bpy.ops.wm.open_mainfile(filepath={str(SCENE)!r}); "
            "skeleton_blobs.register(); s = bpy.context.scene.skeleton_blobs; "
            f"s.keyframe_insert('m', frame={frame - 1}); s.m = 5.0; s.keyframe_insert('m', frame={frame}); "
            "[setattr(k, 'interpolation', 'CONSTANT') for fc in bpy.context.scene.animation_data.action.fcurves "
            "for k in fc.keyframe_points] if hasattr(bpy.context.scene.animation_data.action, 'fcurves') else None; "
            f"bpy.ops.wm.save_as_mainfile(filepath={str(path)!r})")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return path


def test_a_failing_ray_job_replaces_nothing(reference, tmp_path):
    """Frame 13 fails: every file that was in --out is as it was, a frame it lacked and the job
    finished is kept whole, nothing is staged any more, and the message names the file once."""
    blend = failing_blend(tmp_path, 13)
    out_dir = tmp_path / "ray"
    out_dir.mkdir()
    for f in range(1, 25):
        if f != 2:
            (out_dir / f"frame_{f:04d}.exr").write_bytes(b"an earlier render")
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", str(blend), "--out", str(out_dir),
                        "--frames", "1-24", "--width", "48", "--height", "27", "--device", "cpu", "--ray",
                        "--workers", "2", "--chunk", "2"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 2, p.stdout[-2000:] + p.stderr[-2000:]
    last = p.stderr.strip().splitlines()[-1]
    assert "Iso Value" in last and last.count(str(blend)) == 1, last
    assert all((out_dir / f"frame_{f:04d}.exr").read_bytes() == b"an earlier render" for f in range(1, 25) if f != 2)
    assert not [d for d in os.listdir(out_dir) if d.startswith(STAGING)]
    if (out_dir / "frame_0002.exr").exists():  # finished before the job failed: kept, whole
        assert read_exr(str(out_dir / "frame_0002.exr")).keys() == read_exr(str(reference / "frame_0002.exr")).keys()


def test_ray_to_a_dead_address_fails_in_one_line(tmp_path):
    """Nothing listens there: one line and exit 2 (farm.CONNECT_TIMEOUT_S bounds the wait; the
    timeout below only keeps a hang from stalling the suite)."""
    pytest.importorskip("ray")
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", str(SCENE), "--out", str(tmp_path / "o"),
                        "--frames", "1", "--device", "cpu", "--ray", "127.0.0.1:1"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2, p.stderr[-2000:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "127.0.0.1:1" in lines[0] and "Traceback" not in p.stderr, p.stderr


def test_ray_arguments(tmp_path):
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", str(SCENE), "--out", str(tmp_path / "o"),
                        "--resume"], capture_output=True, text=True)
    assert p.returncode == 2 and "--resume: only with --ray" in p.stderr
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", str(REPO / "sample_scenes" / "mixed.json"),
                        "--out", str(tmp_path / "o.exr"), "--ray"], capture_output=True, text=True)
    assert p.returncode == 2 and "only for .blend files" in p.stderr


UNSHARE = shutil.which("unshare")


def _own_pid_namespace(cmd, preamble):
    return ["unshare", "--pid", "--fork", "sh", "-c", f"{preamble}exec \"$0\" \"$@\"" if not preamble
            else f"{preamble}\"$0\" \"$@\"; exit $?", *cmd]


@pytest.mark.skipif(UNSHARE is None or os.geteuid() != 0, reason="needs unshare and root for PID namespaces")
def test_two_pid_namespaces_share_one_output_folder(reference, tmp_path):
    """Two nodes (here two PID namespaces of one host, where process ids repeat) render ranges of
    one shot into one folder at once: neither takes the other's staging folder for a dead run's,
    and both finish with all their frames. The second starts once the first's staging exists."""
    out_dir = tmp_path / "shot"
    out_dir.mkdir()
    probe = subprocess.run(["unshare", "--pid", "--fork", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("PID namespaces are not allowed here")

    def render(frames, preamble):
        cmd = [sys.executable, "-m", "skeleton_blobs", "render", str(SCENE), "--out", str(out_dir), "--frames",
               frames, "--width", "48", "--height", "27", "--device", "cpu"]
        return subprocess.Popen(_own_pid_namespace(cmd, preamble), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)

    first = render("1-12", "true; ")  # its renderer is process 2 of its namespace, the second's is 1
    deadline = time.time() + 300
    while time.time() < deadline and not [d for d in os.listdir(out_dir) if d.startswith(STAGING)]:
        assert first.poll() is None, first.communicate()[1][-2000:]
        time.sleep(0.05)
    second = render("13-24", "")
    for p in (first, second):
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, out[-2000:] + err[-2000:]
    same_frames(reference, out_dir)
