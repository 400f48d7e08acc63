"""Rigid bodies from a scene's skeletons (docs/math.md section 13): mass, centre of mass and inertia
of each blob as a solid of its surface radius, in float64 numpy."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import SceneError, check_choice, check_number, check_positive, check_unit, fmt_value
from ..scene import ValidScene

BODY_KINDS = ("NONE", "PASSIVE", "ACTIVE")  # Body.kind: not simulated, a collider that is not pushed, simulated
DENSITY = 1000.0  # kg per cubic unit when a body's mass is 0 (from its volume): about a jelly's, or water's


@dataclass
class Body:
    """How one blob takes part in the simulation (Blender: the blob's Dynamics settings)."""

    kind: str = "NONE"  # BODY_KINDS
    mass: float = 0.0  # kg; 0: the blob's volume times DENSITY
    restitution: float = 0.5  # 0 (no bounce) to 1 (elastic); a pair takes the geometric mean of its two
    friction: float = 0.5  # Coulomb's coefficient; a pair takes the geometric mean of its two
    initial_velocity: tuple = (0.0, 0.0, 0.0)  # units per second, at the first frame
    jiggle: float = 0.0  # Hz: an active blob with keyframes follows them through a spring of this frequency
    jiggle_damping: float = 0.3  # the jiggle spring's damping ratio (1: no overshoot)

    def validate(self, path: str) -> None:
        self.kind = check_choice(f"{path}.kind", self.kind, BODY_KINDS)
        self.mass = check_number(f"{path}.mass", self.mass)
        if self.mass != 0.0:
            self.mass = check_positive(f"{path}.mass", self.mass)
        self.restitution = check_unit(f"{path}.restitution", self.restitution)
        for name, hi in (("friction", 100.0), ("jiggle", 1000.0), ("jiggle_damping", 100.0)):
            value = check_number(f"{path}.{name}", getattr(self, name))
            if not 0.0 <= value <= hi:
                raise SceneError(f"{path}.{name}: must be from 0 to {hi:g}, got {fmt_value(value)}")
            setattr(self, name, value)
        v = tuple(self.initial_velocity)
        if len(v) != 3:
            raise SceneError(f"{path}.initial_velocity: expected 3 numbers, got {fmt_value(v)}")
        self.initial_velocity = tuple(check_number(f"{path}.initial_velocity", x) for x in v)


@dataclass
class RigidShape:
    """A body as a rigid solid: its mass, centre of mass and inertia tensor (world axes at the first
    frame), its blobs' skeleton points relative to the centre of mass, and their surface radii."""

    mass: float
    centre: np.ndarray  # (3,)
    inertia: np.ndarray  # (3, 3) about the centre
    local_points: list  # per blob of the body: (k, 3)
    radii: list  # per blob: (k,) the surface radius at each point (rho times its width factor)
    volume: float = field(default=0.0)


def _solid_parts(points: np.ndarray, radii: np.ndarray, cyclic: bool):
    """The blob as solids: (masses per unit density, centres, inertias per unit density about their
    centres): a cylinder per segment (of its ends' mean radius) and a ball at each open end, or one
    ball for a point."""
    parts = []
    if len(points) == 1:
        r = radii[0]
        m = 4.0 / 3.0 * np.pi * r**3
        return [(m, points[0], 0.4 * m * r * r * np.eye(3))]
    n = len(points)
    segs = [(k, k + 1) for k in range(n - 1)] + ([(n - 1, 0)] if cyclic and n >= 3 else [])
    for a, b in segs:
        axis = points[b] - points[a]
        length = float(np.linalg.norm(axis))
        r = 0.5 * (radii[a] + radii[b])
        if length <= 0.0:
            continue
        u = axis / length
        m = np.pi * r * r * length
        uu = np.outer(u, u)
        inertia = m * r * r / 2.0 * uu + m * (3.0 * r * r + length * length) / 12.0 * (np.eye(3) - uu)
        parts.append((m, 0.5 * (points[a] + points[b]), inertia))
    if not (cyclic and n >= 3):
        for k in (0, n - 1):  # the round caps: half a ball at each open end
            r = radii[k]
            m = 2.0 / 3.0 * np.pi * r**3
            parts.append((m, points[k], 0.4 * m * r * r * np.eye(3)))
    if not parts:  # every segment of zero length: a ball
        r = float(radii.max())
        m = 4.0 / 3.0 * np.pi * r**3
        parts.append((m, points[0], 0.4 * m * r * r * np.eye(3)))
    return parts


def rigid_shapes(scene: ValidScene, bodies: list, groups=None) -> list:
    """Each body's RigidShape at the scene's (first) frame. groups[i] is the body of blob i (None:
    a body per blob; a curve of several splines is several blobs of one body). A body's mass is its
    Body's, or its volume times DENSITY; the inertia sums its parts' by the parallel axis theorem."""
    n = scene.num_objects
    groups = np.arange(n) if groups is None else np.asarray(groups, np.int64)
    widths = scene.object_widths()
    points = scene.object_points()
    shapes = []
    for b in range(len(bodies)):
        members = np.flatnonzero(groups == b)
        if len(members) == 0:
            raise SceneError(f"dynamics: body {b} has no blob")
        parts, pts_list, radii_list = [], [], []
        for i in members:
            pts = np.asarray(points[i], np.float64)
            rho = float(scene.rho[i])
            radii = rho * (np.ones(len(pts)) if widths[i] is None else np.asarray(widths[i], np.float64))
            parts += _solid_parts(pts, radii, bool(scene.cyclic[i]))
            pts_list.append(pts)
            radii_list.append(radii)
        volume = sum(p[0] for p in parts)
        centre = sum(p[0] * np.asarray(p[1]) for p in parts) / volume
        inertia = np.zeros((3, 3))
        for m, c, ic in parts:
            d = np.asarray(c) - centre
            inertia += ic + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
        mass = bodies[b].mass if bodies[b].mass > 0.0 else volume * DENSITY
        scale = mass / volume
        shapes.append(RigidShape(mass=mass, centre=centre, inertia=inertia * scale,
                                 local_points=[p - centre for p in pts_list], radii=radii_list, volume=volume))
    return shapes
