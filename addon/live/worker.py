"""The overlay's and the Image's renders, on a worker thread, so that the UI never waits.

The main thread validates a snapshot and submits it for a view; the worker keeps only the
newest request of each view, renders it and leaves the result in the view for the main thread
to collect (timer.tick, the draw callback).
"""

import queue
import threading

from .. import runtime
from .state import LIVE


def _loop(jobs: "queue.Queue"):
    while True:
        job = jobs.get()
        if job is None:
            return
        latest = {id(job[0]): job}  # keep only the newest request of each view
        while True:
            try:
                j = jobs.get_nowait()
            except queue.Empty:
                break
            if j is None:
                return
            latest[id(j[0])] = j
        for view, key, scale, snap, device, background, first in latest.values():
            samples = first + snap.render.samples
            try:
                r = runtime.get_renderer(device, "overlay")
                into = view.target_buffers(r, snap.render.width, snap.render.height)
                res = r.render(snap, bottom_up=True, rgba_only=False, into=into, background=background,
                               first_sample=first)
                rgba = res.rgba
                depth = res.depth.copy() if first == 0 else None  # (the data passes come with sample 0)
                shown = view.shown  # (it stays while this view is pending)
                if first > 0 and shown is not None and shown[0] == key and shown[2] is not None:
                    # more samples of the shown picture: the mean of all (into the other buffer)
                    rgba *= snap.render.samples / samples
                    rgba += shown[2] * (first / samples)
                    depth = shown[3]
                elif first > 0:
                    samples = 0  # the view moved on: nothing to refine
                out = (key, scale, rgba, depth)
            except Exception as exc:  # never let the worker die; show nothing for this key
                print(f"Skeleton Blobs overlay: {exc}")
                out = (key, scale, None, None)
            with view.lock:
                view.result = out
                view.result_samples = samples
                view.pending = False


def submit(view, key, scale, snap, device: str, background=(0.0, 0.0, 0.0, 0.0), first_sample: int = 0):
    """Render `snap` (a ValidScene) for `view` on the worker thread, over `background`; from
    first_sample on, its samples are added to the shown picture's."""
    from .timer import ensure_timer

    if LIVE.worker is None or not LIVE.worker.is_alive():
        LIVE.worker = threading.Thread(target=_loop, args=(LIVE.jobs,), name="skeleton-blobs-overlay", daemon=True)
        LIVE.worker.start()
    view.pending = True
    LIVE.jobs.put((view, key, scale, snap, device, background, int(first_sample)))
    ensure_timer()
