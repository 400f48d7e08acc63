"""A .blend's frames over a Ray cluster (`ray` from PyPI): the engine studios' pipelines already
run, not a scheduler of our own.

    python -m skeleton_blobs render SCENE.blend --out DIR --frames 1-240 --ray [ADDRESS]
                                   [--workers N] [--chunk N] [--resume]

The driver splits the frames into chunks and keeps one Ray actor per worker busy. An actor is a
process that loads bpy, the add-on and the .blend once, so its kernel cache stays loaded, and
renders a chunk frame by frame: Blender writes each frame into the actor's staging folder inside
DIR, and it is renamed into DIR (`frame_####.exr`, the names of a single-process render), so a
frame is on disk whole or not at all. A frame already there is not rendered again. When a worker
dies, its chunk goes back to the queue, less the frames it finished, and a new worker takes its
place (up to MAX_REPLACEMENTS). With --resume, frames already in DIR are skipped from the start;
without it they are rendered again and replaced. Without an address, a local Ray cluster is
started with room for the workers.
"""

from __future__ import annotations

import os
import sys
import time
from collections import deque

from .backend.scene import SceneError

MAX_REPLACEMENTS = 8  # workers started in place of dead ones, per job
CHUNKS_PER_WORKER = 4  # the default chunk size spreads the frames into this many chunks a worker


class FrameWorker:
    """One worker process: bpy with the .blend open, rendering chunks of frames (a Ray actor)."""

    def __init__(self, package: str, blend: str, out_dir: str, device: str, width, height, png: bool):
        import importlib
        import tempfile

        self.error = None
        try:
            headless = importlib.import_module(f"{package}.addon.headless")
            self.headless = headless
            self.scene = headless.open_for_render(blend, device, width, height)
            self.out_dir = out_dir
            self.png = png
            self.staging = tempfile.mkdtemp(prefix=f"{headless.STAGING}{os.getpid()}-", dir=out_dir)
            headless.configure_output(self.scene, self.staging)
        except Exception as exc:  # reported by ready(): the driver stops with this message
            self.error = str(exc) if isinstance(exc, SceneError) else f"{type(exc).__name__}: {exc}"

    def ready(self):
        """(pid, error or None, the scene's frame range, the staging folder)."""
        if self.error:
            return os.getpid(), self.error, None, None
        return os.getpid(), None, (self.scene.frame_start, self.scene.frame_end), self.staging

    def render(self, frames: list, since: float) -> list:
        """Render the frames, less those in the output folder written at `since` (epoch seconds)
        or later (by this job: a worker that died had finished them); returns those it rendered."""
        import bpy

        done = []
        scene = self.scene
        for f in frames:
            final = os.path.join(self.out_dir, f"frame_{f:04d}.exr")
            if _written_since(final, since):
                continue
            scene.frame_start = scene.frame_end = f
            bpy.ops.render.render(animation=True)
            written = scene.render.frame_path(frame=f)
            if not os.path.exists(written):
                raise RuntimeError(f"Blender did not write frame {f}")
            if self.png:
                png = os.path.splitext(written)[0] + ".png"
                self.headless.combined_to_png(written, png, scene)
                os.replace(png, os.path.splitext(final)[0] + ".png")
            os.replace(written, final)
            done.append(f)
        return done


def _written_since(path: str, since: float) -> bool:
    try:
        return os.stat(path).st_mtime >= since
    except OSError:
        return False


def _chunks(frames: list, size: int) -> list:
    return [frames[i:i + size] for i in range(0, len(frames), size)]


def render_on_ray(path, out_dir, frames=None, device="auto", width=None, height=None, png=False, address=None,
                  workers=None, chunk=None, resume=False, log=print, stats=None) -> int:
    """Render a .blend's frames on a Ray cluster (see the module's docstring). `stats`, when
    given, receives the seconds to start the workers and to render the frames."""
    import shutil

    from .addon.headless import check_arguments, parse_frames, remove_stale_staging

    check_arguments(path, out_dir, frames, device, width, height)
    try:
        import ray
        from ray.exceptions import RayActorError, RayTaskError
    except ImportError:
        raise SceneError("--ray needs Ray: pip install ray") from None
    if workers is not None and workers < 1:
        raise SceneError(f"--workers: must be at least 1, got {workers}")
    if chunk is not None and chunk < 1:
        raise SceneError(f"--chunk: must be at least 1, got {chunk}")
    path = os.path.abspath(path)
    out_dir = os.path.abspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    remove_stale_staging(out_dir)
    local = address in (None, "", "local")
    n = workers or (os.cpu_count() or 1)
    if local:  # the workers inherit the driver's environment (its kernel cache among it)
        ray.init(num_cpus=max(n, os.cpu_count() or 1), include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
    else:
        ray.init(address=address, log_to_driver=False, configure_logging=False)
    package = __name__.rsplit(".", 1)[0]
    actor_cls = ray.remote(num_cpus=1, max_restarts=0)(FrameWorker)
    args = (package, path, out_dir, device or "auto", width, height, bool(png))
    staging_dirs = set()
    t0 = time.perf_counter()
    since = 0.0 if resume else time.time() - 1.0  # mtime resolution: a second's margin (a frame takes longer)
    try:
        def start():
            actor = actor_cls.remote(*args)
            pid, error, scene_range, staging = ray.get(actor.ready.remote())
            if error:
                raise SceneError(f"{path}: {error}")
            staging_dirs.add(staging)
            return actor, pid, scene_range

        pool = [start() for _ in range(n)]
        log(f"workers: {', '.join(str(pid) for _, pid, _ in pool)}")
        sys.stdout.flush()
        if frames:
            a, b = parse_frames(frames)
        else:
            a, b = pool[0][2]
        wanted = list(range(a, b + 1))
        final = lambda f: os.path.join(out_dir, f"frame_{f:04d}.exr")  # noqa: E731
        # without --resume every frame is rendered again, an old one replaced only by its new one
        to_render = [f for f in wanted if not (resume and os.path.exists(final(f)))]
        if len(to_render) < len(wanted):
            log(f"skipping {len(wanted) - len(to_render)} frame(s) already in {out_dir}")
        t_ready = time.perf_counter()
        size = chunk or max(1, -(-len(to_render) // (n * CHUNKS_PER_WORKER)))
        queue = deque(_chunks(to_render, size))
        running = {}
        replaced = 0
        finished = len(wanted) - len(to_render)

        def submit(actor, pid):
            if queue:
                part = queue.popleft()
                running[actor.render.remote(part, since)] = (actor, pid, part)

        for actor, pid, _ in pool:
            submit(actor, pid)
        while running:
            ready, _ = ray.wait(list(running), num_returns=1)
            actor, pid, part = running.pop(ready[0])
            try:
                done = ray.get(ready[0])
            except RayActorError:
                left = [f for f in part if not _written_since(final(f), since)]
                log(f"worker {pid} died; {len(left)} frame(s) of its chunk go to another")
                if left:
                    queue.appendleft(left)
                if replaced >= MAX_REPLACEMENTS:
                    if not running:
                        raise SceneError(f"{path}: {replaced} workers died; stopping") from None
                    continue
                replaced += 1
                actor, pid, _ = start()
                log(f"worker {pid} started")
                submit(actor, pid)
                continue
            except RayTaskError as exc:
                cause = getattr(exc, "cause", None) or exc
                raise SceneError(f"{path}: {str(cause).strip().splitlines()[-1]}") from None
            finished += len(done)
            span = f"frame {part[0]}" if len(part) == 1 else f"frames {part[0]}-{part[-1]}"
            log(f"{span} done on worker {pid} ({finished}/{len(wanted)}, "
                f"{time.perf_counter() - t0:.1f} s)")
            sys.stdout.flush()
            submit(actor, pid)
        missing = [f for f in wanted if not _written_since(final(f), since)]
        if missing:
            raise SceneError(f"{path}: frame {missing[0]} was not written")
        if stats is not None:
            stats.update(start_s=t_ready - t0, render_s=time.perf_counter() - t_ready, frames=len(to_render), workers=n)
    finally:
        ray.shutdown()
        for d in staging_dirs:
            shutil.rmtree(d, ignore_errors=True)
    log(f"{out_dir}: {len(wanted)} frame(s) {wanted[0]}-{wanted[-1]} of {os.path.basename(path)} on {n} Ray "
        f"worker(s), {time.perf_counter() - t0:.1f} s")
    return 0


def bench(blend, frames="1-24", workers=(1, 2, 4), width=None, height=None, device="cpu", log=print) -> list:
    """Frames per second of an animation on 1, 2 and 4 local Ray workers (start-up apart), and
    the parallel efficiency against one worker."""
    import tempfile

    rows = []
    for n in workers:
        with tempfile.TemporaryDirectory(prefix="skeleton_blobs_ray_bench_") as out:
            stats = {}
            render_on_ray(blend, out, frames=frames, device=device, width=width, height=height, workers=n,
                          log=lambda m: None, stats=stats)
        fps = stats["frames"] / stats["render_s"]
        row = {"workers": n, "frames": stats["frames"], "start_s": stats["start_s"], "render_s": stats["render_s"],
               "fps": fps, "efficiency": fps / (n * rows[0]["fps"]) if rows else 1.0}
        rows.append(row)
        log(f"{n} worker(s): {row['fps']:.2f} frames/s ({row['frames']} frames in {row['render_s']:.1f} s, "
            f"start-up {row['start_s']:.1f} s), parallel efficiency {row['efficiency']:.2f}")
    return rows
