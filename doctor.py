"""Preflight for a machine that is to render Skeleton Blobs (a farm worker, a new workstation):

    python -m skeleton_blobs doctor [--blend SCENE.blend] [--device auto|cpu|cuda]

It reports the versions, the kernel cache, the device a render will use and whether the kernels
are compiled (it compiles them if not, so that the first frame does not pay for it), and with
--blend whether that file renders with Skeleton Blobs at all (a worker without the extension, or
a file saved with another engine, renders EEVEE frames silently). Exit 0 when a render here would
be Skeleton Blobs', 1 when it would not, 2 for bad arguments. Inside Blender the same checks run
as the operator skeleton_blobs.doctor (see the README's farm section).
"""

from __future__ import annotations

import os
import platform
import sys
import time


class Report:
    """Lines of a check, and whether any of them failed."""

    def __init__(self, out=print):
        self.out = out
        self.failed = []

    def ok(self, what: str, detail: str):
        self.out(f"  ok    {what}: {detail}")

    def note(self, what: str, detail: str):
        self.out(f"  note  {what}: {detail}")

    def fail(self, what: str, detail: str):
        self.failed.append(f"{what}: {detail}")
        self.out(f"  FAIL  {what}: {detail}")


def _version(module: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(module)
    except Exception:
        return None


def check_environment(report: Report):
    import numpy

    report.ok("python", f"{platform.python_version()} ({sys.executable})")
    report.ok("numpy", numpy.__version__)
    warp_version, exr = _version("warp-lang"), _version("OpenEXR")
    report.ok("warp", warp_version) if warp_version else report.fail("warp", "warp-lang is not installed")
    report.ok("OpenEXR", exr) if exr else report.fail("OpenEXR", "OpenEXR is not installed (EXR output)")


def check_renderer(report: Report, device: str):
    """The kernel cache, the device and the kernels: returns the Renderer, or None."""
    from warp import config as warp_config

    from .backend import kernel_cache
    from .backend.checks import SceneError
    from .backend.device import warp

    notices = []
    try:
        cache = kernel_cache.choose(notices.append, warp_config.version)
    except SceneError as exc:
        report.fail("kernel cache", str(exc))
        return None
    wp = warp(notices.append, cache)  # the folder chosen (a fallback, maybe)
    root = wp.config.kernel_cache_dir or cache
    before = _compiled_modules(root)
    t0 = time.perf_counter()
    try:
        from .backend.renderer import Renderer

        renderer = Renderer(device, notice=notices.append)
    except SceneError as exc:
        report.fail("device", str(exc))
        return None
    seconds = time.perf_counter() - t0
    for msg in notices:
        report.note("notice", msg)
    report.ok("kernel cache", root)
    report.ok("device", renderer.device + ("" if renderer.device != "cpu" or device.lower() == "cpu"
                                             else " (no CUDA device: the CPU renders)"))
    from .backend import device as _device

    seeded = _device.seed_report
    if seeded is not None and (seeded.folder or seeded.error):
        (report.note if seeded.error or seeded.rejected else report.ok)("shipped kernels", seeded.summary())
    compiled = _compiled_modules(root) - before
    if compiled:
        report.note("kernels", f"compiled now, in {seconds:.1f} s ({len(compiled)} modules); later starts load them")
    else:
        report.ok("kernels", f"ready, loaded from the cache in {seconds:.1f} s")
    return renderer


def _compiled_modules(root: str) -> set:
    """The kernel cache's module folders that Warp compiled here (it writes the source beside
    the binary; the kernels the package ships come without it)."""
    return {dirpath for dirpath, _, names in os.walk(root) if any(n.endswith((".cpp", ".cu")) for n in names)}


def run(blend: str | None = None, device: str = "auto", out=print) -> int:
    report = Report(out)
    out("Skeleton Blobs doctor")
    check_environment(report)
    renderer = None
    if not report.failed:
        renderer = check_renderer(report, device)
    bpy_version = None
    try:
        import bpy

        bpy_version = bpy.app.version_string
        report.ok("Blender (bpy)", bpy_version)
    except ImportError:
        (report.fail if blend else report.note)("Blender (bpy)", "not installed: .blend files cannot be rendered")
    if blend and bpy_version:
        from .addon.headless import ensure_registered

        ensure_registered()
        try:
            bpy.ops.wm.open_mainfile(filepath=os.path.abspath(blend), load_ui=False)
        except RuntimeError as exc:
            report.fail("file", f"{blend}: cannot open it ({str(exc).strip().splitlines()[-1]})")
        else:
            from .addon.preflight import check_scene

            check_scene(report, bpy.context.scene, bpy.context.evaluated_depsgraph_get(), renderer)
    if report.failed:
        out(f"result: a render here would not be Skeleton Blobs' ({len(report.failed)} problem(s))")
        return 1
    out("result: ready")
    return 0
