"""Bad input of every kind: one line, exit 2, no traceback, and every existing output as it was
(the command line and the backend; the .blend path is in test_blender_robustness.py)."""

import copy
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from skeleton_blobs.backend.checks import SceneError

from helpers import GOOD, mutate, run_cli, write


def assert_refused(tmp_path, capsys, args, needle, keep=("keep.exr",)):
    """The command exits 2 with one line containing needle, and leaves the files in keep as they were."""
    for name in keep:
        (tmp_path / name).write_bytes(b"precious " + name.encode())
    code, out, err = run_cli(args, capsys)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    assert needle in lines[0], lines[0]
    for name in keep:
        assert (tmp_path / name).read_bytes() == b"precious " + name.encode()
    assert not [p for p in os.listdir(tmp_path) if "partial" in p]
    return lines[0]


# --- JSON that parses badly -----------------------------------------------------------------------

def test_deeply_nested_json(tmp_path, capsys):
    scene = write(tmp_path, "[" * 100_000 + "]" * 100_000)
    assert_refused(tmp_path, capsys, ["render", scene, "--out", str(tmp_path / "keep.exr")], "nested too deeply")


def test_an_integer_of_5000_digits(tmp_path, capsys):
    text = json.dumps(GOOD).replace('"samples": 2', '"samples": ' + "7" * 5000)
    scene = write(tmp_path, text)
    assert_refused(tmp_path, capsys, ["render", scene, "--out", str(tmp_path / "keep.exr")], "not a valid scene file")


@pytest.mark.parametrize("where,value,needle", [
    (lambda d, v: d["objects"][0]["params"].update(width=v), "2.31",
     "objects[0] (top).params.width: expected a number"),
    (lambda d, v: d["objects"][0]["params"].update(width=v), True, "objects[0] (top).params.width: expected a number"),
    (lambda d, v: d["deformation"].update(h=v), "0.5", "deformation.h: expected a number"),
    (lambda d, v: d["objects"][0].update(color=v), ["1", 0, 0], "objects[0] (top).color: expected [r, g, b]"),
    (lambda d, v: d["objects"][0].update(color=v), [True, 0, 0], "objects[0] (top).color: expected [r, g, b]"),
    (lambda d, v: d["objects"][0].update(points=v), [["0", 0, 1]], "objects[0] (top).points: expected a list"),
    (lambda d, v: d["camera"].update(ortho_scale=v), "6", "camera.ortho_scale: expected a number"),
    (lambda d, v: d["camera"]["matrix_world"][0].__setitem__(0, v), "1", "camera.matrix_world: expected 4 rows"),
    (lambda d, v: d.update(frame=v), 3, "unknown key 'frame'"),
])
def test_numbers_must_be_numbers(tmp_path, capsys, where, value, needle):
    d = copy.deepcopy(GOOD)
    where(d, value)
    scene = write(tmp_path, d)
    assert_refused(tmp_path, capsys, ["render", scene, "--out", str(tmp_path / "keep.exr")], needle)


# --- values fine in float64 but not in the kernels' float32 -----------------------------------------

@pytest.mark.parametrize("change,needle", [
    (lambda d: d["deformation"].update(h=1e308), "deformation.h: must be at most 1e+12 in magnitude"),
    (lambda d: d["objects"][0].update(color=[1e308, 0, 0]), "objects[0] (top).color"),
    (lambda d: d["objects"][0].update(points=[[1e300, 0, 0]]), "objects[0] (top).points: has a coordinate beyond"),
    (lambda d: d["objects"][0]["params"].update(width=1e300), "objects[0] (top).params.width: must be at most"),
    (lambda d: d["objects"][0]["params"].update(width=1e-300), "objects[0] (top).params.width: must be at least"),
    (lambda d: d["camera"].update(type="PERSP", lens=1e-308, sensor_width=36),
     "camera: its projection cannot be inverted"),
    (lambda d: d["camera"]["matrix_world"][0].__setitem__(1, 1e308), "camera.matrix_world: has an entry beyond"),
])
def test_values_are_checked_in_the_kernels_precision(tmp_path, capsys, change, needle):
    scene = write(tmp_path, mutate(change))
    assert_refused(tmp_path, capsys, ["render", scene, "--out", str(tmp_path / "keep.exr")], needle)


def test_extreme_radii_are_refused_without_warnings(tmp_path, capsys):
    d = mutate(lambda d: d["objects"][0]["params"].update(width=1e12) or d["objects"][1]["params"].update(width=1e-5))
    scene = write(tmp_path, d)
    with __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("error")
        line = assert_refused(tmp_path, capsys, ["render", scene, "--out", str(tmp_path / "keep.exr")], "steps across")
    assert "inf" not in line


def test_object_names_reach_messages_escaped(tmp_path, capsys):
    d = mutate(lambda d: d["objects"][0].update(name="evil\n\x1b[31mred", color=[-1, 0, 0]))
    line = assert_refused(tmp_path, capsys, ["render", write(tmp_path, d), "--out", str(tmp_path / "keep.exr")],
                          "objects[0] (evil")
    assert "\x1b" not in line and "\\x1b" in line and "\\n" in line


# --- arguments ------------------------------------------------------------------------------------

@pytest.mark.parametrize("args,needle", [
    (["--width", "0"], "--width: must be between 1 and"),
    (["--width", "-5"], "--width: must be between 1 and"),
    (["--height", "100000"], "--height: must be between 1 and"),
    (["--samples", "0"], "--samples: must be between 1 and"),
    (["--device", "cuda:abc"], "--device: expected auto, cpu, cuda or cuda:N"),
    (["--width", "abc"], "invalid int value"),
])
def test_bad_arguments(tmp_path, capsys, args, needle):
    scene = write(tmp_path, GOOD)
    assert_refused(tmp_path, capsys, ["render", scene, "--out", str(tmp_path / "keep.exr"), *args], needle)


def test_bench_build_must_name_a_build(capsys):
    code, _, err = run_cli(["bench", "--build", "zzz", "--device", "cpu"], capsys)
    assert code == 2 and err.strip().splitlines() == [
        "error: --build: expected a register cap from 1 to 255 with optional s and f (128f), got 'zzz'"]


@pytest.mark.parametrize("kind", ["folder", "devnull", "fifo"])
def test_a_scene_that_is_no_file(tmp_path, capsys, kind):
    path = {"folder": str(tmp_path), "devnull": "/dev/null", "fifo": str(tmp_path / "pipe.json")}[kind]
    if kind == "fifo":
        os.mkfifo(path)
    needle = "is a folder" if kind == "folder" else "not a regular file"
    assert_refused(tmp_path, capsys, ["render", path, "--out", str(tmp_path / "keep.exr")], needle)


# --- outputs: every path checked before anything is written, both written or neither ------------------

@pytest.mark.parametrize("png,needle", [
    (None, "give the PNG's path"),
    ("{tmp}", "the PNG is a directory"),
    ("{tmp}/keep.exr/x.png", "is not a folder"),
    ("{tmp}/keep.exr", "is the scene file or the EXR itself"),
    ("{tmp}/scene.json", "is the scene file or the EXR itself"),
])
def test_a_bad_png_path_leaves_the_exr(tmp_path, capsys, png, needle):
    scene = write(tmp_path, GOOD)
    args = ["render", scene, "--out", str(tmp_path / "keep.exr"), "--device", "cpu", "--png"]
    if png is not None:
        args.append(png.format(tmp=tmp_path))
    assert_refused(tmp_path, capsys, args, needle)
    assert json.loads((tmp_path / "scene.json").read_text()) == GOOD


def test_out_may_not_be_the_scene(tmp_path, capsys):
    scene = write(tmp_path, GOOD, name="scene.exr")  # a JSON scene that happens to end in .exr
    code, _, err = run_cli(["render", scene, "--out", scene, "--device", "cpu"], capsys)
    assert code == 2 and "is the scene file itself" in err
    assert json.loads((tmp_path / "scene.exr").read_text()) == GOOD


def test_a_full_disk_on_the_png_leaves_both_files(tmp_path, capsys, monkeypatch):
    from PIL import Image

    def full(self, fp, *a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Image.Image, "save", full)
    scene = write(tmp_path, GOOD)
    line = assert_refused(tmp_path, capsys, ["render", scene, "--out", str(tmp_path / "keep.exr"), "--png",
                                             str(tmp_path / "keep.png"), "--device", "cpu"], "No space left",
                          keep=("keep.exr", "keep.png"))
    assert "keep.png" in line


def test_written_files_follow_the_umask(tmp_path, capsys):
    scene = write(tmp_path, GOOD)
    old = os.umask(0o022)
    try:
        code, _, err = run_cli(["render", scene, "--out", str(tmp_path / "o.exr"), "--png", str(tmp_path / "o.png"),
                                "--device", "cpu"], capsys)
    finally:
        os.umask(old)
    assert code == 0, err
    assert oct(os.stat(tmp_path / "o.exr").st_mode & 0o777) == oct(0o644)
    assert oct(os.stat(tmp_path / "o.png").st_mode & 0o777) == oct(0o644)


def test_a_killed_runs_temporaries_are_removed_by_the_next_run(tmp_path, capsys):
    from skeleton_blobs.backend import files

    scene = write(tmp_path, GOOD)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    tag = files.run_tag()
    stale = tmp_path / f".o.{tag.replace(f'+{os.getpid()}+', f'+{dead.pid}+')}abcd1234.partial.exr"
    stale.write_bytes(b"half")
    alive = tmp_path / f".o.{tag}efgh5678.partial.exr"  # a run still going: left alone
    alive.write_bytes(b"writing")
    code, _, err = run_cli(["render", scene, "--out", str(tmp_path / "o.exr"), "--device", "cpu"], capsys)
    assert code == 0, err
    assert not stale.exists() and alive.exists()


def test_user_files_with_temporary_like_names_survive(tmp_path, capsys):
    """Only names this tool makes are ever removed: none of these, whatever their process ids."""
    scene = write(tmp_path, GOOD)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    keep = [".notes.2024.backup.partial", ".thesis.1999.draft.partial.tex", f".o.{dead.pid}.abcd1234.partial.exr",
            f".o.{dead.pid}.x.partial", ".o.~sb.partial.exr", f".o.~sb+{dead.pid}+abcd.partial.exr",
            f".skeleton_blobs-staging-{dead.pid}-abcd"]
    for name in keep:
        (tmp_path / name).write_text("mine")
    code, _, err = run_cli(["render", scene, "--out", str(tmp_path / "o.exr"), "--device", "cpu"], capsys)
    assert code == 0, err
    assert all((tmp_path / name).read_text() == "mine" for name in keep)


def test_another_hosts_or_namespaces_temporaries_wait_a_day(tmp_path):
    """A farm node writing into the same folder: its temporaries and staging folders are not
    judged by this host's process ids; only a day untouched makes them stale."""
    from skeleton_blobs.addon.headless import STAGING
    from skeleton_blobs.backend import files

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    here = files.run_tag().split("+")
    other_host = f"~sb+othernode-7+{here[2]}+{dead.pid}+"
    other_ns = f"~sb+{here[1]}+{int(here[2]) + 1}+{dead.pid}+"
    names = {"host": f".o.{other_host}abcd.partial.exr", "ns": f".o.{other_ns}abcd.partial.exr",
             "staging": f"{STAGING}{other_host}abcd", "old": f".o.{other_host}old1.partial.exr"}
    for key, name in names.items():
        if key == "staging":
            (tmp_path / name).mkdir()
            (tmp_path / name / "frame_0001.exr").write_bytes(b"a live node's frame")
        else:
            (tmp_path / name).write_bytes(b"x")
    day_ago = time.time() - files.STALE_ELSEWHERE_S - 60
    os.utime(tmp_path / names["old"], (day_ago, day_ago))
    removed = files.remove_stale_partials(str(tmp_path)) + files.remove_stale(str(tmp_path), STAGING)
    assert removed == [names["old"]]
    assert all((tmp_path / names[k]).exists() for k in ("host", "ns", "staging"))


def _big_render(tmp_path, *wrapper):
    """A long CPU render of a JSON scene over keep.exr, with progress lines on stderr."""
    data = copy.deepcopy(GOOD)
    data["render"].update(width=1600, height=1600, samples=64)  # many seconds: every signal comes first
    scene = write(tmp_path, data)
    out = tmp_path / "keep.exr"
    out.write_bytes(b"precious")
    args = ["render", scene, "--out", str(out), "--device", "cpu", "--progress"]
    cmd = [*wrapper, *args] if wrapper else [sys.executable, "-m", "skeleton_blobs", *args]
    return subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True), out


def _wait_for(p, prefix):
    """Read p's stderr up to its first line starting with prefix (the process is there now)."""
    for line in p.stderr:
        if line.startswith(prefix):
            return
    raise AssertionError(f"the command ended (exit {p.wait()}) before printing {prefix!r}")


def test_sigint_and_sigterm_mid_frame_keep_the_old_output(tmp_path):
    """Once the frame is under way (its first progress line), SIGINT stops it at the next band
    with exit 130 and one line, SIGTERM ends it; neither replaces the output."""
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # conftest: children can be interrupted
    for sig in (signal.SIGINT, signal.SIGTERM):
        p, out = _big_render(tmp_path)
        _wait_for(p, "rendering 1600x1600")
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        assert out.read_bytes() == b"precious", (sig, err)
        if sig == signal.SIGINT:
            assert p.returncode == 130 and "Traceback" not in err, err[-3000:]
            assert err.strip().splitlines()[-1] == "interrupted: no output was replaced"
        else:
            assert p.returncode == -signal.SIGTERM


# python -m skeleton_blobs, with a line on stderr when __main__ starts importing the command line
# (an audit hook, so the marker is written from inside the product's import)
LOADING = """
import runpy, sys
def hook(event, args):
    if event == "import" and args[0] == "skeleton_blobs.cli":
        sys.stderr.write("loading\\n")
        sys.stderr.flush()
sys.addaudithook(hook)
sys.argv[0] = "skeleton_blobs"
runpy.run_module("skeleton_blobs", run_name="__main__", alter_sys=True)
"""


def test_sigint_while_the_command_loads_exits_130_without_a_traceback(tmp_path):
    """Ctrl-C in the start-up window (the command line's imports: numpy, Warp, the kernels),
    before main() runs: exit 130 and one line, as mid-frame."""
    code = LOADING
    p, out = _big_render(tmp_path, sys.executable, "-c", code)
    _wait_for(p, "loading")
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "Traceback" not in err, err[-3000:]
    assert err.strip().splitlines()[-1] == "interrupted: no output was replaced"
    assert out.read_bytes() == b"precious"


# --- unbounded work --------------------------------------------------------------------------------

def test_blobs_packed_too_tightly_are_refused_before_the_work(renderer):
    """3 000 blobs in a unit box: millions of colliding pairs, refused by the pair search's
    bound before any neighbour list is built (how long that takes is the benchmark's)."""
    from conftest import make_scene

    rng = np.random.default_rng(0)
    scene = make_scene(blobs=[(p, 0.5) for p in rng.uniform(-1, 1, (3000, 3))], width=16, height=16)
    before = renderer.prepared_frames
    with pytest.raises(SceneError, match="overlap too much"):
        renderer.render(scene)
    assert renderer.prepared_frames == before


def test_one_long_polyline_renders(renderer):
    from conftest import make_scene

    t = np.linspace(0, 40 * np.pi, 300_000)
    pts = np.stack([np.cos(t), np.sin(t), t / 40], axis=1)
    scene = make_scene(blobs=[(pts, 0.05)], width=16, height=16)
    assert renderer.render(scene).object_id.max() == 1
