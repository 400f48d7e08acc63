"""The benchmark runs end to end (CPU, a tiny case)."""

import json

import pytest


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
