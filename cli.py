"""Command line: python -m skeleton_blobs render|bench ...

Bad input exits with code 2 and one clear line on stderr (a traceback only with --debug).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

EXIT_BAD_INPUT = 2


class UsageError(Exception):
    pass


def _progress_printer(label: str):
    """A progress callback for terminals (None when stderr is not a TTY)."""
    if not sys.stderr.isatty():
        return None
    start = time.perf_counter()

    def show(fraction: float):
        bar = int(fraction * 30)
        sys.stderr.write(f"\r{label} [{'#' * bar}{'.' * (30 - bar)}] {fraction * 100:5.1f}%  "
                         f"{time.perf_counter() - start:6.1f}s")
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def _render_json(args) -> int:
    from .backend.output import write_exr, write_png
    from .backend.renderer import Renderer
    from .backend.sceneio import load_scene

    if not args.out.lower().endswith(".exr"):
        raise UsageError(f"--out: a JSON scene renders to one EXR file, got {args.out!r}")
    scene = load_scene(args.scene)  # validated, once
    if args.width or args.height or args.samples:
        scene = scene.with_render(args.width, args.height, args.samples)
    renderer = Renderer(args.device)
    w, h = scene.render.width, scene.render.height
    # progress only for renders that take a while
    progress = _progress_printer(f"rendering {w}x{h}") if w * h * scene.render.samples >= 1 << 20 else None
    result = renderer.render(scene, progress=progress)
    write_exr(result, args.out)
    if args.png:
        if args.png == "1":
            raise UsageError("--png: give the PNG's path for a JSON scene")
        write_png(result.rgba, args.png)
    print(f"{args.out}: {w}x{h}, {scene.num_objects} objects, {scene.render.samples} samples, "
          f"{result.timings['render_ms']:.1f} ms on {result.device}")
    return 0


def _render_blend(args) -> int:
    from .addon.headless import render_blend

    if args.samples:
        raise UsageError("--samples: set the samples in the .blend (Scene > Skeleton Blobs > Quality)")
    return render_blend(args.scene, args.out, frames=args.frames, device=args.device,
                        width=args.width, height=args.height, png=bool(args.png))


def cmd_render(args) -> int:
    if not os.path.isfile(args.scene):
        raise UsageError(f"{args.scene}: no such file")
    if args.scene.lower().endswith(".blend"):
        return _render_blend(args)
    if args.frames:
        raise UsageError("--frames: only for .blend files")
    return _render_json(args)


def cmd_bench(args) -> int:
    from .backend.bench import main as bench_main

    return bench_main(device=args.device, quick=args.quick, out=args.json, plot=args.plot, only=args.only,
                      frames=args.frames, repeats=args.repeats, naive_budget=args.naive_budget, build=args.build)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m skeleton_blobs",
                                description="Contact-deforming skeleton blobs, ray cast with Warp.")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)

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
    r.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    r.set_defaults(func=cmd_render)

    b = sub.add_parser("bench", help="benchmark the fast path against the naive reference")
    b.add_argument("--device", default="auto", help="auto (default), cpu, cuda or cuda:N")
    b.add_argument("--quick", action="store_true", help="small CPU-friendly set (under two minutes)")
    b.add_argument("--json", help="write the results as JSON here")
    b.add_argument("--plot", help="write the frame-time plot (PNG) here")
    b.add_argument("--only", action="append", help="run only the cases whose name contains this (repeatable)")
    b.add_argument("--frames", type=int, help="frames of motion per case (default 3)")
    b.add_argument("--repeats", type=int, help="timed launches per frame (default 5, quick 3)")
    b.add_argument("--build", help="another build of the render kernel: a CUDA register cap, with s for shared-memory "
                                   "spilling and f for fast math (128f)")
    b.add_argument("--naive-budget", type=float, help="seconds the naive reference may take per case "
                   "(default 20 quick, 60 CUDA, 120 CPU)")
    b.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    b.set_defaults(func=cmd_bench)
    return p


def main(argv=None) -> int:
    from .backend.scene import SceneError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (SceneError, UsageError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted: no output was replaced", file=sys.stderr)
        return 130
    except OSError as exc:
        if args.debug:
            raise
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
