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


def upload(wp, device: str, frame: Frame):
    """Frame (host arrays) -> kernels.SceneData on `device`. The tracer's points per evaluation
    (march_points, bisect_split) are the renderer's to set, at each launch."""
    dev = device
    sd = SceneData()
    sd.model = frame.model
    sd.iso = frame.iso
    sd.c = frame.c
    sd.dt = frame.dt
    sd.tol = frame.tol
    sd.seg_a = wp.array(_padded(frame.seg_a, np.float32, 3), dtype=wp.vec3, device=dev)
    sd.seg_d = wp.array(_padded(frame.seg_d, np.float32, 4), dtype=wp.vec4, device=dev)
    sd.obj_seg = wp.array(_padded(frame.obj_seg, np.int32, 2), dtype=wp.vec2i, device=dev)
    sd.obj_par = wp.array(_padded(frame.obj_par, np.float32, 4), dtype=wp.vec4, device=dev)
    sd.obj_bound = wp.array(_padded(frame.obj_bound, np.float32), dtype=float, device=dev)
    sd.obj_color = wp.array(_padded(frame.obj_color, np.float32, 3), dtype=wp.vec3, device=dev)
    sd.obj_flags = wp.array(_padded(frame.obj_flags, np.int32), dtype=int, device=dev)
    sd.obj_nbr = wp.array(_padded(frame.obj_nbr, np.int32, 2), dtype=wp.vec2i, device=dev)
    sd.nbr_coef = wp.array(_padded(frame.nbr_coef, np.float32, 4), dtype=wp.vec4, device=dev)
    nbr = np.asarray(frame.nbr_obj, np.int64)
    sd.nbr_seg = wp.array(_padded(np.asarray(frame.obj_seg)[nbr], np.int32, 2), dtype=wp.vec2i, device=dev)
    sd.nbr_opar = wp.array(_padded(np.asarray(frame.obj_par)[nbr], np.float32, 4), dtype=wp.vec4, device=dev)
    has_far = frame.cell_start[-1] > frame.cell_start[-2]
    grid_scalars(sd, frame.grid_origin, frame.grid_cell, frame.grid_dims, frame.bounds_lo, frame.bounds_hi, has_far)
    sd.seg_w = wp.array(_padded(frame.seg_w, np.float32, 2), dtype=wp.vec2, device=dev)
    sd.tapered = int(bool(frame.tapered))
    sd.cell_start = wp.array(frame.cell_start.astype(np.int32), dtype=int, device=dev)
    # an empty item list marks an empty scene for the kernel
    sd.cell_items = wp.array(np.ascontiguousarray(frame.cell_items, np.int32).reshape(-1, 3), dtype=wp.vec3i,
                             device=dev)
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
