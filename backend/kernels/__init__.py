"""Warp kernels: fields, deformation, the tracer and shading (docs/math.md sections 2-6).

One fused launch per frame computes every output (`frame.render_kernel`: studio or lit, plain or
with meshes and material programs). Each thread is one
pixel (a warp takes an 8x4 tile): it casts `samples` rays (sample 0 at the pixel centre, the
rest jittered), marches each on the fixed-step lattice t_k = t_start + k dt (or, with exact marching, past
windows of the ray that bounds of the fields prove free: `march`), refines the first outside->inside
bracket by bisection and shades the hit.

The fast path samples the *same* lattice as fixed-step marching, so it finds the same first
hit; it only skips lattice points that are provably outside: points in grid cells no object
bound reaches, and points outside the bound spheres and capsules (radius rho+) of every object
listed in their cell, whose ray intervals are exact (`trace.capsule_interval`). The bisection
takes the same midpoints; inside one cell it leaves out the objects whose bounds miss its
bracket. Each evaluation takes up to three points of one cell at once (the next lattice points,
or two bisection steps), sharing their loads, which changes no bit of the picture.

Modules, each a Warp module: `data` (the structs, model ids and named constants), `fields`
(distances, fields, deformation terms, g_i and its gradient), `trace` (the grid, the bounds'
ray intervals, the paper's marcher), `march` (exact marching and the choice of marcher), `shade`
(normals, the studio shading, camera rays, samples), `light`
(the scene's lights, shadow rays and materials), `frame` (the frame kernel and its builds),
`regions` (point queries, volumes and meshes: defined and loaded at their first use, through the
names below). The names below are the package's interface.
"""

from . import frame, march
from .data import DUAL_LAYER, FAR, NO_HIT, SCALED_SINGLE_LAYER, SINGLE_LAYER, CameraData, SceneData, ShadeData
from .fields import bulge_envelope, field_sq, segment_dist2, segment_ndist2, term_sq
from .frame import (
    CUDA_RENDER_BUILD,
    RENDER_MAX_REGISTERS,
    TILE_H,
    TILE_W,
    accumulate_kernel,
    build_options,
    render_kernel,
    render_kernel_build,
    tile_pixel,
)
from .march import exact_tapers_kernel
from .shade import camera_ray
from .trace import bisection_done, cell_runs, lattice_index, scene_value

__all__ = ["frame", "march", "accumulate_kernel", "DUAL_LAYER", "FAR", "NO_HIT", "SCALED_SINGLE_LAYER",
           "SINGLE_LAYER", "CameraData", "SceneData", "ShadeData", "bulge_envelope", "field_sq", "segment_dist2",
           "segment_ndist2", "term_sq", "exact_tapers_kernel", "CUDA_RENDER_BUILD", "RENDER_MAX_REGISTERS", "TILE_H",
           "TILE_W", "build_options", "field_kernel", "gradient_kernel", "object_field_kernel", "render_kernel",
           "render_kernel_build", "tile_pixel", "volume_kernel", "MESH_BLOCK", "MESH_BLOCK_POINTS",
           "MESH_LATTICE_THREADS", "mesh_blocks_kernel", "mesh_cells_kernel", "mesh_enclosed_kernel",
           "mesh_faces_kernel", "mesh_fill_kernel", "mesh_gather_kernel", "mesh_groove_kernel", "mesh_lattice_kernel",
           "mesh_normal_kernel", "mesh_refine_kernel", "camera_ray", "bisection_done", "cell_runs", "lattice_index",
           "scene_value"]

_REGION_NAMES = ("MESH_BLOCK", "MESH_BLOCK_POINTS", "MESH_LATTICE_THREADS", "field_kernel", "gradient_kernel",
                 "mesh_blocks_kernel", "mesh_cells_kernel", "mesh_enclosed_kernel", "mesh_faces_kernel",
                 "mesh_fill_kernel", "mesh_gather_kernel", "mesh_groove_kernel", "mesh_lattice_kernel",
                 "mesh_normal_kernel", "mesh_refine_kernel", "object_field_kernel", "volume_kernel")


def __getattr__(name):
    """The regions module's names, imported (and its kernels defined) at the first that is asked for."""
    if name in _REGION_NAMES or name == "regions":
        import importlib

        regions = importlib.import_module(f"{__name__}.regions")  # (not `from .`: that asks this hook again)
        return regions if name == "regions" else getattr(regions, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
