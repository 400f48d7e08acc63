"""Render results, the device's output buffers and host memory for read-backs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RenderResult:
    """Per-pixel outputs, rows top to bottom (as EXR and numpy images)."""

    rgba: np.ndarray  # (H, W, 4) float32, scene-linear, premultiplied alpha
    depth: np.ndarray  # (H, W) float32 view depth, kernels.FAR (1e10) for background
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


class DeviceOutputs:
    """The frame kernel's four outputs on the device (colour, depth, normal, blob id), kept from
    frame to frame while the image size stays; on CUDA with pinned host buffers of ours for
    read-backs into no buffers of the caller's."""

    def __init__(self, wp, device: str):
        self.wp, self.device = wp, device
        self.shape = None
        self.arrays = None
        self.host = None

    def get(self, width: int, height: int):
        wp, dev = self.wp, self.device
        if self.shape != (width, height):
            n = width * height
            self.arrays = (wp.empty(n, dtype=wp.vec4, device=dev), wp.empty(n, dtype=float, device=dev),
                           wp.empty(n, dtype=wp.vec3, device=dev), wp.empty(n, dtype=int, device=dev))
            self.host = HostBuffers(wp, dev, width, height, rgba_only=False) if dev != "cpu" else None
            self.shape = (width, height)
        return self.arrays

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
        host = into if into is not None else self.host  # our pinned buffers on CUDA, none on the CPU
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
