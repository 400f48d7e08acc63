"""The kernel cache (backend/kernel_cache.py): Warp loads code only from a folder that is the
user's own and private to writing, and a damaged entry is compiled again."""

import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap

import pytest

from skeleton_blobs.backend import kernel_cache

from conftest import REPO

posix_only = pytest.mark.skipif(os.name != "posix", reason="owners and modes are POSIX's")
OTHER_UID = 65534  # nobody


def private(path):
    os.makedirs(path, exist_ok=True)
    os.chmod(path, 0o700)
    return str(path)


@posix_only
def test_a_folder_must_be_the_users_own_and_not_writable_by_others(tmp_path):
    ok = private(tmp_path / "ok")
    assert kernel_cache.unsafe(ok) is None
    os.chmod(ok, 0o777)
    assert "writable by others" in kernel_cache.unsafe(ok)
    os.chmod(ok, 0o770)
    assert "writable by its group" in kernel_cache.unsafe(ok)
    os.chmod(ok, 0o755)
    assert kernel_cache.unsafe(ok) is None
    if os.geteuid() == 0:  # root can hand a folder to another user
        os.chown(ok, OTHER_UID, -1)
        assert "owned by another user" in kernel_cache.unsafe(ok)
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "ok")
    assert "link" in kernel_cache.unsafe(str(link), follow_links=False)


@posix_only
@pytest.mark.parametrize("what", ["world-writable", "version folder", "another user's"])
def test_an_unsafe_configured_cache_is_refused_for_a_private_one(tmp_path, monkeypatch, what):
    cache = private(tmp_path / "cache")
    if what == "world-writable":
        os.chmod(cache, 0o777)
    elif what == "version folder":
        os.mkdir(os.path.join(cache, "1.0"))
        os.chmod(os.path.join(cache, "1.0"), 0o777)
    else:
        if os.geteuid() != 0:
            pytest.skip("needs root to give a folder away")
        os.chown(cache, OTHER_UID, -1)
    monkeypatch.setenv("SKELETON_BLOBS_KERNEL_CACHE", cache)
    monkeypatch.setattr(kernel_cache.tempfile, "tempdir", str(tmp_path))
    said = []
    chosen = kernel_cache.choose(said.append, "1.0")
    assert chosen != cache and not chosen.startswith(cache + os.sep)
    assert os.path.dirname(chosen) == str(tmp_path)
    assert kernel_cache.unsafe(chosen) is None
    assert stat.S_IMODE(os.stat(chosen).st_mode) == 0o700
    assert len(said) == 1 and "cannot be written safely" in said[0] and cache in said[0]


@posix_only
def test_the_fallback_is_made_private_and_a_planted_one_is_not_used(tmp_path, monkeypatch):
    monkeypatch.setattr(kernel_cache.tempfile, "tempdir", str(tmp_path))
    uid = os.geteuid()
    expected = tmp_path / f"skeleton_blobs-warp-{uid}"
    assert kernel_cache.private_fallback() == str(expected)
    assert stat.S_IMODE(os.stat(expected).st_mode) == 0o700
    assert kernel_cache.private_fallback() == str(expected)  # the user's own: used again
    # someone else got there first: a folder open to all (or a link to one)
    shutil.rmtree(expected)
    expected.mkdir()
    os.chmod(expected, 0o777)
    (expected / "planted.o").write_bytes(b"\x7fELF")
    other = kernel_cache.private_fallback()
    assert other != str(expected) and os.path.basename(other).startswith(f"skeleton_blobs-warp-{uid}-")
    assert kernel_cache.unsafe(other) is None and os.listdir(other) == []
    shutil.rmtree(expected)
    expected.symlink_to(tmp_path)
    assert kernel_cache.private_fallback() != str(expected)


@posix_only
@pytest.mark.slow
def test_warp_never_gets_an_unsafe_cache(tmp_path):
    """Through the start-up every command takes: a world-writable SKELETON_BLOBS_KERNEL_CACHE
    with planted entries is never Warp's cache, and nothing in it is read or removed."""
    planted = tmp_path / "shared"
    planted.mkdir()
    os.chmod(planted, 0o777)
    (planted / "wp_planted").mkdir()
    (planted / "wp_planted" / "wp_planted.o").write_bytes(b"hooked")
    code = "from skeleton_blobs.backend.device import warp; print('CACHE', warp().config.kernel_cache_dir)"
    env = dict(os.environ, SKELETON_BLOBS_KERNEL_CACHE=str(planted), TMPDIR=str(tmp_path), WARP_CACHE_PATH="")
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    cache = p.stdout.split("CACHE ", 1)[1].strip()
    assert not cache.startswith(str(planted)) and cache.startswith(str(tmp_path))
    assert "cannot be written safely" in p.stderr and "writable by others" in p.stderr
    assert (planted / "wp_planted" / "wp_planted.o").read_bytes() == b"hooked"


# --- damaged entries -----------------------------------------------------------------------------
KERNEL_SOURCE = textwrap.dedent('''
    import warp as wp

    @wp.kernel
    def double_kernel(a: wp.array(dtype=float)):
        i = wp.tid()
        a[i] = a[i] * 2.0

    @wp.kernel
    def triple_kernel(a: wp.array(dtype=float)):
        i = wp.tid()
        a[i] = a[i] * 3.0
''')


@pytest.fixture
def small_module(tmp_path, monkeypatch):
    """A small Warp module of its own, compiled into a kernel cache of its own."""
    from skeleton_blobs.backend.device import warp

    wp = warp()
    src = tmp_path / "src"
    src.mkdir()
    (src / "sb_cache_probe.py").write_text(KERNEL_SOURCE)
    monkeypatch.syspath_prepend(str(src))
    import importlib

    probe = importlib.import_module("sb_cache_probe")
    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(tmp_path / "cache"))
    os.makedirs(wp.config.kernel_cache_dir)
    module = probe.double_kernel.module
    kernel_cache.load_module(wp, module, "cpu")
    yield wp, probe, module
    module.unload()
    sys.modules.pop("sb_cache_probe", None)


def _run(wp, probe):
    a = wp.array([1.0, 2.0], dtype=float, device="cpu")
    wp.launch(probe.double_kernel, dim=2, inputs=[a], device="cpu")
    wp.launch(probe.triple_kernel, dim=2, inputs=[a], device="cpu")
    return a.numpy().tolist()


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "swapped", "bad meta", "no meta"])
def test_a_damaged_entry_is_dropped_and_compiled_again(small_module, damage, tmp_path):
    wp, probe, module = small_module
    entries = kernel_cache.entry_folders(wp, module)
    assert len(entries) == 1
    entry = entries[0]
    obj = next(os.path.join(entry, f) for f in os.listdir(entry) if f.endswith(".o"))
    meta = next(os.path.join(entry, f) for f in os.listdir(entry) if f.endswith(".meta"))
    if damage == "truncated":
        data = open(obj, "rb").read()
        open(obj, "wb").write(data[: len(data) // 3])
    elif damage == "garbage":
        open(obj, "wb").write(os.urandom(4096))
    elif damage == "empty":
        open(obj, "wb").close()
    elif damage == "swapped":  # a valid object of another module, named as this one
        other = next(os.path.join(root, f) for root, _, files in os.walk(REPO / ".cache" / "warp")
                     for f in files if f.endswith(".o") and "prepare.ops" in f)
        shutil.copyfile(other, obj)
    elif damage == "bad meta":
        open(meta, "w").write("{not json")
    else:
        os.unlink(meta)
    module.unload()
    said = []
    kernel_cache.load_module(wp, module, "cpu", said.append)
    assert _run(wp, probe) == [6.0, 12.0]
    if damage == "no meta":  # an incomplete entry: Warp compiles it itself
        assert said == []
    else:
        assert len(said) == 1 and "could not be loaded" in said[0] and "compiling them again" in said[0]
    # the entry is whole again: the next process loads it without a word
    module.unload()
    said.clear()
    kernel_cache.load_module(wp, module, "cpu", said.append)
    assert said == [] and _run(wp, probe) == [6.0, 12.0]
    json.load(open(next(os.path.join(entry, f) for f in os.listdir(entry) if f.endswith(".meta"))))


@pytest.mark.slow
def test_a_render_rebuilds_a_damaged_entry(tmp_path):
    """Through the command line: a garbage object in the cache costs one compile and a line."""
    from helpers import GOOD, write

    version = next(p.name for p in (REPO / ".cache" / "warp").iterdir() if p.is_dir())
    cache = tmp_path / "cache"
    shutil.copytree(REPO / ".cache" / "warp", cache)
    # a module every render loads at start (the device preparation's load only for large scenes)
    objects = [p for p in (cache / version).glob("wp_skeleton_blobs.backend.kernels.frame_*/*.o")]
    assert objects, "the suite's cache has no kernels.frame module"
    for obj in objects:
        obj.write_bytes(os.urandom(2048))
    scene = write(tmp_path, GOOD)
    env = dict(os.environ, SKELETON_BLOBS_KERNEL_CACHE=str(cache), WARP_CACHE_PATH="", SKELETON_BLOBS_PREBUILT="none")
    for run in range(2):
        out = tmp_path / f"o{run}.exr"
        p = subprocess.run([sys.executable, "-m", "skeleton_blobs", "render", scene, "--out", str(out),
                            "--device", "cpu"], env=env, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
        assert out.is_file()
        damaged = [line for line in p.stderr.splitlines() if "could not be loaded" in line]
        assert len(damaged) == (1 if run == 0 else 0), p.stderr
