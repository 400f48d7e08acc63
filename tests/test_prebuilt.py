"""The kernels shipped compiled (backend/prebuilt.py): seeding Warp's cache, the checks that keep a
bad shipped file out, and a fresh process's first render loading them instead of compiling."""

import hashlib
import json
import os
import subprocess
import sys

import pytest

from skeleton_blobs.backend import bench, prebuilt, prebuilt_build
from skeleton_blobs.backend.device import warp

VERSION = "9.9.9"  # a Warp version of our own: these tests never touch the real cache entries
PKG = prebuilt.package_name()


def ship(root, files: dict, version=VERSION):
    """Write shipped kernel files (rel -> bytes) and their index under root/version."""
    vdir = root / version
    for rel, data in files.items():
        (vdir / rel).parent.mkdir(parents=True, exist_ok=True)
        (vdir / rel).write_bytes(data)
    index = {"warp": version, "files": {rel: hashlib.sha256(d).hexdigest() for rel, d in files.items()}}
    (vdir / prebuilt.INDEX).write_text(json.dumps(index))
    return vdir


FILES = {
    "wp_@pkg@.backend.kernels.frame_abc1234/wp_@pkg@.backend.kernels.frame_abc1234.cpu1a2b3c4d.o": b"object",
    "wp_@pkg@.backend.kernels.frame_abc1234/wp_@pkg@.backend.kernels.frame_abc1234.meta": b"{}",
    "wp_render_kernel_0f0f0f0f_1234567/wp_render_kernel_0f0f0f0f_1234567.sm75.ptx": b"ptx",
}


@pytest.fixture
def shipped(tmp_path, monkeypatch):
    root = tmp_path / "shipped"
    ship(root, FILES)
    monkeypatch.setenv("SKELETON_BLOBS_PREBUILT", str(root))
    return root


def cache_path(cache, rel):
    return cache / rel.replace(prebuilt.PACKAGE_MARK, PKG)


def test_seed_copies_what_the_cache_lacks_under_this_package_s_name(shipped, tmp_path):
    cache = tmp_path / "cache"
    notes = []
    report = prebuilt.seed(str(cache), VERSION, notes.append)
    assert (report.copied, report.present, report.rejected, report.error) == (3, 0, [], None)
    assert notes == []
    for rel, data in FILES.items():
        assert cache_path(cache, rel).read_bytes() == data
    folder = cache / f"wp_{PKG}.backend.kernels.frame_abc1234"
    assert sorted(p.name for p in folder.iterdir()) == sorted(cache_path(cache, r).name for r in FILES if "frame" in r)
    again = prebuilt.seed(str(cache), VERSION)  # a second start finds them all
    assert (again.copied, again.present) == (0, 3)


def test_seed_never_replaces_a_file_the_cache_has(shipped, tmp_path):
    cache = tmp_path / "cache"
    rel = next(iter(FILES))
    cache_path(cache, rel).parent.mkdir(parents=True)
    cache_path(cache, rel).write_bytes(b"compiled here")
    report = prebuilt.seed(str(cache), VERSION)
    assert (report.copied, report.present) == (2, 1)
    assert cache_path(cache, rel).read_bytes() == b"compiled here"


def test_a_shipped_file_failing_its_checksum_stays_out_of_the_cache(shipped, tmp_path):
    rel = next(iter(FILES))
    (shipped / VERSION / rel).write_bytes(b"objecT")  # damaged after the build
    cache = tmp_path / "cache"
    notes = []
    report = prebuilt.seed(str(cache), VERSION, notes.append)
    assert report.rejected == [rel] and report.copied == 2
    assert not cache_path(cache, rel).exists()
    assert not [p for p in cache.rglob("*") if p.name.endswith(".partial")]
    assert len(notes) == 1 and "checksum" in notes[0] and "compile" in notes[0]


@pytest.mark.parametrize("index", [
    "{not json",
    json.dumps({"warp": "1.0.0", "files": {}}),  # another Warp's index
    json.dumps({"warp": VERSION, "files": {"../escape/x.o": "0" * 64}}),
    json.dumps({"warp": VERSION, "files": {"/abs/x.o": "0" * 64}}),
    json.dumps({"warp": VERSION, "files": {"a/b/c.o": "0" * 64}}),
    json.dumps([1, 2]),
])
def test_an_unreadable_index_seeds_nothing(shipped, tmp_path, index):
    (shipped / VERSION / prebuilt.INDEX).write_text(index)
    cache = tmp_path / "cache"
    notes = []
    report = prebuilt.seed(str(cache), VERSION, notes.append)
    assert report.error and report.copied == 0 and not cache.exists()
    assert len(notes) == 1 and "not used" in notes[0]


def test_no_shipped_kernels_is_not_a_problem(tmp_path, monkeypatch):
    for value in ("none", str(tmp_path / "absent")):
        monkeypatch.setenv("SKELETON_BLOBS_PREBUILT", value)
        notes = []
        report = prebuilt.seed(str(tmp_path / "cache"), VERSION, notes.append)
        assert report.folder is None and report.shipped == 0 and notes == []
        assert "no shipped kernels" in report.summary()


def test_a_cache_that_cannot_be_written_does_not_raise(shipped, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache should be")
    notes = []
    report = prebuilt.seed(str(blocker / "cache"), VERSION, notes.append)
    assert report.error and report.copied == 0 and len(notes) == 1


def test_kernels_command_says_when_nothing_is_shipped(tmp_path):
    env = dict(os.environ, SKELETON_BLOBS_PREBUILT="none")
    p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "kernels"], capture_output=True, text=True, env=env)
    assert p.returncode == 1 and "no kernels shipped for Warp" in p.stdout


@pytest.mark.slow
def test_a_fresh_process_loads_the_shipped_kernels_instead_of_compiling(tmp_path):
    where = prebuilt_build.build(tmp_path / "shipped", cpu=True, ptx_arch=None, cubin_archs=(), log=lambda m: None)
    files = json.loads((where / prebuilt.INDEX).read_text())["files"]
    # renderer.kernel_modules on the CPU (those loaded when first needed too: the full and lit frame
    # kernels, exact marching's tapers, the preparation on the device, the queries, volumes and
    # meshes), and Warp's marching cubes; the CPU's kernels march either way (renderer.marcher)
    assert len({rel.split("/")[0] for rel in files}) == 10
    assert not [rel for rel in files if rel.endswith((".cpp", ".cu"))]
    seconds, compiled = bench._timed_first_render(str(tmp_path / "cache1"), str(where.parent))
    assert compiled == 0
    seconds, compiled = bench._timed_first_render(str(tmp_path / "cache_lit"), str(where.parent), lit=True)
    assert compiled == 0  # the lit frame kernel is shipped too
    # a shipped set that lacks a module (as one built from other sources would): that one compiles
    frame_files = [rel for rel in files if ".kernels.frame_" in rel]
    assert frame_files
    index = json.loads((where / prebuilt.INDEX).read_text())
    for rel in frame_files:
        del index["files"][rel]
    (where / prebuilt.INDEX).write_text(json.dumps(index))
    seconds, compiled = bench._timed_first_render(str(tmp_path / "cache2"), str(where.parent))
    assert compiled == 1


@pytest.mark.slow
def test_the_cuda_build_writes_the_files_warp_looks_up(tmp_path):
    """Every CUDA module compiles, and lands under the names Warp looks up. The PTX target only: on
    2 cores a CUBIN target of every module took 5.4 min against the PTX's 3.9 (ptxas on the
    frame kernels), which the suite's budget cannot hold; a CUBIN target is the same code with
    use_ptx off, and test_cuda.py compiles a CUBIN through NVRTC."""
    from skeleton_blobs.backend.renderer import kernel_modules

    wp = warp()
    where = prebuilt_build.build(tmp_path / "shipped", cpu=False, ptx_arch=75, cubin_archs=(), log=lambda m: None)
    files = json.loads((where / prebuilt.INDEX).read_text())["files"]
    want = set()
    from skeleton_blobs.backend.mesh import warp_modules

    for module in kernel_modules(wp, "cuda") + warp_modules():
        # CUDA loads: the module's block size
        ident = module.get_module_identifier().replace(PKG, prebuilt.PACKAGE_MARK)
        want |= {f"{ident}/{ident}.meta", f"{ident}/{ident}.sm75.ptx"}
    assert set(files) == want
    for rel, digest in files.items():
        assert hashlib.sha256((where / rel).read_bytes()).hexdigest() == digest
