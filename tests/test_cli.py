"""The command line: output files, and bad input -> exit 2 with one clear line."""

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skeleton_blobs.backend.output import EXR_CHANNELS, read_exr

from helpers import GOOD, mutate, run_cli, write

REPO = Path(__file__).resolve().parents[1]


def test_render_writes_exr_and_png(tmp_path, capsys):
    scene = write(tmp_path, GOOD)
    exr, png = str(tmp_path / "o.exr"), str(tmp_path / "o.png")
    code, out, err = run_cli(["render", scene, "--out", exr, "--png", png, "--device", "cpu"], capsys)
    assert code == 0, err
    ch = read_exr(exr)
    assert set(ch) == set(EXR_CHANNELS)
    assert all(v.dtype == np.float32 and v.shape == (24, 40) for v in ch.values())
    # rows top to bottom: the blob at z = +1.6 is in the upper rows and has ID 1
    ids = ch["ViewLayer.BlobID.X"]
    assert np.nonzero(ids == 1)[0].mean() < 12 < np.nonzero(ids == 2)[0].mean()
    assert np.all(ch["ViewLayer.Depth.Z"][ids == 0] == 1e10)
    from PIL import Image

    im = Image.open(png)
    assert im.mode == "RGBA" and im.size == (40, 24)
    a = np.asarray(im)[..., 3].astype(int)
    alpha = ch["ViewLayer.Combined.A"]
    assert np.abs(a - np.round(np.clip(alpha, 0, 1) * 255)).max() <= 1  # straight alpha from A
    assert a[alpha == 0].max() == 0 and a[ids > 0].min() > 0


def test_width_height_override(tmp_path, capsys):
    scene = write(tmp_path, GOOD)
    exr = str(tmp_path / "o.exr")
    code, _, err = run_cli(["render", scene, "--out", exr, "--width", "20", "--height", "10", "--device", "cpu"],
                           capsys)
    assert code == 0, err
    assert read_exr(exr)["ViewLayer.Combined.R"].shape == (10, 20)


BAD = {
    "malformed": ("{\"version\": 1, \"objects\": [", "malformed JSON"),
    "unknown_model": (mutate(lambda d: d.update(model="metaballs")), "model"),
    "nan_literal": (json.dumps(GOOD).replace("[0, 0, 1.6]", "[0, NaN, 1.6]"), "NaN"),
    "nan_param": (mutate(lambda d: d["objects"][0]["params"].update(width=float("nan"))), "NaN"),
    "nan_string": (mutate(lambda d: d["objects"][0]["params"].update(width="nan")), "width"),
    "negative_width": (mutate(lambda d: d["objects"][0]["params"].update(width=-1)), "objects[0] (top).params.width"),
    "negative_colour": (mutate(lambda d: d["objects"][1].update(color=[0.5, -1, 0])), "objects[1] (low).color"),
    "zero_radius": (mutate(lambda d: d["objects"][1].update(params={"radius": 0.0})), "objects[1] (low).params.radius"),
    "params_not_object": (mutate(lambda d: d["objects"][1].update(params=["width"])),
                          "objects[1] (low).params: expected an object"),
    "negative_ortho": (mutate(lambda d: d["camera"].update(ortho_scale=-2)), "camera.ortho_scale"),
    "two_coords": (mutate(lambda d: d["objects"][1].update(points=[[0, 0], [1, 0, 0]])),
                   "objects[1] (low).points[0]: every point needs exactly 3 coordinates"),
    "singular_camera": (mutate(lambda d: d["camera"].update(matrix_world=[[0, 0, 0, 0]] * 3 + [[0, 0, 0, 1]])),
                        "singular"),
    "zero_resolution": (mutate(lambda d: d["render"].update(width=0)), "render.width"),
    "absurd_resolution": (mutate(lambda d: d["render"].update(width=10**7)), "render.width"),
    "iso_below_m": (mutate(lambda d: d["deformation"].update(iso=1.2)), "deformation.iso"),
    "future_version": (mutate(lambda d: d.update(version=99)), "version"),
    "missing_version": (mutate(lambda d: d.pop("version")), "version"),
    "unknown_key": (mutate(lambda d: d["objects"][0].update(radius=1)), "radius"),
    "dual_too_stiff": (mutate(lambda d: d.update(model="dual_layer") or d["objects"][0].update(
        params={"rigid_radius": 1, "stiffness": 5, "influence_radius": 2})), "stiffness"),
    "clip_order": (mutate(lambda d: d["camera"].update(clip_start=5, clip_end=1)), "clip_end"),
    "not_an_object": ("[1, 2, 3]", "expected an object"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, case):
    data, needle = BAD[case]
    scene = write(tmp_path, data)
    exr = tmp_path / "keep.exr"
    exr.write_bytes(b"precious")
    code, out, err = run_cli(["render", scene, "--out", str(exr), "--device", "cpu"], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert needle in lines[0], lines[0]
    assert "Traceback" not in err
    assert exr.read_bytes() == b"precious"  # never replaced by a failed render
    assert not [p for p in os.listdir(tmp_path) if "partial" in p]


def test_missing_file_and_bad_device(tmp_path, capsys):
    code, _, err = run_cli(["render", str(tmp_path / "nope.json"), "--out", str(tmp_path / "o.exr")], capsys)
    assert code == 2 and "no such file" in err
    scene = write(tmp_path, GOOD)
    code, _, err = run_cli(["render", scene, "--out", str(tmp_path / "o.exr"), "--device", "tpu"], capsys)
    assert code == 2 and "device" in err


def test_debug_shows_traceback(tmp_path):
    scene = write(tmp_path, mutate(lambda d: d.update(model="metaballs")))
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "--debug", "render", scene, "--out",
                        str(tmp_path / "o.exr")], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode != 0 and "Traceback" in p.stderr


@pytest.mark.parametrize("failure", [OSError(28, "No space left on device"), RuntimeError("No space left on device")])
def test_failed_write_keeps_existing_output(tmp_path, monkeypatch, capsys, failure):
    """A disk that fills half-way through the EXR (OpenEXR reports it as a RuntimeError): the old
    file stays, no temporary is left, and the message names the file."""
    import OpenEXR

    scene = write(tmp_path, GOOD)
    exr = tmp_path / "keep.exr"
    exr.write_bytes(b"precious")

    def broken(self, path):
        with open(path, "wb") as fh:
            fh.write(b"half")
        raise failure

    monkeypatch.setattr(OpenEXR.File, "write", broken)
    code, _, err = run_cli(["render", scene, "--out", str(exr), "--device", "cpu"], capsys)
    assert code == 2 and "No space left" in err and str(exr) in err and len(err.strip().splitlines()) == 1
    assert exr.read_bytes() == b"precious"
    assert sorted(os.listdir(tmp_path)) == ["keep.exr", "scene.json"]


def test_auto_device_says_so_once(tmp_path):
    scene = write(tmp_path, GOOD)
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", scene, "--out", str(tmp_path / "o.exr")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    from skeleton_blobs.backend.renderer import cuda_available

    if not cuda_available():
        assert p.stderr.strip().splitlines() == ["skeleton_blobs: no CUDA device found, rendering on the CPU"]


@pytest.mark.slow
def test_long_render_shows_progress_on_a_terminal(tmp_path):
    import pty

    data = copy.deepcopy(GOOD)
    data["render"].update(width=512, height=512, samples=4)  # >= 1 M samples: shows progress
    scene = write(tmp_path, data)
    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-m", "skeleton_blobs", "render", scene, "--out", str(tmp_path / "o.exr"),
                          "--device", "cpu"], stdout=subprocess.PIPE, stderr=slave, cwd=tmp_path)
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        chunks.append(chunk)
    p.wait(timeout=300)
    os.close(master)
    tty = b"".join(chunks).decode(errors="replace")
    assert p.returncode == 0
    assert "rendering 512x512 [" in tty and "100.0%" in tty
    # and nothing of the kind when stderr is not a terminal
    q = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", scene, "--out", str(tmp_path / "p.exr"),
                        "--device", "cpu"], capture_output=True, text=True, cwd=tmp_path)
    assert q.returncode == 0 and "rendering" not in q.stderr


def test_importing_the_package_and_backend_never_imports_bpy():
    code = ("import sys, skeleton_blobs, skeleton_blobs.backend, skeleton_blobs.backend.renderer, "
            "skeleton_blobs.backend.bench, skeleton_blobs.cli; "
            "assert 'bpy' not in sys.modules and 'gpu' not in sys.modules, 'bpy imported'")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
