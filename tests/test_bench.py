"""The benchmarks run end to end: the project's (CPU, a tiny case) and Blender's share of a frame."""

import json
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


@pytest.mark.slow
@pytest.mark.blender
def test_blender_share_benchmark_runs():
    pytest.importorskip("bpy")
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "bench_blender.py"), "--repeats", "1"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = dict(line.split(": ") for line in proc.stdout.splitlines() if line.startswith("blender_share_"))
    assert float(lines["blender_share_image_ms"]) > 0 and float(lines["blender_share_overlay_ms"]) > 0
    assert "60 skeletons" in proc.stdout
