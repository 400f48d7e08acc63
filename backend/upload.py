"""Host to device: a prepared `Frame` and a camera become the kernels' SceneData and CameraData."""

from __future__ import annotations

import numpy as np
import warp as wp

from .camera import PANORAMA_TYPES, CameraMatrices
from .kernels import CameraData, SceneData
from .prepare.host import Frame


def _padded(a: np.ndarray, dtype, width: int | None = None) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=dtype)
    if len(a) == 0:
        shape = (1,) if width is None else (1, width)
        return np.zeros(shape, dtype)
    return a


_ALIGN = 4  # words (16 bytes) between the packed arrays: a vec4 starts on its own alignment


class Uploader:
    """Host arrays to one device buffer: the frame's arrays packed into one staging buffer
    (pinned on CUDA, reused), copied up in one asynchronous copy, and handed to the kernels as
    views of that buffer. A changed frame's upload is then one allocation and one copy, not one
    per array (each a synchronous transfer of a few bytes)."""

    def __init__(self, wp, device: str):
        self.wp = wp
        self.device = device
        self._staging = None  # the pinned host buffer (CUDA), grown when a frame needs more
        self._copied = None  # the event after the last copy out of it: written again once it is done

    def _host(self, words: int) -> np.ndarray:
        wp = self.wp
        if self.device == "cpu":  # the device is this memory: a fresh buffer per frame, no copy
            return np.empty(words, np.float32)
        if self._staging is None or self._staging.shape[0] < words:
            self._staging = wp.empty(max(words, 1024), dtype=float, device="cpu", pinned=True)
            self._copied = None
        elif self._copied is not None:
            wp.synchronize_event(self._copied)  # the previous frame's copy has left the buffer
        return self._staging.numpy()

    def arrays(self, parts: list) -> list:
        """parts: (host array of float32 or int32 with n rows, Warp dtype) -> Warp arrays of that
        dtype on the device, n long, all in one allocation: views of it, made from its address (one
        array object each), which keep it alive."""
        wp = self.wp
        offsets, words = [], 0
        for a, _ in parts:
            offsets.append(words)
            words += -(-a.size // _ALIGN) * _ALIGN
        host = self._host(words)
        for (a, _), o in zip(parts, offsets):
            host[o:o + a.size].view(a.dtype)[:] = a.ravel()
        if self.device == "cpu":
            buf = host  # (the CPU's device memory)
            base = host.ctypes.data
        else:
            buf = wp.empty(words, dtype=float, device=self.device)
            wp.copy(buf, self._staging, count=words)
            self._copied = wp.get_stream(self.device).record_event()
            base = buf.ptr

        def keep(ptr, size, buf=buf):
            """Each view's deleter: it holds the buffer until the last view of it is gone."""

        out = []
        for (a, dtype), o in zip(parts, offsets):
            if a.size == 0:
                out.append(wp.empty((0,), dtype=dtype, device=self.device))
                continue
            out.append(wp.array(ptr=base + 4 * o, dtype=dtype, shape=(len(a),), device=self.device, deleter=keep))
        return out


def upload(wp, device: str, frame: Frame, uploader: Uploader | None = None):
    """Frame (host arrays) -> kernels.SceneData on `device`, its arrays in one device buffer
    (Uploader). The tracer's points per evaluation (march_points, bisect_split) are the
    renderer's to set, at each launch."""
    uploader = uploader if uploader is not None else Uploader(wp, device)
    sd = SceneData()
    sd.model = frame.model
    sd.iso = frame.iso
    sd.c = frame.c
    sd.dt = frame.dt
    sd.tol = frame.tol
    nbr = np.asarray(frame.nbr_obj, np.int64)
    f32, i32 = np.float32, np.int32
    # an empty item list marks an empty scene for the kernel
    items = np.ascontiguousarray(frame.cell_items, i32).reshape(-1, 3)
    names = ["seg_a", "seg_d", "obj_seg", "obj_par", "obj_bound", "obj_color", "obj_flags", "obj_nbr", "nbr_coef",
             "nbr_seg", "nbr_opar", "seg_w", "cell_start", "cell_items"]
    parts = [(_padded(frame.seg_a, f32, 3), wp.vec3), (_padded(frame.seg_d, f32, 4), wp.vec4),
             (_padded(frame.obj_seg, i32, 2), wp.vec2i), (_padded(frame.obj_par, f32, 4), wp.vec4),
             (_padded(frame.obj_bound, f32), float), (_padded(frame.obj_color, f32, 3), wp.vec3),
             (_padded(frame.obj_flags, i32), int), (_padded(frame.obj_nbr, i32, 2), wp.vec2i),
             (_padded(frame.nbr_coef, f32, 4), wp.vec4),
             (_padded(np.asarray(frame.obj_seg)[nbr], i32, 2), wp.vec2i),
             (_padded(np.asarray(frame.obj_par)[nbr], f32, 4), wp.vec4),
             (_padded(frame.seg_w, f32, 2), wp.vec2), (np.ascontiguousarray(frame.cell_start, i32), int),
             (items, wp.vec3i)]
    for name, arr in zip(names, uploader.arrays(parts)):
        setattr(sd, name, arr)
    has_far = frame.cell_start[-1] > frame.cell_start[-2]
    grid_scalars(sd, frame.grid_origin, frame.grid_cell, frame.grid_dims, frame.bounds_lo, frame.bounds_hi, has_far)
    sd.tapered = int(bool(frame.tapered))
    return sd


def _vec3(v):
    return wp.vec3(*np.asarray(v).tolist())


def grid_scalars(sd, origin, cell: float, dims, bounds_lo, bounds_hi, has_far: bool) -> None:
    """The grid's and the scene box's scalars of SceneData: origin (float32, as the frame holds it),
    cell and dims, and the box of every bound (bounds_lo, bounds_hi) which rays are clipped to,
    rounded outwards, where there is a far list (else to the grid)."""
    origin = np.asarray(origin, np.float32)
    dims = np.asarray(dims)
    sd.grid_origin = _vec3(origin)
    sd.cell = float(cell)
    sd.inv_cell = 1.0 / float(cell)
    sd.grid_dims = wp.vec3i(*[int(v) for v in dims])
    grid_hi = origin + dims * cell
    sd.grid_hi = _vec3(grid_hi)
    sd.far_cell = int(np.prod(dims))
    pad = 1e-5 * float(np.abs(np.r_[bounds_lo, bounds_hi]).max()) + 1e-3 * cell
    sd.scene_lo = _vec3(np.minimum(origin, bounds_lo - pad) if has_far else origin)
    sd.scene_hi = _vec3(np.maximum(grid_hi, bounds_hi + pad) if has_far else grid_hi)


def camera_data(wp, mats: CameraMatrices, width: int, height: int, window=None, background=(0.0, 0.0, 0.0, 0.0)):
    """The camera as the kernels read it, for a width x height image. window: (x0, y0, w, h), the
    part of the image to render (rows from the top; all of it by default). background: the
    premultiplied RGBA behind the blobs (transparent by default)."""
    x0, y0, w, h = window if window is not None else (0, 0, width, height)
    cd = CameraData()
    cd.inv_proj = wp.mat44(*mats.inv_projection.astype(np.float32).ravel().tolist())
    cd.inv_view = wp.mat44(*mats.inv_view.astype(np.float32).ravel().tolist())
    cd.view = wp.mat44(*np.asarray(mats.view, np.float32).ravel().tolist())
    cd.proj = wp.mat44(*np.asarray(mats.projection, np.float32).ravel().tolist())
    cd.is_ortho = 1 if mats.is_ortho else 0
    cd.clip_start = float(mats.clip_start)
    cd.clip_end = float(mats.clip_end)
    cd.width = w
    cd.height = h
    cd.image_width = width
    cd.image_height = height
    cd.x0 = x0
    cd.y0 = y0
    cd.background = wp.vec4(*(float(c) for c in background))
    pano = mats.panorama
    cd.pano = -1 if pano is None else PANORAMA_TYPES.index(pano.type)
    cd.pano_range = wp.vec4(0.0, 0.0, 0.0, 0.0)
    cd.pano_poly = wp.vec4(0.0, 0.0, 0.0, 0.0)
    cd.pano_fov, cd.pano_lens, cd.pano_poly0 = 0.0, 0.0, 0.0
    if pano is not None:
        if pano.type == "EQUIRECTANGULAR":  # Cycles' equirectangular_range
            cd.pano_range = wp.vec4(pano.longitude_min - pano.longitude_max, -pano.longitude_min,
                                    pano.latitude_min - pano.latitude_max, -pano.latitude_min + 0.5 * np.pi)
        elif pano.type == "CENTRAL_CYLINDRICAL":  # Cycles' central_cylindrical_range
            r = pano.central_cylindrical_radius
            cd.pano_range = wp.vec4(-pano.central_cylindrical_range_u_min, -pano.central_cylindrical_range_u_max,
                                    pano.central_cylindrical_range_v_min / r, pano.central_cylindrical_range_v_max / r)
        cd.pano_fov, cd.pano_lens = pano.fisheye_fov, pano.fisheye_lens
        cd.pano_poly0 = pano.fisheye_polynomial_k0
        cd.pano_poly = wp.vec4(pano.fisheye_polynomial_k1, pano.fisheye_polynomial_k2, pano.fisheye_polynomial_k3,
                               pano.fisheye_polynomial_k4)
    cd.pano_sensor = wp.vec2(*(float(v) for v in mats.sensor))
    cd.viewplane = wp.vec4(*(float(v) for v in mats.viewplane))
    cd.aperture = float(mats.aperture)
    cd.focus = float(mats.focus_distance)
    cd.blades = float(mats.blades)
    cd.blade_rotation = float(mats.blade_rotation)
    cd.inv_aperture_ratio = 1.0 / float(mats.aperture_ratio)
    cd.tile_dx, cd.tile_dy = 1, 1  # plain tiles: the renderer's launch sets its dilation
    return cd
