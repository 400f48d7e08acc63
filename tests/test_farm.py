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
        assert "s.skeleton_blobs.device = 'CPU'" in expr_of(t) and "OPEN_EXR_MULTILAYER" in expr_of(t)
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
    while time.time() < deadline and not any(n.startswith("frame_") for n in os.listdir(out_dir)):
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


def test_ray_arguments(tmp_path):
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", str(SCENE), "--out", str(tmp_path / "o"),
                        "--resume"], capture_output=True, text=True)
    assert p.returncode == 2 and "--resume: only with --ray" in p.stderr
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", str(REPO / "sample_scenes" / "mixed.json"),
                        "--out", str(tmp_path / "o.exr"), "--ray"], capture_output=True, text=True)
    assert p.returncode == 2 and "only for .blend files" in p.stderr
