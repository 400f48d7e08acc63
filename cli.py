"""Command line: python -m skeleton_blobs render|mesh|volumes|doctor|kernels|bench ...

Bad input exits with code 2 and one clear line on stderr (a traceback only with --debug).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
DEVICE_FORM = re.compile(r"auto|cpu|cuda(:\d+)?", re.IGNORECASE)
BUILD_FORM = re.compile(r"(built|none|(\d+)[sf]*)")


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors as one line (exit 2) like every other bad input."""

    def error(self, message):
        raise UsageError(message)


def _check_scene_file(path: str) -> None:
    if not os.path.exists(path):
        raise UsageError(f"{path}: no such file")
    if os.path.isdir(path):
        raise UsageError(f"{path}: is a folder, not a scene file")
    if not os.path.isfile(path):
        raise UsageError(f"{path}: not a regular file (a scene is a .json or .blend file)")


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _check_counts(args) -> None:
    """--width, --height and --samples: whole numbers within the renderer's limits."""
    from .backend.scene import MAX_RESOLUTION, MAX_SAMPLES

    for name, hi in (("width", MAX_RESOLUTION), ("height", MAX_RESOLUTION), ("samples", MAX_SAMPLES)):
        v = getattr(args, name, None)
        if v is not None and not 1 <= v <= hi:
            raise UsageError(f"--{name}: must be between 1 and {hi}, got {v}")


def _check_device(device: str) -> None:
    if not DEVICE_FORM.fullmatch(device or ""):
        raise UsageError(f"--device: expected auto, cpu, cuda or cuda:N, got {device!r}")


def _progress_printer(label: str, lines: bool = False):
    """A progress callback: a bar redrawn in place on a terminal; with lines=True (--progress), a
    line per step also where stderr is a log or a pipe; otherwise None."""
    tty = sys.stderr.isatty()
    if not (tty or lines):
        return None
    start = time.perf_counter()

    def show(fraction: float):
        elapsed = time.perf_counter() - start
        if tty:
            bar = int(fraction * 30)
            sys.stderr.write(f"\r{label} [{'#' * bar}{'.' * (30 - bar)}] {fraction * 100:5.1f}%  {elapsed:6.1f}s")
            if fraction >= 1.0:
                sys.stderr.write("\n")
        else:
            sys.stderr.write(f"{label}: {fraction * 100:5.1f}% {elapsed:6.1f}s\n")
        sys.stderr.flush()

    return show


def _render_json(args) -> int:
    from .backend.files import check_output
    from .backend.output import PNG_TRANSFORM, exr_writer, png_writer, write_outputs
    from .backend.renderer import Renderer
    from .backend.sceneio import load_scene

    if not args.out.lower().endswith(".exr"):
        raise UsageError(f"--out: a JSON scene renders to one EXR file, got {args.out!r}")
    if args.png == "1":
        raise UsageError("--png: give the PNG's path for a JSON scene")
    if _same_file(args.out, args.scene):
        raise UsageError(f"--out: {args.out} is the scene file itself")
    if args.png and (_same_file(args.png, args.scene) or _same_file(args.png, args.out)):
        raise UsageError(f"--png: {args.png} is the scene file or the EXR itself")
    check_output(args.out, "EXR")  # every output can be written, before anything is rendered
    if args.png:
        check_output(args.png, "PNG")
    scene = load_scene(args.scene)  # validated, once
    if args.width or args.height or args.samples:
        scene = scene.with_render(args.width, args.height, args.samples)
    renderer = Renderer(args.device)
    w, h = scene.render.width, scene.render.height
    # progress for renders that take a while, or whenever --progress asks
    long = w * h * scene.render.samples >= 1 << 20
    progress = _progress_printer(f"rendering {w}x{h}", args.progress) if long or args.progress else None
    result = renderer.render(scene, progress=progress, background=scene.render.background)
    # both files or neither: a failure writing the PNG leaves the old EXR too
    write_outputs([(args.out, exr_writer(result, scene.pass_index))]
                  + ([(args.png, png_writer(result.rgba))] if args.png else []))
    print(f"{args.out}: {w}x{h}, {scene.num_objects} objects, {scene.render.samples} samples, "
          f"{result.timings['render_ms']:.1f} ms on {result.device}"
          + (f"; {args.png}: {PNG_TRANSFORM}" if args.png else ""))
    return 0


def _render_blend(args) -> int:
    if args.samples:
        raise UsageError("--samples: set the samples in the .blend (Scene > Skeleton Blobs > Quality)")
    if args.ray is not None:
        from .farm import render_on_ray

        return render_on_ray(args.scene, args.out, frames=args.frames, device=args.device, width=args.width,
                             height=args.height, png=bool(args.png), address=args.ray, workers=args.workers,
                             chunk=args.chunk, resume=args.resume)
    for name in ("workers", "chunk", "resume"):
        if getattr(args, name):
            raise UsageError(f"--{name}: only with --ray")
    from .addon.headless import render_blend

    return render_blend(args.scene, args.out, frames=args.frames, device=args.device,
                        width=args.width, height=args.height, png=bool(args.png))


def cmd_render(args) -> int:
    _check_scene_file(args.scene)
    _check_counts(args)
    _check_device(args.device)
    if args.scene.lower().endswith(".blend"):
        return _render_blend(args)
    if args.frames:
        raise UsageError("--frames: only for .blend files")
    if args.ray is not None or args.workers or args.chunk or args.resume:
        raise UsageError("--ray, --workers, --chunk and --resume: only for .blend files")
    return _render_json(args)


def cmd_doctor(args) -> int:
    from .doctor import run

    _check_device(args.device)
    if args.blend:
        _check_scene_file(args.blend)
    return run(args.blend, args.device)


def cmd_volumes(args) -> int:
    """Each blob's volume under contact against its volume at rest (a JSON scene)."""
    from .backend.renderer import Renderer
    from .backend.sceneio import load_scene

    _check_scene_file(args.scene)
    _check_device(args.device)
    if args.samples is not None and not 8 <= args.samples <= 256:
        raise UsageError(f"--samples: must be between 8 and 256, got {args.samples}")
    scene = load_scene(args.scene)
    volume, rest = Renderer(args.device).blob_volumes(scene, args.samples or 48)
    for name, v, r in zip(scene.names, volume, rest):
        print(f"{name}: {v:.6g} (at rest {r:.6g}, {100.0 * (v / r - 1.0):+.2f}%)")
    return 0


def cmd_mesh(args) -> int:
    """The deformed blobs as a mesh file (.ply, .obj, .glb) from a JSON scene or a .blend frame."""
    from .backend import mesh as _mesh
    from .backend.files import check_output
    from .backend.meshio import mesh_format, write_mesh
    from .backend.renderer import Renderer

    _check_scene_file(args.scene)
    _check_device(args.device)
    mesh_format(args.out)
    if _same_file(args.out, args.scene):
        raise UsageError(f"--out: {args.out} is the scene file itself")
    if args.voxel is not None:
        _mesh.check_voxel(args.voxel)
    if args.max_triangles is not None and args.max_triangles < 1:
        raise UsageError(f"--max-triangles: must be at least 1, got {args.max_triangles}")
    check_output(args.out, "mesh")
    if args.scene.lower().endswith(".blend"):
        from .addon.headless import blend_scene

        scene = blend_scene(args.scene, args.frame)
    else:
        if args.frame is not None:
            raise UsageError("--frame: only for .blend files")
        from .backend.sceneio import load_scene

        scene = load_scene(args.scene)
    t0 = time.perf_counter()
    mesh = _mesh.extract(Renderer(args.device), scene, voxel=args.voxel, separate=args.separate,
                         max_triangles=args.max_triangles or _mesh.DEFAULT_MAX_TRIANGLES)
    seconds = time.perf_counter() - t0
    write_mesh(mesh, args.out)
    print(f"{args.out}: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles, "
          f"{len(mesh.blobs())} blobs{' (separate)' if args.separate else ''}, voxel {mesh.voxel:.4g}, "
          f"{seconds * 1e3:.0f} ms")
    return 0


def cmd_simulate(args) -> int:
    """Bake Dynamics of a .blend over its frame range (or --frames), saved as a new .blend."""
    _check_scene_file(args.scene)
    _check_device(args.device)
    if not args.scene.lower().endswith(".blend"):
        raise UsageError("simulate: the scene must be a .blend")
    if not args.out.lower().endswith(".blend"):
        raise UsageError(f"--out: a .blend file, got {args.out}")
    if _same_file(args.out, args.scene):
        raise UsageError(f"--out: {args.out} is the scene file itself")
    from .addon.dynamics import simulate_blend

    return simulate_blend(args.scene, args.out, frames=args.frames, device=args.device)


def cmd_bench(args) -> int:
    from .backend.bench import main as bench_main

    if args.ray:
        from .farm import bench as ray_bench

        _check_scene_file(args.ray)
        print(f"# skeleton_blobs bench: {args.ray} over local Ray workers, {os.cpu_count()} CPU cores", flush=True)
        rows = ray_bench(args.ray, frames=args.ray_frames, device=args.device if args.device != "auto" else "cpu")
        if args.json:
            import json

            with open(args.json, "w") as fh:
                json.dump({"scene": args.ray, "cpus": os.cpu_count(), "rows": rows}, fh, indent=1)
        return 0

    _check_device(args.device)
    m = BUILD_FORM.fullmatch(args.build or "built")
    if not m or (m.group(2) is not None and not 1 <= int(m.group(2)) <= 255):
        raise UsageError(f"--build: expected a register cap from 1 to 255 with optional s and f (128f), "
                         f"got {args.build!r}")
    dilation = None
    if args.dilation not in (None, "auto"):
        try:
            dilation = tuple(int(v) for v in args.dilation.lower().split("x"))
            if len(dilation) != 2 or not all(1 <= v <= 64 for v in dilation):
                raise ValueError
        except ValueError:
            raise UsageError("--dilation: expected DXxDY with each from 1 to 64 (16x4), or auto; "
                             f"got {args.dilation!r}") from None
    for name in ("frames", "repeats"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise UsageError(f"--{name}: must be at least 1, got {getattr(args, name)}")

    return bench_main(device=args.device, quick=args.quick, out=args.json, plot=args.plot, only=args.only,
                      frames=args.frames, repeats=args.repeats, naive_budget=args.naive_budget, build=args.build,
                      first=args.first_render, meshes=args.mesh, prepare=args.prepare, dilation=dilation,
                      dynamics=args.dynamics)


def cmd_kernels(args) -> int:
    from .backend import prebuilt, prebuilt_build
    from .backend.checks import SceneError
    from .backend.device import warp

    wp = warp()
    if args.build:
        target = prebuilt.default_folder() if args.build == "default" else args.build
        out = prebuilt_build.build(target, cpu=not args.no_cpu, ptx_arch=None if args.no_cuda else prebuilt.PTX_ARCH,
                                   cubin_archs=() if args.no_cuda else prebuilt.CUBIN_ARCHS,
                                   log=lambda m: print(m, file=sys.stderr, flush=True), workers=args.jobs)
        _, files = prebuilt.describe_folder(out, wp.__version__)
        size = sum((out / rel).stat().st_size for rel in files)
        print(f"{out}: {len(files)} files, {size / 1e6:.1f} MB")
        return 0
    try:
        where, files = prebuilt.describe(wp)
    except ValueError as exc:
        raise SceneError(str(exc)) from None
    if where is None:
        print(f"no kernels shipped for Warp {wp.__version__} (the first render compiles them)")
        return 1
    print(f"{where}: {len(files)} files for Warp {wp.__version__}")
    for rel in sorted(files):
        print(f"  {rel}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m skeleton_blobs",
                                description="Contact-deforming skeleton blobs, ray cast with Warp.")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("render", help="render a JSON scene to EXR (+PNG), or a .blend to a folder")
    r.add_argument("scene", help="SCENE.json or SCENE.blend")
    r.add_argument("--out", required=True, help="OUT.exr for a JSON scene; a folder for a .blend")
    r.add_argument("--png", nargs="?", const="1", help="also write a display-referred PNG preview: PATH for a JSON "
                   "scene; for a .blend, a PNG beside every frame (no value)")
    r.add_argument("--device", default="auto", help="auto (default), cpu, cuda or cuda:N")
    r.add_argument("--width", type=int, help="override the scene's width")
    r.add_argument("--height", type=int, help="override the scene's height")
    r.add_argument("--samples", type=int, help="override the samples per pixel")
    r.add_argument("--frames", help="A-B or A: frame range of a .blend (default: the scene's)")
    r.add_argument("--progress", action="store_true",
                   help="a JSON scene: print progress lines even when stderr is not a terminal (logs, farms)")
    r.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="spread a .blend's frames over a Ray cluster (a local one without ADDRESS)")
    r.add_argument("--workers", type=int, help="with --ray: worker processes (default: one per CPU)")
    r.add_argument("--chunk", type=int, help="with --ray: frames per task (default: four tasks a worker)")
    r.add_argument("--resume", action="store_true", help="with --ray: keep the frames already in --out")
    r.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    r.set_defaults(func=cmd_render)

    d = sub.add_parser("doctor", help="preflight: versions, device, kernels, and whether a .blend renders with "
                                      "Skeleton Blobs (exit 1 when a render here would not be ours)")
    d.add_argument("--blend", help="a .blend to check as a farm worker would render it")
    d.add_argument("--device", default="auto", help="auto (default), cpu, cuda or cuda:N")
    d.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    d.set_defaults(func=cmd_doctor)

    v = sub.add_parser("volumes", help="each blob's volume under contact against its volume at rest")
    v.add_argument("scene", help="SCENE.json")
    v.add_argument("--device", default="auto", help="auto (default), cpu, cuda or cuda:N")
    v.add_argument("--samples", type=int, help="sampling cells along each axis of a blob's box (default 48)")
    v.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    v.set_defaults(func=cmd_volumes)

    m = sub.add_parser("mesh", help="the deformed blobs as a mesh: .ply, .obj or .glb")
    m.add_argument("scene", help="SCENE.json or SCENE.blend")
    m.add_argument("--out", required=True, help="OUT.ply, OUT.obj or OUT.glb")
    m.add_argument("--voxel", type=float, help="lattice spacing (default: the smallest blob radius / 16)")
    m.add_argument("--separate", action="store_true", help="each blob its own closed mesh, meeting on the contacts")
    m.add_argument("--frame", type=int, help="the frame of a .blend (default: its current frame)")
    m.add_argument("--max-triangles", type=int, help="refuse meshes larger than this (default 4 000 000)")
    m.add_argument("--device", default="auto", help="auto (default), cpu, cuda or cuda:N")
    m.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    m.set_defaults(func=cmd_mesh)

    s = sub.add_parser("simulate", help="Bake Dynamics of a .blend: the active blobs' keyframes, into a new .blend")
    s.add_argument("scene", help="SCENE.blend")
    s.add_argument("--out", required=True, help="BAKED.blend (a new file: the scene file is never overwritten)")
    s.add_argument("--frames", help="A-B or A: the frame range (default: the scene's)")
    s.add_argument("--device", default="cpu", help="cpu (default), auto, cuda or cuda:N")
    s.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    s.set_defaults(func=cmd_simulate)

    k = sub.add_parser("kernels", help="list the kernels shipped compiled, or build them (--build)")
    k.add_argument("--build", nargs="?", const="default", metavar="DIR",
                   help="compile them into DIR (default: kernels_prebuilt/ in the package, which the extension ships)")
    k.add_argument("--no-cpu", action="store_true", help="leave out the CPU objects")
    k.add_argument("--no-cuda", action="store_true", help="leave out PTX and CUBINs")
    k.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="compiles at once, a module of a target each, in a process of its own (default: one per CPU "
                        "core)")
    k.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    k.set_defaults(func=cmd_kernels)

    b = sub.add_parser("bench", help="benchmark the fast path against the naive reference")
    b.add_argument("--device", default="auto", help="auto (default), cpu, cuda or cuda:N")
    b.add_argument("--quick", action="store_true", help="small CPU-friendly set (under two minutes)")
    b.add_argument("--json", help="write the results as JSON here")
    b.add_argument("--plot", help="write the frame-time plot (PNG) here")
    b.add_argument("--only", action="append",
                   help="run only the cases whose name contains this, or ends with it followed by $ (repeatable)")
    b.add_argument("--frames", type=int, help="frames of motion per case (default 3)")
    b.add_argument("--repeats", type=int, help="timed launches per frame (default 5, quick 3)")
    b.add_argument("--build", help="another build of the render kernel: a CUDA register cap, with s for shared-memory "
                                   "spilling and f for fast math (128f)")
    b.add_argument("--dilation", help="the frame kernel's tile dilation, DXxDY (1x1: plain 8x4 tiles), or auto "
                   "(default: the renderer's)")
    b.add_argument("--prepare", choices=("auto", "device", "host"), default="auto",
                   help="where a frame is prepared: auto (default: the renderer's choice), device (all of it on the "
                        "render device) or host (numpy, with the pair search and grid on the device)")
    b.add_argument("--mesh", action="store_true", help="only the mesh cases (the deformed blobs as triangles, "
                   "60 and 1 000 skeletons at the default voxel)")
    b.add_argument("--dynamics", action="store_true", help="only the dynamics cases: a pile of blobs settling on "
                   "the ground, frames simulated per second (500 blobs; 10 000 on CUDA)")
    b.add_argument("--first-render", action="store_true", help="only the first render of a fresh process "
                   "(640x360, CPU, empty kernel cache), with the shipped kernels and without")
    b.add_argument("--ray", metavar="SCENE.blend", help="only the farm case: the .blend's frames over 1, 2 and 4 "
                   "local Ray workers (frames per second, parallel efficiency)")
    b.add_argument("--ray-frames", default="1-24", help="with --ray: the frames (default 1-24)")
    b.add_argument("--naive-budget", type=float, help="seconds the naive reference may take per case "
                   "(default 20 quick, 60 CUDA, 120 CPU)")
    b.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    b.set_defaults(func=cmd_bench)
    return p


def _one_line(text) -> str:
    from .backend.checks import printable

    return printable(" ".join(ln.strip() for ln in str(text).splitlines() if ln.strip()), limit=400)


def _os_error(exc: OSError) -> str:
    if exc.filename and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc.strerror or exc)


def main(argv=None) -> int:
    debug = "--debug" in (sys.argv[1:] if argv is None else argv)
    try:
        from .backend.checks import SceneError

        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except (SceneError, UsageError) as exc:
        if debug:
            raise
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted: no output was replaced", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        if debug:
            raise
        print(f"error: {_one_line(_os_error(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
