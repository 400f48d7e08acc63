"""The Warp renderer: scene snapshot in, result arrays out.

    renderer = Renderer("auto")            # CUDA when present, else CPU (one-line notice)
    result = renderer.render(scene)        # RenderResult: rgba, depth, normal, object_id

Data flows one way: Scene -> prepare() (host arrays) -> device arrays -> one fused kernel
launch -> read-back. On the CPU the image is split into row bands launched from a thread pool
(Warp's CPU launches are serial per launch and release the GIL).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np

from .camera import CameraMatrices, camera_matrices
from .prepare import Frame, NumpyOps, param_columns, prepare, rows
from .scene import Scene, SceneError

_init_lock = threading.Lock()
_wp = None


def warp():
    """Import and initialise Warp once (quietly), honouring SKELETON_BLOBS_KERNEL_CACHE."""
    global _wp
    with _init_lock:
        if _wp is None:
            import warp as wp

            cache = os.environ.get("SKELETON_BLOBS_KERNEL_CACHE")
            if cache:  # read by wp.init() (versioned below it); ignored if Warp is already initialised
                os.environ.setdefault("WARP_CACHE_PATH", cache)
            wp.config.log_level = getattr(wp, "LOG_WARNING", 30)
            _init_filtered(wp)
            _wp = wp
    return _wp


def _init_filtered(wp):
    """wp.init(), dropping the native library's 'no CUDA driver' line (we say it ourselves).

    Anything else the native library prints on stderr is passed through.
    """
    import tempfile

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        wp.init()
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        tmp.seek(0)
        for line in tmp.read().decode("utf-8", "replace").splitlines():
            if "Could not find or load the NVIDIA CUDA driver" not in line and line.strip():
                print(line, file=sys.stderr)


def cuda_available() -> bool:
    wp = warp()
    return wp.is_cuda_available()


def resolve_device(device: str = "auto", notice=None) -> str:
    """'auto' | 'cpu' | 'cuda' | 'cuda:N' -> a Warp device name, falling back to the CPU.

    `notice(msg)` receives the one-line fallback message (stderr by default).
    """
    if notice is None:
        notice = lambda msg: print(msg, file=sys.stderr)  # noqa: E731
    wp = warp()
    device = (device or "auto").strip().lower()
    if device == "cpu":
        return "cpu"
    if device == "auto":
        if wp.is_cuda_available():
            return "cuda:0"
        notice("skeleton_blobs: no CUDA device found, rendering on the CPU")
        return "cpu"
    if device == "cuda" or device.startswith("cuda:"):
        if not wp.is_cuda_available():
            notice(f"skeleton_blobs: device {device!r} requested but CUDA is not available; rendering on the CPU")
            return "cpu"
        ordinal = 0 if device == "cuda" else device.split(":", 1)[1]
        try:
            ordinal = int(ordinal)
        except ValueError:
            raise SceneError(f"device: expected auto, cpu, cuda or cuda:N, got {device!r}") from None
        count = wp.get_cuda_device_count()
        if not 0 <= ordinal < count:
            raise SceneError(f"device: {device!r} does not exist ({count} CUDA device(s) present)")
        return f"cuda:{ordinal}"
    raise SceneError(f"device: expected auto, cpu, cuda or cuda:N, got {device!r}")


@dataclass
class RenderResult:
    """Per-pixel outputs, rows top to bottom (as EXR and numpy images)."""

    rgba: np.ndarray  # (H, W, 4) float32, scene-linear, premultiplied alpha
    depth: np.ndarray  # (H, W) float32 view depth, 1e10 for background
    normal: np.ndarray  # (H, W, 3) float32 world-space unit normal, 0 for background
    object_id: np.ndarray  # (H, W) int32, 1-based object index, 0 for background
    device: str = "cpu"
    timings: dict = field(default_factory=dict)

    @property
    def width(self) -> int:
        return self.rgba.shape[1]

    @property
    def height(self) -> int:
        return self.rgba.shape[0]


class HostBuffers:
    """Host memory a caller owns for read-backs of one image size (`Renderer.host_buffers`):
    pinned on CUDA, so the copy from the device lands there directly. A result read into them
    (`render(..., into=)`) is views of this memory, valid until the next read into them."""

    def __init__(self, wp, device: str, width: int, height: int, rgba_only: bool):
        n = width * height
        kw = dict(device="cpu", pinned=device != "cpu")
        dtypes = (wp.vec4, float, wp.vec3, int)[: 1 if rgba_only else 4]
        self.device, self.width, self.height, self.rgba_only = device, width, height, rgba_only
        self.arrays = tuple(wp.empty(n, dtype=dt, **kw) for dt in dtypes)
        self.views = tuple(a.numpy() for a in self.arrays)

    def fits(self, device: str, width: int, height: int, rgba_only: bool = True) -> bool:
        return (self.device, self.width, self.height) == (device, width, height) and (rgba_only or not self.rgba_only)

    def holds(self, array) -> bool:
        """Whether `array` is (a view of) this memory."""
        return array is not None and any(np.may_share_memory(array, v) for v in self.views)


def _padded(a: np.ndarray, dtype, width: int | None = None) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=dtype)
    if len(a) == 0:
        shape = (1,) if width is None else (1, width)
        return np.zeros(shape, dtype)
    return a


def scene_fingerprint(scene: Scene) -> bytes:
    """A digest of everything prepare() reads (not the camera nor the image settings), of a
    validated scene: its points are (k, 3) float64 arrays and its object parameters resolved."""
    import hashlib

    h = hashlib.blake2b(digest_size=20)
    d = scene.deformation
    h.update(repr((scene.model, d.c, d.m, d.h, d.iso, d.kappa, d.w, d.a, d.w_ratio, scene.render.step,
                   scene.render.tol, len(scene.objects))).encode())
    objs = scene.objects
    if objs:
        h.update(np.concatenate([o.points for o in objs]).tobytes())
        h.update(rows(((len(o.points), o.cyclic, *o.color) for o in objs), 5, len(objs)).tobytes())
        # prepare() reads the object parameters only as resolved by validate()
        h.update(param_columns(scene.resolved_params()).tobytes())
    return h.digest()


class Renderer:
    """Renders `Scene`s on one Warp device, reusing device buffers between frames."""

    def __init__(self, device: str = "auto", notice=None, threads: int | None = None):
        self.wp = warp()
        self.device = resolve_device(device, notice)
        from . import kernels, prepare_kernels

        self.kernels = kernels
        with _init_lock:  # compile/load once, before any threaded launch
            self.wp.load_module(kernels, device=self.device)
            self.wp.load_module(prepare_kernels, device=self.device)
            # the frame kernel: on CUDA its tuned build (kernels.CUDA_RENDER_BUILD; tools/gpu_tune.py
            # and `bench --build` swap in others), on the CPU as written
            self.render_kernel = (kernels.render_kernel if self.device == "cpu"
                                  else kernels.render_kernel_build(kernels.CUDA_RENDER_BUILD))
            self.wp.load_module(self.render_kernel.module, device=self.device)
        self.prepare_ops = prepare_kernels.DeviceOps(self.device)  # prepare()'s pair search and grid, here
        self.threads = threads or min(os.cpu_count() or 1, 16)
        # points per evaluation (kernels.trace): lattice points marched together (1-3), and two
        # bisection steps per evaluation; the picture is the same for every setting. 3 and 1 were
        # fastest of 1x0 .. 3x1 in all four target cases on an H100 (BENCHMARKS.md)
        self.march_points = 3
        self.bisect_split = 1
        self._launches = {}  # recorded CUDA launches (_launch), oldest first
        self.block_dim = 128  # threads per CUDA block: 4 warps, 4 tiles (H200: 64 within 1-5%, 256 slower)
        self._render_lock = threading.Lock()  # one frame at a time: the output buffers are shared
        self._frame_cache = (None, None, None)  # (fingerprint, Frame, SceneData) of the last scene
        self.prepared_frames = 0  # how many times the skeleton data had to be prepared
        self._out = None
        self._out_shape = None
        self._host = None

    # --- upload -------------------------------------------------------------------------------
    def upload(self, frame: Frame):
        """Frame (host arrays) -> kernels.SceneData on this device."""
        wp, k, dev = self.wp, self.kernels, self.device
        sd = k.SceneData()
        sd.model = frame.model
        sd.iso = frame.iso
        sd.c = frame.c
        sd.dt = frame.dt
        sd.tol = frame.tol
        self._set_points(sd)  # launch() sets them again; this is for kernels launched elsewhere (tools)
        sd.seg_a = wp.array(_padded(frame.seg_a, np.float32, 3), dtype=wp.vec3, device=dev)
        sd.seg_d = wp.array(_padded(frame.seg_d, np.float32, 4), dtype=wp.vec4, device=dev)
        sd.obj_seg = wp.array(_padded(frame.obj_seg, np.int32, 2), dtype=wp.vec2i, device=dev)
        sd.obj_par = wp.array(_padded(frame.obj_par, np.float32, 4), dtype=wp.vec4, device=dev)
        sd.obj_bound = wp.array(_padded(frame.obj_bound, np.float32), dtype=float, device=dev)
        sd.obj_color = wp.array(_padded(frame.obj_color, np.float32, 3), dtype=wp.vec3, device=dev)
        sd.obj_nbr = wp.array(_padded(frame.obj_nbr, np.int32, 2), dtype=wp.vec2i, device=dev)
        sd.nbr_obj = wp.array(_padded(frame.nbr_obj, np.int32), dtype=int, device=dev)
        sd.nbr_par = wp.array(_padded(frame.nbr_par, np.float32, 2), dtype=wp.vec2, device=dev)
        sd.nbr_coef = wp.array(_padded(frame.nbr_coef, np.float32, 4), dtype=wp.vec4, device=dev)
        nbr = np.asarray(frame.nbr_obj, np.int64)
        sd.nbr_seg = wp.array(_padded(np.asarray(frame.obj_seg)[nbr], np.int32, 2), dtype=wp.vec2i, device=dev)
        sd.nbr_opar = wp.array(_padded(np.asarray(frame.obj_par)[nbr], np.float32, 4), dtype=wp.vec4, device=dev)
        sd.grid_origin = wp.vec3(*frame.grid_origin.tolist())
        sd.cell = frame.grid_cell
        sd.inv_cell = 1.0 / frame.grid_cell
        sd.grid_dims = wp.vec3i(*[int(v) for v in frame.grid_dims])
        grid_hi = frame.grid_origin + frame.grid_dims * frame.grid_cell
        sd.grid_hi = wp.vec3(*grid_hi.tolist())
        sd.far_cell = int(np.prod(frame.grid_dims))
        # rays are clipped to the grid, or with a far list to the box of all bounds, rounded outwards
        pad = 1e-5 * float(np.abs(np.r_[frame.bounds_lo, frame.bounds_hi]).max()) + 1e-3 * frame.grid_cell
        has_far = frame.cell_start[-1] > frame.cell_start[-2]
        sd.scene_lo = wp.vec3(*(np.minimum(frame.grid_origin, frame.bounds_lo - pad) if has_far
                                else frame.grid_origin).tolist())
        sd.scene_hi = wp.vec3(*(np.maximum(grid_hi, frame.bounds_hi + pad) if has_far else grid_hi).tolist())
        sd.cell_start = wp.array(frame.cell_start.astype(np.int32), dtype=int, device=dev)
        # an empty item list marks an empty scene for the kernel
        sd.cell_items = wp.array(np.ascontiguousarray(frame.cell_items, np.int32).reshape(-1, 3), dtype=wp.vec3i,
                                 device=dev)
        return sd

    def _set_points(self, sd):
        """The tracer's points per evaluation, as this renderer is set now (struct fields: cheap)."""
        sd.march_points = int(min(max(self.march_points, 1), 3))
        sd.bisect_split = int(bool(self.bisect_split))

    def camera_data(self, mats: CameraMatrices, width: int, height: int):
        wp = self.wp
        cd = self.kernels.CameraData()
        cd.inv_proj = wp.mat44(*mats.inv_projection.astype(np.float32).ravel().tolist())
        cd.inv_view = wp.mat44(*mats.inv_view.astype(np.float32).ravel().tolist())
        cd.is_ortho = 1 if mats.is_ortho else 0
        cd.clip_start = float(mats.clip_start)
        cd.clip_end = float(mats.clip_end)
        cd.width = width
        cd.height = height
        return cd

    # --- outputs ------------------------------------------------------------------------------
    def _outputs(self, width: int, height: int):
        wp, dev = self.wp, self.device
        if self._out_shape != (width, height):
            n = width * height
            self._out = (
                wp.empty(n, dtype=wp.vec4, device=dev),
                wp.empty(n, dtype=float, device=dev),
                wp.empty(n, dtype=wp.vec3, device=dev),
                wp.empty(n, dtype=int, device=dev),
            )
            # on CUDA, read-backs without the caller's buffers go through pinned ones of ours
            self._host = self.host_buffers(width, height) if dev != "cpu" else None
            self._out_shape = (width, height)
        return self._out

    # --- launch -------------------------------------------------------------------------------
    def launch(self, sd, cd, samples: int, seed: int = 0, progress=None, bands: int | None = None,
               bottom_up: bool = False):
        """One fused launch (or row bands of it on the CPU / with progress). Asynchronous on CUDA."""
        out = self._outputs(cd.width, cd.height)
        self._set_points(sd)
        self.launch_rows(self.render_kernel, [sd, cd, samples, seed, int(bottom_up)],
                         list(out), cd.width, cd.height, progress=progress, bands=bands)
        return out

    def _launch(self, kernel, dim: int, args: list):
        """wp.launch; on CUDA, a recorded launch replayed when the kernel, size and arguments are
        those of a recent one (the same objects: a struct's fields are read at each launch).
        Warp's packing of the arguments is most of the Python time of a small frame's launch."""
        if self.device == "cpu":
            self.wp.launch(kernel, dim=dim, inputs=args, device=self.device, block_dim=self.block_dim)
            return
        key = (kernel, dim, self.block_dim, *((type(a), a) if isinstance(a, (int, float)) else id(a) for a in args))
        hit = self._launches.pop(key, None)
        if hit is None or any(a is not b for a, b in zip(hit[0], args)):
            hit = (list(args), self.wp.launch(kernel, dim=dim, inputs=args, device=self.device,
                                              block_dim=self.block_dim, record_cmd=True))
            while len(self._launches) >= 6:  # the oldest goes (and its arguments with it)
                self._launches.pop(next(iter(self._launches)))
        self._launches[key] = hit  # most recent last
        hit[1].launch()

    def tile_threads(self, width: int, height: int) -> int:
        """Threads over a width x height image in whole tiles of kernels.TILE_W x TILE_H pixels."""
        k = self.kernels
        return -(-width // k.TILE_W) * -(-height // k.TILE_H) * k.TILE_W * k.TILE_H

    def launch_rows(self, kernel, inputs, outputs, width, height, progress=None, bands=None):
        """Launch `kernel(*inputs, first_thread, *outputs)` over the image, in bands of rows.

        Threads go in tiles of kernels.TILE_W x TILE_H pixels (one warp each on CUDA), tiles row by
        row; a band is a run of tile rows. On the CPU the bands run on a thread pool (each Warp
        CPU launch is serial and releases the GIL); on CUDA one launch, or bands in sequence when
        progress is wanted.
        """
        wp, k = self.wp, self.kernels
        tile_rows = -(-height // k.TILE_H)
        row_threads = self.tile_threads(width, k.TILE_H)  # one row of tiles

        def run(first: int, count: int):
            self._launch(kernel, count, [*inputs, first, *outputs])

        if bands is None:
            bands = self.threads * 4 if self.device == "cpu" else 1
            if progress is not None:
                bands = max(bands, 16)
        bands = max(1, min(bands, tile_rows))
        if bands == 1:
            run(0, tile_rows * row_threads)
            if progress:
                progress(1.0)
            return
        rows = -(-tile_rows // bands)
        chunks = [(r * row_threads, min(rows, tile_rows - r) * row_threads) for r in range(0, tile_rows, rows)]
        if self.device != "cpu":
            for i, c in enumerate(chunks):
                run(*c)
                if progress:
                    wp.synchronize_device(self.device)
                    progress((i + 1) / len(chunks))
            return
        # progress (and cancel, by raising from it) stays on the calling thread
        with ThreadPoolExecutor(self.threads) as pool:
            futures = [pool.submit(run, *c) for c in chunks]
            try:
                for i, fut in enumerate(as_completed(futures)):
                    fut.result()
                    if progress:
                        progress((i + 1) / len(chunks))
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise

    def host_buffers(self, width: int, height: int, rgba_only: bool = False,
                     reuse: HostBuffers | None = None) -> HostBuffers:
        """Host memory for read-backs into it (`render(..., into=)`): no copy after the device's.
        reuse: buffers from before, returned as they are when they fit this device and size."""
        if reuse is not None and reuse.fits(self.device, width, height, rgba_only):
            return reuse
        return HostBuffers(self.wp, self.device, width, height, rgba_only)

    def read_back(self, out, width: int, height: int, rgba_only: bool = False,
                  into: HostBuffers | None = None) -> RenderResult:
        """Device outputs -> host arrays (through pinned buffers on CUDA).

        rgba_only copies just the colour (the Image and the overlay need nothing else); the other
        fields of the result are then None. into: the caller's buffers, which the result's arrays
        then view (no copy of their own); without it the result owns fresh copies.
        """
        wp = self.wp
        count = 1 if rgba_only else 4
        if into is not None and not into.fits(self.device, width, height, rgba_only):
            have = f"{into.width}x{into.height}{', colour only,' if into.rgba_only else ''} on {into.device}"
            want = f"{width}x{height}{'' if rgba_only else ', all four outputs,'} on {self.device}"
            raise ValueError(f"read_back: buffers for {have} cannot take {want}")
        host = into if into is not None else self._host  # our pinned buffers on CUDA, none on the CPU
        if host is not None:
            for src, dst in list(zip(out, host.arrays))[:count]:
                wp.copy(dst, src)
            wp.synchronize_device(self.device)
            arrays = list(host.views[:count])
        else:
            arrays = [a.numpy() for a in out[:count]]
        if into is None:  # the result owns its arrays: the next frame reuses our buffers
            arrays = [a.copy() for a in arrays]
        rgba, depth, normal, oid = arrays + [None] * (4 - count)
        return RenderResult(
            rgba=rgba.reshape(height, width, 4),
            depth=None if depth is None else depth.reshape(height, width),
            normal=None if normal is None else normal.reshape(height, width, 3),
            object_id=None if oid is None else oid.reshape(height, width).view(np.int32),
            device=self.device,
        )

    def render(self, scene: Scene, width: int | None = None, height: int | None = None,
               samples: int | None = None, progress=None, seed: int = 0, bottom_up: bool = False,
               rgba_only: bool = False, validate: bool = True, into: HostBuffers | None = None) -> RenderResult:
        """Validate, prepare, launch and read back one frame.

        bottom_up: rows bottom to top (Blender's images and GPU textures); rgba_only: read back
        only the colour; validate=False: the caller has just validated this very snapshot;
        into: read back into these `host_buffers` (the result views them) instead of new arrays.
        """
        if validate:
            scene.validate()
        width = int(width or scene.render.width)
        height = int(height or scene.render.height)
        if width != scene.render.width or height != scene.render.height:
            scene.render.width, scene.render.height = width, height
            scene.render.validate()
        samples = int(samples or scene.render.samples)
        t0 = time.perf_counter()
        with self._render_lock:
            sd = self._prepared(scene)
            t1 = time.perf_counter()
            cd = self.camera_data(camera_matrices(scene.camera, width, height), width, height)
            out = self.launch(sd, cd, samples, seed, progress=progress, bottom_up=bottom_up)
            result = self.read_back(out, width, height, rgba_only=rgba_only, into=into)
        t2 = time.perf_counter()
        result.timings = {"prepare_ms": (t1 - t0) * 1e3, "render_ms": (t2 - t1) * 1e3}
        return result

    # below this many skeletons numpy's pair search and grid build are quicker than the ten or so
    # launches of DeviceOps (Warp CPU device, 2 cores: 10 skeletons 0.75 vs 1.06 ms, 250: 2.5 vs 2.0)
    DEVICE_PREPARE_MIN_OBJECTS = 128

    def prepare(self, scene: Scene) -> Frame:
        """prepare() of a validated scene; from DEVICE_PREPARE_MIN_OBJECTS skeletons on, its pair
        search and grid build run on this renderer's device (the same frame either way)."""
        big = len(scene.objects) >= self.DEVICE_PREPARE_MIN_OBJECTS
        return prepare(scene, self.prepare_ops if big else NumpyOps)

    def _prepared(self, scene: Scene):
        """The uploaded frame of `scene`, reused when only the camera or the image changed.

        Orbiting a viewport or rendering a turntable leaves the skeletons alone: collision
        detection, bounds, grid and upload are then skipped.
        """
        key = scene_fingerprint(scene)
        cached_key, _frame, cached_sd = self._frame_cache
        if cached_key is not None and cached_key == key:
            return cached_sd
        frame = self.prepare(scene)
        sd = self.upload(frame)
        self._frame_cache = (key, frame, sd)
        self.prepared_frames += 1
        return sd

    # --- field queries (tests, tools) ---------------------------------------------------------
    def _point_query(self, kernel, scene: Scene, points: np.ndarray, extra: list, out_dtypes: list):
        """Launch `kernel(sd, *extra, points, *outputs)` over points; the outputs as numpy arrays."""
        wp = self.wp
        sd = self.upload(self.prepare(scene.validate()))
        pts = wp.array(np.asarray(points, np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)
        outs = [wp.empty(len(pts), dtype=dt, device=self.device) for dt in out_dtypes]
        wp.launch(kernel, dim=len(pts), inputs=[sd, *extra, pts, *outs], device=self.device)
        return [o.numpy() for o in outs]

    def evaluate(self, scene: Scene, points: np.ndarray):
        """G(p) and owner (-1 outside all bounds) at points, with the kernels' own code."""
        g, owner = self._point_query(self.kernels.field_kernel, scene, points, [], [float, int])
        return g, owner

    def object_field(self, scene: Scene, obj: int, points: np.ndarray) -> np.ndarray:
        """The deformed field g_obj at points, with the kernels' own code."""
        return self._point_query(self.kernels.object_field_kernel, scene, points, [obj], [float])[0]

    def object_gradient(self, scene: Scene, obj: int, points: np.ndarray) -> np.ndarray:
        """The analytic gradient of g_obj at points, with the kernels' own code."""
        return self._point_query(self.kernels.gradient_kernel, scene, points, [obj], [self.wp.vec3])[0]
