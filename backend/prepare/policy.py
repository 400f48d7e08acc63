"""The preparation's limits and sizing rules, one copy for the host and the device paths: how big
the acceleration grid may get and how its cells are sized, how many neighbours a blob may have,
and how much the bounds rho+ grow against rounding (docs/math.md section 6)."""

from __future__ import annotations

import numpy as np

MAX_GRID_CELLS = 1 << 21
MAX_GRID_ENTRIES = 1 << 24
MAX_GRID_DIM = 1024  # cells along one axis
# rho+ is grown by this much of itself, and of rho, against rounding (docs/math.md 6.2)
BOUND_GROWTH = 1e-5
BOUND_GROWTH_RHO = 1e-6
MIN_EXTENT = 1e-6  # a grid spans at least this much along each axis (a lone point skeleton has none)
MAX_NEIGHBOURS = 1024  # colliding neighbours of one blob: each sample near it evaluates them all
AMPLITUDE_MIN = 1e-3  # the dual layer's bulge width is scaled by at least this (w must stay > 0)
CELL_BOUNDS = 1.5  # grid cells are this many median bounds rho+ wide (H100: 1.5 best of 1-3, BENCHMARKS.md)
FAR_GAP_CELLS = 64  # an empty stretch this many cells wide splits a far-off group from the grid
CELL_GROWTH = 1.25  # a grid over the limits tries cells this much wider


def first_cell(median_bound: float) -> float:
    """The cell size a grid starts from: CELL_BOUNDS median bounds."""
    return CELL_BOUNDS * median_bound


def grid_fits(extent, cell) -> bool:
    """Whether a grid of cells `cell` wide over `extent` stays within grid_for's limits."""
    dims = np.ceil(np.maximum(extent, MIN_EXTENT) / cell)
    return dims.max() <= MAX_GRID_DIM and dims.prod() <= MAX_GRID_CELLS


def grid_for(lo, hi, hint: float, entries) -> tuple:
    """(origin, cell, dims) of the grid over the box [lo, hi] (3,): cells about `hint` wide, at
    least the box / MAX_GRID_DIM, grown by CELL_GROWTH until the cells and `entries(origin,
    cell)`, the count of (cell, box) entries the grid would hold, are within the limits."""
    extent = np.maximum(hi - lo, MIN_EXTENT)
    cell = max(float(hint), float(extent.max()) / MAX_GRID_DIM)
    while True:
        dims = np.maximum(np.ceil(extent / cell).astype(np.int64), 1)
        if dims.prod() <= MAX_GRID_CELLS and entries(lo, cell) <= MAX_GRID_ENTRIES:
            return lo, cell, dims
        cell *= CELL_GROWTH
