"""Blobs that push back: rigid bodies with the renderer's soft contact (docs/math.md section 13).

    from skeleton_blobs.backend.dynamics import Body, DynamicsSettings, Simulation
"""

from .bodies import BODY_KINDS, DENSITY, Body, RigidShape, rigid_shapes
from .sim import MAX_SUBSTEPS, DynamicsSettings, Simulation

__all__ = ["BODY_KINDS", "DENSITY", "Body", "RigidShape", "rigid_shapes", "DynamicsSettings", "Simulation",
           "MAX_SUBSTEPS"]
