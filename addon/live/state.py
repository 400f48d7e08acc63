"""What the live results keep between events: one `LiveState`, `LIVE`, and a `ViewState` per
viewport (and one for the Image). Nothing here draws or renders."""

import queue
import threading

SETTLE_SECONDS = 0.25  # a view unchanged this long gets its full-resolution render
# a settled view lit by the scene's lights (noisy at a sample or two: soft shadows, the world's
# occlusion) keeps adding samples to its picture, in doubling batches, up to this many
LIT_VIEWPORT_SAMPLES = 32


class ViewState:
    """One viewport region (or the Image): what was asked, what is shown, and its worker results."""

    def __init__(self):
        self.key = None
        self.changed_at = 0.0
        self.pending = False
        self.shown = None  # (key, scale, scene-linear rgba)
        self.shown_samples = 0  # the pixels' samples in the shown picture
        self.samples_target = 0  # how many it should have (more than its render's when lit)
        self.result_samples = 0
        self.texture = None  # (the shown tuple it was made from, GPUTexture)
        self.result = None
        self.scale_full = 1.0
        self.scale_moving = 0.35
        self.lock = threading.Lock()
        # the worker's renders land in these two in turn (pinned memory on CUDA, no copy after the
        # device's): the one that the shown result views stays untouched until it is replaced
        self._buffers = [None, None]

    def target_buffers(self, renderer, width: int, height: int):
        """Read-back buffers for the render in flight: not those the shown result views. Called
        by the worker while this view is pending, when `shown` cannot change."""
        shown = self.shown[2] if self.shown is not None else None
        first = self._buffers[0]
        slot = 1 if first is not None and first.holds(shown) else 0
        # every pass: the overlay draws against the viewport's depth (the Depth pass)
        self._buffers[slot] = renderer.host_buffers(width, height, rgba_only=False, reuse=self._buffers[slot])
        return self._buffers[slot]

    def collect(self) -> bool:
        with self.lock:
            if self.result is None:
                return False
            self.shown, self.result = self.result, None
            self.shown_samples = self.result_samples
            return True

    def wanted_scale(self, now: float, full: float, moving: float):
        """The resolution to render next, or None when nothing should be asked now.

        One render per view is in flight at a time. What is shown is stale when it was made
        for another key (the view or the scene changed since); then a low-resolution render
        while things keep changing, full resolution once they settle. A settled view shown at
        low resolution gets its full-resolution render.
        """
        if self.pending or self.key is None:
            return None
        settled = now - self.changed_at >= SETTLE_SECONDS
        if self.shown is None or self.shown[0] != self.key:
            return full if (self.shown is None or settled) else min(moving, full)
        if self.shown[1] < full and settled and self.shown[2] is not None:
            return full
        return None

    def wanted_refinement(self, now: float, full: float):
        """(first sample, samples) of the next batch that refines the shown picture, or None: a
        settled view shown at full resolution with fewer samples than its target."""
        if (self.pending or self.shown is None or self.shown[0] != self.key or self.shown[2] is None
                or self.shown[1] < full or now - self.changed_at < SETTLE_SECONDS
                or not 0 < self.shown_samples < self.samples_target):
            return None
        return self.shown_samples, min(self.shown_samples, self.samples_target - self.shown_samples)


class LiveState:
    """The live results' state: one instance (`LIVE`), reset when the add-on unregisters."""

    def __init__(self):
        self.version = 0  # bumped by every change of the scene; part of every view's key
        self.timer = False  # the main-thread timer (timer.tick) is registered
        self.draw_handle = None  # the overlay's SpaceView3D draw handler
        self.image_dirty = True  # the Image waits for a render of the current version
        self.error = None  # why the overlay cannot render the current settings (the sidebar shows it)
        self.views = {}  # region pointer -> ViewState
        self.image_view = ViewState()  # the Image's renders go through the worker like a viewport's
        self.sync_buffers = None  # image.update_image's read-back lands here; the Image copies it at once
        self.jobs = queue.Queue()  # (view, key, scale, ValidScene, device) for the worker; None stops it
        self.worker = None  # the worker thread
        self.display = {}  # the scene's display table and its texture (overlay.display_lut)

    def forget_views(self):
        """Regions and their data are new (a file was loaded, an undo step)."""
        self.views.clear()

    def reset(self):
        if self.worker is not None:
            self.jobs.put(None)
        self.__init__()


LIVE = LiveState()
