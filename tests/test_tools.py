"""The benchmark and the GPU tuning tool run end to end (CPU, tiny cases)."""

import importlib.util
import json
import os
import subprocess
import sys

import pytest

from conftest import REPO


def test_bench_quick_case_reports_agreement_and_speedup(tmp_path, capsys):
    from skeleton_blobs.backend import bench

    out = tmp_path / "bench.json"
    assert bench.main(device="cpu", quick=True, only=["10p+0l"], frames=1, repeats=1, out=str(out)) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("speedup_vs_naive: ")
    data = json.loads(out.read_text())
    (row,) = data["rows"]
    assert row["case"] == "paper 10p+0l @128" and row["kernel_ms"] > 0
    # the fast path draws the naive reference's picture
    assert row["iou"] == 1.0 and row["owner"] == 1.0 and row["depth_err"] == 0.0
    assert row["speedup"] > 1.0 and data["speedup_vs_naive"] == pytest.approx(row["speedup"])  # one case: its own mean


def test_gpu_tune_runs_its_variants(tmp_path, capsys, monkeypatch):
    spec = importlib.util.spec_from_file_location("gpu_tune", REPO / "tools" / "gpu_tune.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    monkeypatch.setattr(tune, "CASES", [("tiny", 5, 1, 48, 32)])
    out = tmp_path / "tune.json"
    assert tune.main(["--device", "cpu", "--blocks", "64,128", "--caps", "255,96s", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    (row,) = data["rows"]
    assert set(row) == {"case", "block 64", "block 128", "cap 255", "cap 96s", "255 owner differs", "255 depth err max",
                        "96s owner differs", "96s depth err max"}
    assert row["255 owner differs"] == 0 and row["96s depth err max"] == 0  # the CPU ignores CUDA's caps
    assert tune.main(["--device", "cpu", "--blocks", "64", "--caps", "96", "--grid", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert {"block 64", "block 64 cap 96", "96 owner differs"} <= set(row)
    assert all(v > 0 for k, v in row.items() if k.startswith(("block", "cap")))
    assert data["launch_python_us"] > 0
    assert "launch overhead" in capsys.readouterr().out
    assert tune.main(["--device", "cpu", "--blocks", "64", "--caps", "", "--points", "1x0,3x1",
                      "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["points 1x0"] > 0 and row["points 3x1"] > 0
    assert row["points 1x0 differs"] == 0 and row["points 3x1 differs"] == 0  # the same picture


def test_gpu_profile_runs_on_the_cpu(tmp_path, monkeypatch):
    """The per-warp profile runs anywhere (its timers read zero off CUDA)."""
    spec = importlib.util.spec_from_file_location("gpu_profile", REPO / "tools" / "gpu_profile.py")
    prof = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(prof)
    monkeypatch.setattr(prof, "CASES", [("tiny", 5, 1, 40, 24)])
    out = tmp_path / "profile.json"
    assert prof.main(["--device", "cpu", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["warps"] == 5 * 6 and row["span_us"] == 0.0  # 40x24 pixels in 8x4 tiles; no timers on the CPU


def test_ray_work_counts_the_tracer_of_the_tree(tmp_path):
    """tools/ray_work.py patches counters into a copy of kernels.py (it fails if the tracer has
    changed under it) and counts per ray; more points per evaluation never take more turns, and
    on the CPU every lane runs alone."""
    out = tmp_path / "work.json"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "ray_work.py"), "--only", "1080p 60", "--scale", "16",
                           "--points", "1x0,3x1", "--json", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    one, three = json.loads(out.read_text())
    assert one["points"] == "1x0" and three["points"] == "3x1" and one["case"] == "1080p 60 @120x67"
    assert one["items"] > 0 and one["bisect"] > 0 and one["max ray evals"] >= 1
    assert three["turns"] <= one["turns"] and three["march"] <= one["march"]
    assert one["lanes per turn"] == 1.0 and one["lanes per item"] == 1.0
    assert one["warp sum items"] >= one["warp max items"]


def test_cell_sweep_times_each_cell_width_with_the_same_picture(capsys, monkeypatch):
    """tools/cell_sweep.py prepares each case with every grid cell width; the lattice is the
    same, so no pixel differs; the default width is restored."""
    from skeleton_blobs.backend import prepare

    monkeypatch.syspath_prepend(str(REPO / "tools"))
    spec = importlib.util.spec_from_file_location("cell_sweep", REPO / "tools" / "cell_sweep.py")
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    monkeypatch.setattr(sweep, "CASES", [("tiny", 5, 1, 48, 32)])
    default = prepare.CELL_BOUNDS
    assert sweep.main(["--device", "cpu", "--widths", "1,3"]) == 0
    out = capsys.readouterr().out
    assert prepare.CELL_BOUNDS == default
    line = [ln for ln in out.splitlines() if ln.startswith("tiny")][0]
    assert line.count("(0 differ)") == 3 and " 1: " in line and " 3: " in line


def test_lone_warp_runs_on_the_cpu(tmp_path, monkeypatch):
    """tools/lone_warp.py picks the frame's slowest tiles and a median one and runs its three
    probes on each (timers read zero off CUDA; the eval_cell probe still finds each hit's cell)."""
    monkeypatch.syspath_prepend(str(REPO / "tools"))
    spec = importlib.util.spec_from_file_location("lone_warp", REPO / "tools" / "lone_warp.py")
    lone = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lone)
    out = tmp_path / "lone.json"
    assert lone.main(["--device", "cpu", "--size", "48", "--points", "10", "--builds", "128f", "--reps", "1",
                      "--tiles", "2", "--eval-points", "2", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 3 and all(0 <= r["tile"] < 6 * 12 for r in rows)  # 48x48 pixels in 8x4 tiles
    for r in rows:
        b = r["builds"]["128f"]
        assert r["frame_cycles"] == 0 and b["alone_first"] == 0 and b["slowest_ray_alone"] == 0
        assert b["cell_items_at_hit_max"] >= 0
    assert max(r["builds"]["128f"]["cell_items_at_hit_max"] for r in rows) > 0  # 10 blobs fill the middle of the frame


def test_simt_model_bounds_a_warp_between_its_lanes_in_step_and_apart(tmp_path):
    """tools/simt_model.py logs what each cell item costs each lane of the heaviest tiles (in a
    copy of the tracer; it fails if the tracer has changed under it): lanes one after another
    cost at least as much as lanes in step, which cost at least the slowest lane."""
    out = tmp_path / "simt.json"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "simt_model.py"), "--case", "1080p 60", "--scale", "16",
                           "--tiles", "2", "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(out.read_text())
    rows = data["rows"]
    assert len(rows) == 2 and rows[0]["tile"] != rows[1]["tile"]
    for r in rows:
        assert r["apart"] >= r["in step"] >= r["slowest lane"] > 0
    # over the frame: every cell item logged; lanes together per item between 1 and 32, fewer
    # when heavier tiles run apart
    assert data["logged items"] == data["items"] > 0
    frame = data["frame"]
    apart = [a["lanes per item"] for a in frame["heaviest apart"]]
    assert 1.0 <= apart[-1] and apart == sorted(apart, reverse=True) and apart[0] <= frame["in step"] <= 32.0


def test_tile_model_lays_rays_out_as_dilated_tiles(tmp_path, monkeypatch):
    """tools/tile_model.py: plain tiles give back the thread order, a dilated warp takes pixels
    dx and dy apart in its block, every pixel once; end to end it models each dilation from
    the counting copy of the tracer."""
    import numpy as np

    monkeypatch.syspath_prepend(str(REPO / "tools"))
    spec = importlib.util.spec_from_file_location("tile_model", REPO / "tools" / "tile_model.py")
    model = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(model)
    w, h = 40, 24
    y, x = np.mgrid[:h, :w]
    tiles = ((y // 4) * (w // 8) + x // 8) * 32 + (y % 4) * 8 + x % 8  # the thread of each pixel, plain tiles
    order = np.empty(w * h, int)
    order[tiles.ravel()] = (y * w + x).ravel()  # the pixel of each thread
    img = model.cost_image(order.reshape(-1, 32).astype(float), w)
    np.testing.assert_array_equal(img, (y * w + x))
    np.testing.assert_array_equal(model.dilated_warps(img, 1, 1), order.reshape(-1, 32))
    warps = model.dilated_warps(img + 1, 4, 3)  # +1: padding pixels read 0
    assert warps.shape == (2 * 2 * 12, 32)  # blocks of 32x12 pixels over 40x24: 2 x 2 blocks, 12 warps each
    real = warps[warps > 0] - 1
    assert sorted(real.astype(int).tolist()) == list(range(w * h))
    full = warps[0] - 1  # the first warp lies inside the image
    np.testing.assert_array_equal(np.diff(full[:8] % w), 4)
    np.testing.assert_array_equal(np.diff(full[::8] // w), 3)
    out = tmp_path / "tile.json"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "tile_model.py"), "--only", "1080p 60", "--scale",
                           "16", "--dilations", "1x1,4x2", "--json", str(out)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    plain, dilated = json.loads(out.read_text())
    assert plain["dilation"] == "1x1" and dilated["dilation"] == "4x2" and plain["case"] == "1080p 60 @120x67"
    assert plain["slowest warp"] > 0 and plain["all warps"] >= plain["slowest warp"]
    assert plain["warps"] == 15 * 17 and dilated["warps"] == 4 * 9 * 8  # 120x67: 8x4 tiles; 32x8 blocks of 8 warps


def test_variant_trees_apply_the_backend_and_tools_parts_of_chained_patches(tmp_path):
    """tools/variant_trees.sh: a tree of the committed package with a chain of patches applied in
    order (named after the last), leaving out what the patches change elsewhere (their tests)
    unless VARIANT_TESTS=1."""
    import difflib

    def show(path):
        return subprocess.run(["git", "-C", str(REPO), "show", f"HEAD:{path}"], capture_output=True, text=True,
                              check=True).stdout

    def patch(name, changes):
        text = "".join("".join(difflib.unified_diff(old.splitlines(True), new.splitlines(True), f"a/{path}",
                                                    f"b/{path}")) for path, old, new in changes)
        (tmp_path / name).write_text(text)
        return str(tmp_path / name)

    trees = tmp_path / "trees"

    def variant_trees(*chains, **env):
        proc = subprocess.run(["bash", str(REPO / "tools" / "variant_trees.sh"), *chains],
                              env={**os.environ, "VARIANT_DIR": str(trees), **env},
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]

    init, conftest = show("backend/__init__.py"), show("tests/conftest.py")
    first, second = init.replace("Skeleton Blobs backend", "first", 1), init.replace("Skeleton Blobs backend", "second", 1)
    one = patch("one.diff", [("backend/__init__.py", init, first), ("tests/conftest.py", conftest, "# changed\n" + conftest)])
    two = patch("two.diff", [("backend/__init__.py", first, second)])  # applies only on top of one
    variant_trees(one, f"{one}+{two}")
    assert sorted(p.name for p in trees.iterdir()) == ["one", "two"]
    assert (trees / "one" / "backend" / "__init__.py").read_text() == first
    assert (trees / "two" / "backend" / "__init__.py").read_text() == second
    assert (trees / "two" / "backend" / "kernels.py").read_text() == show("backend/kernels.py")
    assert (trees / "two" / "tools" / "variant_trees.sh").is_file() and not (trees / "two" / "tests").exists()
    assert not (trees / "two" / "addon").exists()  # only the package's bpy-free parts
    variant_trees(one, VARIANT_TESTS="1")  # the patches' tests too
    assert (trees / "one" / "tests" / "conftest.py").read_text() == "# changed\n" + conftest
    assert (trees / "one" / "backend" / "__init__.py").read_text() == first
