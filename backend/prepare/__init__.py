"""Per-frame preparation: a `ValidScene` -> the arrays the kernels read (docs/math.md sections 3-6).

- host.py: `prepare`, in numpy, to a host `Frame` (its two big steps, the pair search and the
  grid, through `ops`);
- ops.py: `DeviceOps`, those two steps as Warp kernels on the renderer's device;
- device.py and kernels.py: `DevicePrepare`, the whole preparation on the device, bit for bit
  host.prepare's frame on the CPU;
- policy.py: the limits and sizing rules both paths follow.

`from skeleton_blobs.backend.prepare import prepare, Frame` is the public path (docs/api.md).
"""

from .host import (
    Frame,
    NumpyOps,
    collide_numpy,
    grid_over,
    grid_runs_numpy,
    prepare,
    scene_fingerprint,
    segment_directions,
    skeleton_segment_arrays,
    term_coefficients,
)

__all__ = ["Frame", "NumpyOps", "collide_numpy", "grid_over", "grid_runs_numpy", "prepare", "scene_fingerprint",
           "segment_directions", "skeleton_segment_arrays", "term_coefficients"]
