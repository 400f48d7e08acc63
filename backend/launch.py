"""Launching a kernel over an image: tiles of pixels, row bands, and recorded CUDA launches.

Threads go in tiles of kernels.TILE_W x TILE_H pixels (one warp each on CUDA), in blocks of dx x dy
tiles with a tile dilation (kernels.tile_pixel), blocks row by row; a band is a run of block rows.
On the CPU the bands run on a thread pool (each Warp CPU launch is serial and releases the GIL);
on CUDA one launch, or bands in sequence when progress is wanted.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, as_completed, wait
from functools import partial

from .kernels import TILE_H, TILE_W

RECORDED_LAUNCHES = 6  # CUDA launches kept for replay (a viewport and the Image each keep a couple)
# at most this many pixel samples in one CPU band (about half a second of one core for the paper's
# scenes): Ctrl-C, Esc and a progress bar wait for a running band, never for a large slice of a frame
CPU_BAND_SAMPLES = 1 << 19


def tile_threads(width: int, height: int, dilation=(1, 1)) -> int:
    """Threads over a width x height image in whole blocks of TILE_W x TILE_H tiles, dilated by
    dilation = (dx, dy) (kernels.tile_pixel)."""
    bw, bh = TILE_W * dilation[0], TILE_H * dilation[1]
    return -(-width // bw) * -(-height // bh) * bw * bh


class Launcher:
    """Launches kernels on one Warp device, in row bands of whole tiles."""

    def __init__(self, wp, device: str, threads: int | None = None, block_dim: int = 128):
        self.wp, self.device = wp, device
        self.threads = threads or min(os.cpu_count() or 1, 16)
        self.block_dim = block_dim  # threads per CUDA block: 4 warps, 4 tiles (H200: 64 within 1-5%, 256 slower)
        self._recorded = {}  # recorded CUDA launches (launch), oldest first
        self._threads = None  # the CPU's thread pool, made at its first use and kept

    def _pool(self) -> ThreadPoolExecutor:
        """The CPU launches' thread pool: one for the launcher's life, not one per launch (a mesh of
        a thousand blobs in shells made some four thousand). Its tasks must not wait on it."""
        if self._threads is None:
            self._threads = ThreadPoolExecutor(self.threads, thread_name_prefix="skeleton_blobs")
        return self._threads

    def launch(self, kernel, dim: int, args: list):
        """wp.launch; on CUDA, a recorded launch replayed when the kernel, size and arguments are
        those of a recent one (the same objects: a struct's fields are read at each launch).
        Warp's packing of the arguments is most of the Python time of a small frame's launch."""
        if self.device == "cpu":
            self.wp.launch(kernel, dim=dim, inputs=args, device=self.device, block_dim=self.block_dim)
            return
        key = (kernel, dim, self.block_dim, *((type(a), a) if isinstance(a, (int, float)) else id(a) for a in args))
        hit = self._recorded.pop(key, None)
        if hit is None or any(a is not b for a, b in zip(hit[0], args)):
            hit = (list(args), self.wp.launch(kernel, dim=dim, inputs=args, device=self.device,
                                              block_dim=self.block_dim, record_cmd=True))
            while len(self._recorded) >= RECORDED_LAUNCHES:  # the oldest goes (and its arguments with it)
                self._recorded.pop(next(iter(self._recorded)))
        self._recorded[key] = hit  # most recent last
        hit[1].launch()

    def launch_rows(self, kernel, inputs, outputs, width, height, progress=None, bands=None, dilation=(1, 1),
                    samples: int = 1):
        """Launch `kernel(*inputs, first_thread, *outputs)` over the image, in bands of block rows
        (blocks of tiles dilated by `dilation`, as the camera data in `inputs` says). On the CPU
        a band holds at most CPU_BAND_SAMPLES pixel samples (`samples` a pixel).

        progress(fraction) is called on the calling thread; raising from it (or Ctrl-C) cancels
        the bands not yet started.
        """
        tile_rows = -(-height // (TILE_H * dilation[1]))  # rows of blocks
        row_threads = tile_threads(width, 1, dilation)  # one row of blocks

        def run(first: int, count: int):
            self.launch(kernel, count, [*inputs, first, *outputs])

        if bands is None:
            bands = 1
            if self.device == "cpu":
                work = tile_rows * row_threads * max(int(samples), 1)
                bands = max(self.threads * 4, -(-work // CPU_BAND_SAMPLES))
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
                    self.wp.synchronize_device(self.device)
                    progress((i + 1) / len(chunks))
            return
        futures = [self._pool().submit(run, *c) for c in chunks]
        try:
            for i, fut in enumerate(as_completed(futures)):
                fut.result()
                if progress:
                    progress((i + 1) / len(chunks))
        except BaseException:
            for fut in futures:
                fut.cancel()
            wait(futures)  # the bands already running write their rows first
            raise

    def launch_split(self, kernel, dim: int, inputs, outputs, min_chunk: int = 4096):
        """Launch `kernel(*inputs, first, *outputs)` over dim threads (each thread's index is
        first + wp.tid()): on the CPU in chunks on the thread pool, on CUDA as one launch. For
        kernels whose threads write only their own outputs (no atomics: Warp's CPU atomics
        assume one launch at a time)."""
        if dim <= 0:
            return
        if self.device != "cpu" or self.threads == 1 or dim < 2 * min_chunk:
            self.wp.launch(kernel, dim=dim, inputs=[*inputs, 0, *outputs], device=self.device)
            return
        size = max(min_chunk, -(-dim // (self.threads * 2)))
        chunks = [(first, min(size, dim - first)) for first in range(0, dim, size)]
        self.run_all([partial(self.wp.launch, kernel, dim=n, inputs=[*inputs, first, *outputs], device=self.device)
                      for first, n in chunks])

    def run_all(self, calls: list) -> None:
        """Run the callables at once on the CPU's thread pool, and return once every one is done
        (raising the first one's error, if any): none of them is still writing its outputs then.
        For launches on the CPU, whose threads each take one (none may wait on this pool)."""
        pool = self._pool()
        futures = [pool.submit(call) for call in calls]
        wait(futures)
        for fut in futures:
            fut.result()
