"""The Warp renderer: scene in, result arrays out.

    renderer = Renderer("auto")            # CUDA when present, else CPU (one-line notice)
    result = renderer.render(scene)        # RenderResult: rgba, depth, normal, object_id

Data flows one way: Scene -> validate (a ValidScene) -> prepare() (host arrays, `prepare/host.py`)
-> device arrays (`upload.py`) -> one fused kernel launch (`launch.py`, `kernels/`) ->
read-back (`buffers.py`). A frame whose skeletons did not change since the last one (the
camera or the image did) reuses the last prepared and uploaded frame.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from . import kernel_cache, queries, volume
from . import lighting as _lighting
from . import upload as _upload
from .buffers import DeviceOutputs, HostBuffers, RenderResult
from .camera import CameraMatrices, camera_matrices
from .checks import SceneError
from .device import cuda_available, init_lock, resolve_device, warp
from .launch import Launcher, tile_threads
from .meshtrace import MeshTracer
from .prepare import Frame, NumpyOps, prepare, scene_fingerprint
from .scene import Scene, ValidScene
from .scene import valid_scene as _valid

__all__ = ["Renderer", "RenderResult", "HostBuffers", "cuda_available", "resolve_device", "warp"]


def _check_window(window, width: int, height: int):
    """(x0, y0, w, h) inside a width x height image, or None for all of it."""
    if window is None:
        return None
    try:
        x0, y0, w, h = (int(v) for v in window)
    except (TypeError, ValueError):
        raise SceneError(f"window: expected (x0, y0, width, height), got {window!r}") from None
    if not (0 <= x0 and 0 <= y0 and w >= 1 and h >= 1 and x0 + w <= width and y0 + h <= height):
        raise SceneError(f"window: ({x0}, {y0}, {w}, {h}) is not inside the {width}x{height} image")
    return x0, y0, w, h


def _check_background(background):
    c = np.asarray(background, np.float64).ravel()
    if c.shape != (4,) or not np.all(np.isfinite(c)) or np.any(c < 0) or c[3] > 1:
        raise SceneError(f"background: expected premultiplied r, g, b, a >= 0 with a <= 1, got {background!r}")
    return tuple(c.tolist())


def frame_kernel(device: str, lit: bool = False, full: bool = False, build: str | None = None,
                 exact: bool = False):
    """The frame kernel a Renderer on `device` launches, studio or lit by the scene's lights, plain
    or full (with meshes and material programs), for a frame marched by the paper's lattice or
    exactly (kernels.frame): on CUDA the build `build` names, by default its tuned one
    (kernels.CUDA_RENDER_BUILD; `bench --build` names others), a plain one carrying that marcher
    alone (the other's registers spill); on the CPU as written, both marchers in one kernel (its
    LLVM build is 4-8% faster so, BENCHMARKS.md)."""
    from . import kernels

    return kernels.render_kernel_build("built" if device == "cpu" else build or kernels.CUDA_RENDER_BUILD, lit,
                                       full, marcher(device, full, exact))


def marcher(device: str, full: bool, exact: bool):
    """The marcher a frame kernel carries (kernels.render_kernel): None for the scene's choice at run
    time (on the CPU, and in a full kernel), else exact marching's (True) or the lattice's (False)."""
    return None if device == "cpu" or full else bool(exact)


def kernel_modules(wp, device: str, lit: bool = True) -> list:
    """The Warp modules a Renderer on `device` loads, in order (prebuilt.py ships these); with `lit`
    also those it loads when first needed, last: the exact, full and lit frame kernels' (at the
    first frame marched exactly, with meshes or material programs, or lit), exact marching's
    tapers (at its first exactly marched frame with tapered lines), the preparation's on the
    device (at the first frame that takes them: on CUDA, or a large scene) and the point queries',
    volumes' and meshes' (kernels.regions, at their first launch)."""
    from . import kernels

    out = [wp.get_module(kernels.frame.__name__), frame_kernel(device).module]
    if lit:
        from .prepare import kernels as prepare_kernels
        from .prepare import ops

        out += [frame_kernel(device, lit=a, full=b, exact=e).module
                for a, b, e in ((False, False, True), (False, True, False), (True, False, False), (True, False, True),
                                (True, True, False))]
        out += [wp.get_module(kernels.march.__name__), wp.get_module(ops.__name__),
                wp.get_module(prepare_kernels.__name__), wp.get_module(kernels.regions.__name__)]
    return list(dict.fromkeys(out))  # (on the CPU an exact frame's kernel is the paper one's)


@dataclass
class RenderTuning:
    """How a Renderer works, never what it draws: every setting gives the same picture (the
    benchmark's options; tests/test_render.py checks the bits)."""

    # points per evaluation (kernels.trace): lattice points marched together (1-3), and two
    # bisection steps per evaluation. 3 and 1 were fastest of 1x0 .. 3x1 in all four target
    # cases on an H100 (BENCHMARKS.md)
    march_points: int = 3
    bisect_split: int = 1
    # tile dilation of the frame kernel's threads (Renderer.dilation, kernels.tile_pixel): (dx, dy),
    # or None for the default (plain tiles)
    tile_dilation: tuple | None = None
    # whether frames are prepared wholly on the device (Renderer.scene_data): None decides by
    # device and size, True / False force it (the benchmark's --prepare)
    device_frames: bool | None = None
    # True: every frame takes the full frame kernel (kernels.frame), plain ones too: the
    # benchmark's measure of what the plain build saves
    full_frames: bool = False


class Renderer:
    """Renders scenes on one Warp device, reusing device buffers between frames.

    Renderer(device, notice, threads, tuning, cache_dir): `notice(line)` receives one-line
    messages (the CPU fallback, a damaged kernel cache entry); `tuning` a RenderTuning;
    `cache_dir` the folder Warp compiles into when this process starts Warp (kernel_cache.py
    checks it; SKELETON_BLOBS_KERNEL_CACHE or the user's cache folder otherwise).
    """

    # below this many skeletons numpy's pair search and grid build are quicker than the ten or so
    # launches of DeviceOps (Warp CPU device, 2 cores: 10 skeletons 0.75 vs 1.06 ms, 250: 2.5 vs 2.0),
    # and on CUDA than the device path's launches and read-backs of sizes (H200, 10 to 60
    # skeletons: 3.7-5.0 ms on the host, 6.0-8.9 ms on the device; BENCHMARKS.md)
    DEVICE_PREPARE_MIN_OBJECTS = 128
    # ... or this many segments: numpy's broad and narrow phases grow with segments per cell and
    # segment pairs per object pair, the device's BVH does not
    DEVICE_PREPARE_MIN_SEGMENTS = 1024

    def __init__(self, device: str = "auto", notice=None, threads: int | None = None,
                 tuning: RenderTuning | None = None, cache_dir: str | None = None):
        self.wp = warp(notice, cache_dir)
        self.tuning = tuning if tuning is not None else RenderTuning()
        self.device = resolve_device(device, notice)
        self.notice = notice  # one-line messages (a damaged kernel cache entry compiled again)
        from . import kernels

        self.kernels = kernels
        self.frame_build = None  # the frame kernels' CUDA build (frame_kernel; None: the tuned one)
        with init_lock:  # compile/load once, before any threaded launch
            for module in kernel_modules(self.wp, self.device, lit=False):
                kernel_cache.load_module(self.wp, module, self.device, notice)
        self._frame_kernels = {}  # (lit, full, build, marcher): the frame kernels loaded (frame_kernel_for)
        self._exact_loaded = False  # exact marching's taper kernel, loaded at its first tapered frame (marching)
        self._studio = None  # the studio kernel's (unread) ShadeData, made at its first launch
        self._prepare_ops = None  # prepare_ops and device_prepare: made (and their kernels loaded) when first used
        self._device_prepare = None
        self.last_prepared_on = None  # where scene_data prepared the last frame: "device" or "host"
        self.launcher = Launcher(self.wp, self.device, threads)
        self._render_lock = threading.Lock()  # one frame at a time: the output buffers are shared
        self._frame_cache = (None, None)  # (fingerprint, SceneData) of the last scene
        self.prepared_frames = 0  # how many times the skeleton data had to be prepared
        self.outputs = DeviceOutputs(self.wp, self.device)
        self.uploader = _upload.Uploader(self.wp, self.device)  # frames' arrays to the device, one copy each
        self.scene_meshes = MeshTracer(self.wp, self.device)  # the scene's meshes' BVHs, kept between frames
        self.volumes = volume.VolumeSolver(self)  # blob volumes on this device, rest volumes cached

    # --- the render flow ----------------------------------------------------------------------
    def render(self, scene: Scene | ValidScene, width: int | None = None, height: int | None = None,
               samples: int | None = None, progress=None, seed: int = 0, bottom_up: bool = False,
               rgba_only: bool = False, into: HostBuffers | None = None, window=None,
               background=(0.0, 0.0, 0.0, 0.0), first_sample: int = 0) -> RenderResult:
        """Validate (a Scene; a ValidScene is taken as it is), prepare, launch and read back one frame.

        width, height, samples: override the scene's; bottom_up: rows bottom to top (Blender's
        images and GPU textures); rgba_only: read back only the colour; into: read back into these
        `host_buffers` (the result views them) instead of new arrays. window: (x0, y0, w, h), a part
        of the image (rows from the top) rendered alone, pixel for pixel as in the whole image (a
        border render); the result is w x h. background: the premultiplied RGBA behind the blobs.
        first_sample: render the pixels' samples first_sample .. first_sample + samples - 1, more
        of the same picture's (a progressive refinement averages them in); the data passes come
        only with sample 0.
        """
        scene = _valid(scene)
        if (width, height, samples) != (None, None, None):
            scene = scene.with_render(width, height, samples)
        width, height, samples = scene.render.width, scene.render.height, scene.render.samples
        window = _check_window(window, width, height)
        background = _check_background(background)
        t0 = time.perf_counter()
        if scene.motion:
            result = self._render_motion(scene, samples, progress, seed, bottom_up, rgba_only, into, window,
                                         background, int(first_sample))
            result.timings = {"render_ms": (time.perf_counter() - t0) * 1e3}
            return result
        with self._render_lock:
            sd = self._prepared(scene)
            t1 = time.perf_counter()
            cd = self.camera_data(camera_matrices(scene.camera, width, height), width, height, window, background)
            out = self.launch(sd, cd, samples, seed, progress=progress, bottom_up=bottom_up,
                              first_sample=int(first_sample), shading=self.shade_data(scene, sd),
                              meshes=self.scene_meshes.data(scene.meshes))
            result = self.read_back(out, cd.width, cd.height, rgba_only=rgba_only, into=into)
        t2 = time.perf_counter()
        result.timings = {"prepare_ms": (t1 - t0) * 1e3, "render_ms": (t2 - t1) * 1e3}
        return result

    def _render_motion(self, scene: ValidScene, samples, progress, seed, bottom_up, rgba_only, into, window,
                       background, first_sample: int = 0) -> RenderResult:
        """Motion blur (docs/math.md 9.3): the pixel's samples shared out over the time steps,
        each step its own collision state (prepared and launched on its own) and camera; the
        colour the mean of all samples. The data passes are sample 0's, which the step nearest
        the frame's own time takes."""
        steps = sorted(range(len(scene.motion)), key=lambda k: abs(scene.motion[k].time))
        steps = steps[:samples]  # more steps than samples: the nearest the frame's time
        share = [samples // len(steps) + (1 if i < samples % len(steps) else 0) for i in range(len(steps))]
        width, height = scene.render.width, scene.render.height
        wp = self.wp
        total = None
        first = first_sample
        with self._render_lock:
            for i, (k, n) in enumerate(zip(steps, share)):
                at = scene.at_step(k)

                def part(fraction, i=i):  # the whole frame's progress over the steps
                    progress((i + fraction) / len(steps))

                sd = self._prepared(at)
                cd = self.camera_data(camera_matrices(at.camera, width, height), width, height, window, background)
                out = self.launch(sd, cd, n, seed, progress=part if progress is not None else None,
                                  bottom_up=bottom_up, first_sample=first, shading=self.shade_data(at, sd),
                                  meshes=self.scene_meshes.data(at.meshes))
                if i == 0:  # the data passes are this step's (it has sample 0)
                    total = self.read_back(out, cd.width, cd.height, rgba_only=rgba_only)
                    acc = wp.empty(cd.width * cd.height, dtype=wp.vec4, device=self.device)
                # the colour, weighted by the step's samples, summed on the device
                wp.launch(self.kernels.accumulate_kernel, dim=cd.width * cd.height,
                          inputs=[acc, out[0], float(n) / samples, int(i == 0)], device=self.device)
                first += n
            total.rgba = self.read_back((acc,), cd.width, cd.height, rgba_only=True).rgba
        if into is not None:  # the caller's buffers: the result views them, as without motion
            names = ("rgba",) if rgba_only else ("rgba", "depth", "normal", "object_id")
            for name, view in zip(names, into.views):
                a = getattr(total, name)
                flat = view.view(np.int32) if name == "object_id" else view
                flat.reshape(a.shape)[...] = a
                setattr(total, name, flat.reshape(a.shape))
        return total

    def _big(self, scene: ValidScene) -> bool:
        return (scene.num_objects >= self.DEVICE_PREPARE_MIN_OBJECTS
                or int(scene.point_counts.sum()) >= self.DEVICE_PREPARE_MIN_SEGMENTS)

    def forget_frame(self):
        """Prepare the next frame afresh, even when its scene is the last one's (the benchmark
        times the preparation so)."""
        self._frame_cache = (None, None)

    @property
    def prepare_ops(self):
        """prepare()'s pair search and grid on this renderer's device (prepare.ops.DeviceOps), made
        at its first use: a small scene on the CPU never needs it, nor its kernels loaded."""
        if self._prepare_ops is None:
            from .prepare import kernels as prepare_kernels
            from .prepare import ops
            from .prepare.ops import DeviceOps

            with init_lock:
                for module in (ops, prepare_kernels):
                    kernel_cache.load_module(self.wp, self.wp.get_module(module.__name__), self.device, self.notice)
                self._prepare_ops = DeviceOps(self.device)
        return self._prepare_ops

    @property
    def device_prepare(self):
        """The whole preparation on this renderer's device (prepare.device.DevicePrepare), made at its
        first use."""
        if self._device_prepare is None:
            from .prepare.device import DevicePrepare

            self._device_prepare = DevicePrepare(self.prepare_ops)
        return self._device_prepare

    def prepare(self, scene: Scene | ValidScene, amplitude=None) -> Frame:
        """prepare() of a scene (validated first if it is a Scene), a host Frame; from
        DEVICE_PREPARE_MIN_OBJECTS skeletons on, its pair search and grid build run on this
        renderer's device (the same frame either way). amplitude: prepare's factor on each blob's
        bulges."""
        scene = _valid(scene)
        return prepare(scene, self.prepare_ops if self._big(scene) else NumpyOps, amplitude=amplitude)

    def scene_data(self, scene: Scene | ValidScene):
        """The scene prepared and on the device, as a frame's render takes it (kernels.SceneData).

        From DEVICE_PREPARE_MIN_OBJECTS skeletons (or segments) on, the whole preparation runs on
        the device (prepare.device: only the scene's arrays go up); smaller scenes, and those that
        path hands back, go through prepare() and upload(). The same frame either way."""
        scene = _valid(scene)
        wanted = self.tuning.device_frames
        if wanted is None:
            wanted = self._big(scene)
        if wanted and self.device_prepare.takes(scene):
            frame = self.device_prepare.frame(scene)
            if frame is not None:
                self.last_prepared_on = "device"
                return self.marching(scene, frame.scene_data)
        self.last_prepared_on = "host"
        return self.marching(scene, self.upload(self.prepare(scene)))

    def marching(self, scene: ValidScene, sd):
        """sd set for the scene's marching (render.marching): the paper's lattice, or exact marching,
        which with tapered lines needs each object's taper, computed on the device once per prepared
        frame (docs/math.md 6.5)."""
        sd.exact = int(scene.render.marching == "EXACT")
        sd.min_step = float(scene.exact_min_step)
        n = sd.obj_par.shape[0]
        if sd.exact and sd.tapered and (sd.obj_taper is None or sd.obj_taper.shape[0] != n):
            wp = self.wp
            if not self._exact_loaded:
                with init_lock:
                    kernel_cache.load_module(wp, wp.get_module(self.kernels.march.__name__), self.device, self.notice)
                self._exact_loaded = True
            m = sd.nbr_coef.shape[0]
            sd.obj_taper = wp.empty(n, dtype=wp.vec2, device=self.device)
            sd.nbr_taper = wp.empty(m, dtype=wp.vec2, device=self.device)
            wp.launch(self.kernels.exact_tapers_kernel, dim=n + m, inputs=[sd],
                      outputs=[sd.obj_taper, sd.nbr_taper], device=self.device)
        return sd

    def _prepared(self, scene: ValidScene):
        """The uploaded frame of `scene`, reused when only the camera or the image changed.

        Orbiting a viewport or rendering a turntable leaves the skeletons alone: collision
        detection, bounds, grid and upload are then skipped.
        """
        key = scene_fingerprint(scene)
        cached_key, cached_sd = self._frame_cache
        if cached_key is not None and cached_key == key:
            return self.marching(scene, cached_sd)
        if scene.deformation.preserve_volume:
            _frame, sd = self.preserving_volume(scene, volume.VolumeSolver.PRESERVE_SAMPLES)
        else:
            sd = self.scene_data(scene)
        self._frame_cache = (key, sd)
        self.prepared_frames += 1
        return self.marching(scene, sd)

    # --- volumes (docs/math.md 4.6) ---------------------------------------------------------------
    def rest_volumes(self, scene: ValidScene, samples: int = volume.DEFAULT_SAMPLES, which=None) -> np.ndarray:
        """Each blob's volume with no contact (volume.VolumeSolver.rest_volumes)."""
        return self.volumes.rest_volumes(scene, samples, which)

    def blob_volumes(self, scene: Scene | ValidScene, samples: int = volume.DEFAULT_SAMPLES):
        """(volume, rest volume) of every blob, integrated on this renderer's device
        (volume.VolumeSolver.blob_volumes)."""
        return self.volumes.blob_volumes(_valid(scene), samples)

    def preserving_volume(self, scene: ValidScene, samples: int = volume.DEFAULT_SAMPLES):
        """(frame, uploaded frame) whose bulges keep every touched blob at its rest volume
        (volume.VolumeSolver.preserving)."""
        return self.volumes.preserving(scene, samples)

    def launch(self, sd, cd, samples: int, seed: int = 0, progress=None, bands: int | None = None,
               bottom_up: bool = False, first_sample: int = 0, shading=None, meshes=None):
        """One fused launch (or row bands of it on the CPU / with progress) of samples
        first_sample .. first_sample + samples - 1. shading: the scene's lights, world and
        materials (shade_data), for the lit frame kernel where it is lit; None: the studio look. meshes: the
        scene's meshes (scene_meshes.data); None: none. Asynchronous on CUDA."""
        out = self.outputs.get(cd.width, cd.height)
        sd.march_points = int(min(max(self.tuning.march_points, 1), 3))
        sd.bisect_split = int(bool(self.tuning.bisect_split))
        if shading is None:
            shading = self._studio_shade()
        if meshes is None:
            meshes = self.scene_meshes.empty()
        kernel = self.frame_kernel_for(lit=bool(shading.lit),
                                       full=bool(shading.textured or meshes.count or self.tuning.full_frames),
                                       exact=bool(sd.exact))
        cd.tile_dx, cd.tile_dy = self.dilation(cd.width, cd.height)
        self.launch_rows(kernel, [sd, cd, shading, meshes, samples, int(first_sample), seed, int(bottom_up)],
                         list(out), cd.width, cd.height, progress=progress, bands=bands, samples=samples)
        return out

    def dilation(self, width: int, height: int) -> tuple:
        """(dx, dy): the frame kernel's tile dilation at width x height (kernels.tile_pixel), as
        tile_dilation says; plain tiles (1 x 1) by default. A small image on a GPU lasts as long
        as its slowest warp, which spreading a contact's slow rays over many warps may shorten,
        and less coherent warps may lengthen: a default waits for it to be timed there."""
        dilation = self.tuning.tile_dilation
        dx, dy = dilation if dilation is not None else (1, 1)
        return int(min(max(dx, 1), 64)), int(min(max(dy, 1), 64))

    def shade_data(self, scene: ValidScene, sd):
        """The ShadeData of a scene lit by its lights and world (the lit kernel's), with the
        uploaded frame's bisection tolerance for its shadow rays; of a studio scene with textured
        materials (the studio kernel's); None for a plain studio scene."""
        if not scene.lit and scene.programs is None:
            return None
        return _lighting.shade_data(self.wp, self.device, scene, float(sd.tol))

    def _studio_shade(self):
        if self._studio is None:
            self._studio = _lighting.shade_data(self.wp, self.device, None)
        return self._studio

    def frame_kernel_for(self, lit: bool = False, full: bool = False, exact: bool = False):
        """The frame kernel of a lit or studio, full or plain frame, paper or exact marching
        (frame_kernel), in this renderer's build; loaded (compiled if need be) at its first call."""
        key = (bool(lit), bool(full), self.frame_build, marcher(self.device, full, exact))
        kernel = self._frame_kernels.get(key)
        if kernel is None:
            with init_lock:
                kernel = frame_kernel(self.device, *key)
                kernel_cache.load_module(self.wp, kernel.module, self.device, self.notice)
                self._frame_kernels[key] = kernel
        return kernel

    # --- the steps, for the benchmark and the tests -----------------------------------------------
    def upload(self, frame: Frame):
        """Frame (host arrays) -> kernels.SceneData on this device."""
        return _upload.upload(self.wp, self.device, frame, self.uploader)

    def camera_data(self, mats: CameraMatrices, width: int, height: int, window=None,
                    background=(0.0, 0.0, 0.0, 0.0)):
        return _upload.camera_data(self.wp, mats, width, height, window, background)

    def launch_rows(self, kernel, inputs, outputs, width, height, progress=None, bands=None, samples: int = 1):
        """Launcher.launch_rows, its blocks dilated as the camera data among `inputs` says."""
        cd = next(a for a in inputs if hasattr(a, "tile_dx"))  # (a Warp struct is no Python class)
        self.launcher.launch_rows(kernel, inputs, outputs, width, height, progress=progress, bands=bands,
                                  dilation=(cd.tile_dx, cd.tile_dy), samples=samples)

    @staticmethod
    def tile_threads(width: int, height: int, dilation=(1, 1)) -> int:
        return tile_threads(width, height, dilation)

    @property
    def threads(self) -> int:
        return self.launcher.threads

    def host_buffers(self, width: int, height: int, rgba_only: bool = False,
                     reuse: HostBuffers | None = None) -> HostBuffers:
        """Host memory for read-backs into it (`render(..., into=)`): no copy after the device's.
        reuse: buffers from before, returned as they are when they fit this device and size."""
        if reuse is not None and reuse.fits(self.device, width, height, rgba_only):
            return reuse
        return HostBuffers(self.wp, self.device, width, height, rgba_only)

    def read_back(self, out, width: int, height: int, rgba_only: bool = False,
                  into: HostBuffers | None = None) -> RenderResult:
        return self.outputs.read_back(out, width, height, rgba_only=rgba_only, into=into)

    # --- field queries (queries.py) -----------------------------------------------------
    def evaluate(self, scene: Scene, points: np.ndarray):
        """G(p) and owner (-1 outside all bounds) at points, with the kernels' own code."""
        return queries.evaluate(self, scene, points)

    def object_field(self, scene: Scene, obj: int, points: np.ndarray) -> np.ndarray:
        """The deformed field g_obj at points, with the kernels' own code."""
        return queries.object_field(self, scene, obj, points)

    def object_gradient(self, scene: Scene, obj: int, points: np.ndarray) -> np.ndarray:
        """The analytic gradient of g_obj at points, with the kernels' own code."""
        return queries.object_gradient(self, scene, obj, points)
