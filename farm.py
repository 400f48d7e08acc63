"""A .blend's frames over a Ray cluster (`ray` from PyPI): the engine studios' pipelines already
run, not a scheduler of our own.

    python -m skeleton_blobs render SCENE.blend --out DIR --frames 1-240 --ray [ADDRESS]
                                   [--workers N] [--chunk N] [--resume]

The driver splits the frames into chunks and keeps one Ray actor per worker busy. An actor is a
process that loads bpy, the add-on and the .blend once, so its kernel cache stays loaded, and
renders a chunk frame by frame: Blender writes each frame into the actor's staging folder inside
DIR, and it is renamed into the job's staging folder (`frame_####.exr`, the names of a
single-process render), so a frame is there whole or not at all. When a worker dies, its chunk
goes back to the queue, less the frames it finished, and a new worker takes its place (up to
MAX_REPLACEMENTS). Once every frame is rendered they all move into DIR. A job that fails replaces
no file of DIR: the frames it finished that DIR lacks are moved in (a later --resume skips them),
the others are dropped. With --resume, frames already in DIR are skipped from the start; without
it they are rendered again and replaced. Without an address, a local Ray cluster is started with
room for the workers; an address that answers nothing fails within CONNECT_TIMEOUT_S.
"""

from __future__ import annotations

import os
import sys
import time
from collections import deque

from .backend.checks import SceneError

MAX_REPLACEMENTS = 8  # workers started in place of dead ones, per job
CONNECT_TIMEOUT_S = 20  # how long a cluster address may take to answer
CHUNKS_PER_WORKER = 4  # the default chunk size spreads the frames into this many chunks a worker


class FrameWorker:
    """One worker process: bpy with the .blend open, rendering chunks of frames (a Ray actor)."""

    def __init__(self, package: str, blend: str, out_dir: str, job_dir: str, device: str, width, height,
                 png: bool):
        import importlib

        self.error = None
        try:
            headless = importlib.import_module(f"{package}.addon.headless")
            files = importlib.import_module(f"{package}.backend.files")
            self.headless = headless
            self.scene = headless.open_for_render(blend, device, width, height)
            self.job_dir = job_dir
            self.png = png
            self.staging = files.make_staging(out_dir, headless.STAGING)
            headless.configure_output(self.scene, self.staging)
        except Exception as exc:  # reported by ready(): the driver stops with this message
            self.error = str(exc) if isinstance(exc, SceneError) else f"{type(exc).__name__}: {exc}"

    def ready(self):
        """(pid, error or None, the scene's frame range, the staging folder)."""
        if self.error:
            return os.getpid(), self.error, None, None
        return os.getpid(), None, (self.scene.frame_start, self.scene.frame_end), self.staging

    def render(self, frames: list) -> list:
        """Render the frames into the job's folder, less those already there (a worker that died
        had finished them); returns those it rendered."""
        import bpy

        done = []
        scene = self.scene
        for f in frames:
            final = os.path.join(self.job_dir, frame_name(f))
            if os.path.exists(final):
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


def frame_name(frame: int) -> str:
    return f"frame_{frame:04d}.exr"


def _move_in(job_dir: str, out_dir: str, replace: bool) -> int:
    """Move the frames (and their previews) from the job's folder into out_dir: all of them, or
    with replace=False only those whose EXR replaces nothing. Returns the frames moved."""
    moved = 0
    for name in sorted(os.listdir(job_dir)):
        stem, ext = os.path.splitext(name)
        if ext != ".exr":
            continue
        if not replace and os.path.exists(os.path.join(out_dir, name)):
            continue
        for part in (name, stem + ".png"):
            if os.path.exists(os.path.join(job_dir, part)):
                os.replace(os.path.join(job_dir, part), os.path.join(out_dir, part))
        moved += 1
    return moved


def _connect(ray, address: str):
    """ray.init(address) that fails in one line when nothing answers within CONNECT_TIMEOUT_S,
    instead of Ray's minutes of retries."""
    import socket

    host, _, port = address.rpartition(":")
    if host and port.isdigit() and "://" not in address:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S):
                pass
        except OSError as exc:
            raise SceneError(f"--ray {address}: no Ray cluster answers there ({exc.strerror or exc})") from None
    try:
        ray.init(address=address, log_to_driver=False, configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SceneError(f"--ray {address}: cannot connect ({first})") from None


def _chunks(frames: list, size: int) -> list:
    return [frames[i:i + size] for i in range(0, len(frames), size)]


def render_on_ray(path, out_dir, frames=None, device="auto", width=None, height=None, png=False, address=None,
                  workers=None, chunk=None, resume=False, log=print, stats=None) -> int:
    """Render a .blend's frames on a Ray cluster (see the module's docstring). `stats`, when
    given, receives the seconds to start the workers and to render the frames."""
    import shutil

    from .addon.frames import parse_frames
    from .addon.headless import STAGING, check_arguments, remove_stale_staging
    from .backend.files import make_staging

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
        _connect(ray, address)
    package = __name__.rsplit(".", 1)[0]
    actor_cls = ray.remote(num_cpus=1, max_restarts=0)(FrameWorker)
    job_dir = make_staging(out_dir, STAGING)  # every frame of this job, until all are rendered
    args = (package, path, out_dir, job_dir, device or "auto", width, height, bool(png))
    staging_dirs = {job_dir}
    t0 = time.perf_counter()
    succeeded = False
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
        staged = lambda f: os.path.exists(os.path.join(job_dir, frame_name(f)))  # noqa: E731
        # without --resume every frame is rendered again, an old one replaced only by its new one
        to_render = [f for f in wanted if not (resume and os.path.exists(os.path.join(out_dir, frame_name(f))))]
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
                running[actor.render.remote(part)] = (actor, pid, part)

        for actor, pid, _ in pool:
            submit(actor, pid)
        while running:
            ready, _ = ray.wait(list(running), num_returns=1)
            actor, pid, part = running.pop(ready[0])
            try:
                done = ray.get(ready[0])
            except RayActorError:
                left = [f for f in part if not staged(f)]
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
                lines = [ln.strip() for ln in str(cause).splitlines() if ln.strip()]
                text = (lines[-1] if lines else type(cause).__name__).removeprefix("Error: ")
                raise SceneError(text if text.startswith(f"{path}:") else f"{path}: {text}") from None
            finished += len(done)
            span = f"frame {part[0]}" if len(part) == 1 else f"frames {part[0]}-{part[-1]}"
            log(f"{span} done on worker {pid} ({finished}/{len(wanted)}, "
                f"{time.perf_counter() - t0:.1f} s)")
            sys.stdout.flush()
            submit(actor, pid)
        missing = [f for f in to_render if not staged(f)]
        if missing:
            raise SceneError(f"{path}: frame {missing[0]} was not written")
        _move_in(job_dir, out_dir, replace=True)
        succeeded = True
        if stats is not None:
            stats.update(start_s=t_ready - t0, render_s=time.perf_counter() - t_ready, frames=len(to_render), workers=n)
    finally:
        ray.shutdown()
        if not succeeded and os.path.isdir(job_dir):
            kept = _move_in(job_dir, out_dir, replace=False)
            if kept:
                log(f"kept {kept} finished frame(s) that replace nothing in {out_dir} (--resume skips them)")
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
