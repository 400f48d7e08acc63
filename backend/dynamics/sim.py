"""The simulation of a scene's blobs as rigid bodies with soft implicit contact (docs/math.md
section 13), frame after frame, on the CPU or CUDA."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..checks import SceneError, check_int, check_number, check_positive, check_unit
from ..prepare.host import candidate_pairs
from ..scene import ValidScene
from .bodies import BODY_KINDS, Body, rigid_shapes

MAX_SUBSTEPS = 4096  # per frame: a contact stiffer than this resolves is refused
STEPS_PER_PERIOD = 30  # substeps per period of the stiffest contact's oscillation (20 per contact)


@dataclass
class DynamicsSettings:
    """The scene's simulation settings (Blender: Scene > Skeleton Blobs > Dynamics)."""

    fps: float = 24.0  # frames per second
    substeps: int = 8  # at least this many steps per frame; more where a contact needs them
    stiffness: float = 1.0e7  # the contact stiffness E, N per square unit (a soft rubber's Young's modulus)
    gravity: tuple = (0.0, 0.0, -9.81)  # units per second squared (Blender's scene.gravity)
    ground: bool = False  # a ground plane at z = ground_height, a collider that is not pushed
    ground_height: float = 0.0
    ground_restitution: float = 0.5
    ground_friction: float = 0.5
    linear_damping: float = 0.04  # the share of its speed a blob loses per second (Blender's rigid body default)
    angular_damping: float = 0.1  # ... and of its turning speed (rolling has no friction of its own)

    def validate(self) -> None:
        self.fps = check_positive("dynamics.fps", self.fps)
        self.substeps = check_int("dynamics.substeps", self.substeps, 1, MAX_SUBSTEPS)
        self.stiffness = check_positive("dynamics.stiffness", self.stiffness)
        self.gravity = tuple(check_number("dynamics.gravity", g) for g in self.gravity)
        if len(self.gravity) != 3:
            raise SceneError("dynamics.gravity: expected 3 numbers")
        self.ground_height = check_number("dynamics.ground_height", self.ground_height)
        self.ground_restitution = check_unit("dynamics.ground_restitution", self.ground_restitution)
        self.ground_friction = check_number("dynamics.ground_friction", self.ground_friction)
        self.linear_damping = check_unit("dynamics.linear_damping", self.linear_damping)
        self.angular_damping = check_unit("dynamics.angular_damping", self.angular_damping)


def _surface_slope(scene: ValidScene) -> np.ndarray:
    """|f'(rho)| of each blob: the field's slope at its surface, the model's stiffness there (dual
    layer: k; single layers: (iso + 1) / rho)."""
    k, rho = scene.params[:, 0], scene.params[:, 3]
    if scene.model == "dual_layer":
        return k.copy()
    return k / (rho * rho)


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _matrix_quat(m: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix (Shepperd's method)."""
    tr = np.trace(m)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
    q = np.zeros(4)
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    q[3] = (m[k, j] - m[j, k]) / s
    return q


class Simulation:
    """The scene's blobs as bodies (`bodies`, one Body per object), simulated frame by frame.

        sim = Simulation(scene, bodies, DynamicsSettings(), device="cpu")
        for frame in range(120):
            sim.step_frame(targets)          # targets: the keyed poses of passive and jiggling blobs
            poses = sim.poses()              # (N, 4, 4): each blob's rigid motion since the first frame

    A pose maps the first frame's world points of a blob to the current ones; a Blender object's new
    matrix_world is the pose times its first matrix_world.
    """

    def __init__(self, scene: ValidScene, bodies: list, settings: DynamicsSettings | None = None, device="cpu",
                 notice=None, groups=None):
        from ..device import resolve_device, warp

        wp = warp(notice)
        device = resolve_device(device, notice)
        from . import kernels as K

        n_obj = scene.num_objects
        self.groups = np.arange(n_obj) if groups is None else np.asarray(groups, np.int64)
        if len(self.groups) != n_obj or (n_obj and (self.groups.min() < 0 or self.groups.max() >= len(bodies))):
            raise SceneError(f"dynamics: {len(bodies)} bodies do not match the {n_obj} blobs' groups")
        self.settings = settings or DynamicsSettings()
        self.settings.validate()
        for i, b in enumerate(bodies):
            b.validate(f"body {i}")
        self.wp, self.K, self.device = wp, K, device
        self.scene, self.bodies = scene, bodies
        self.shapes = rigid_shapes(scene, bodies, self.groups)
        n = len(bodies)
        self.kind = np.array([BODY_KINDS.index(b.kind) for b in bodies], np.int32)
        self.mass = np.array([s.mass for s in self.shapes])
        self.centre0 = np.array([s.centre for s in self.shapes]).reshape(n, 3)
        first_blob = np.array([int(np.flatnonzero(self.groups == b)[0]) for b in range(n)], np.int64)
        self.slope = _surface_slope(scene)[first_blob]
        self.rho = scene.rho.astype(np.float64)[first_blob]
        # skeleton points and segments, blob after blob (a point blob: one segment from its point to itself)
        local, owner, segs, seg_owner, flags = [], [], [], [], []
        start = 0
        for b, sh in enumerate(self.shapes):
            members = np.flatnonzero(self.groups == b)
            for pts, i in zip(sh.local_points, members):
                c = len(pts)
                local.append(pts)
                owner += [b] * c
                closed = bool(scene.cyclic[i]) and c >= 3
                if c == 1:
                    segs.append((start, start))
                    seg_owner.append(b)
                    flags.append(0)
                else:
                    for k in range(c - 1 + int(closed)):
                        segs.append((start + k, start + (k + 1) % c))
                        seg_owner.append(b)
                        flags.append(int(k > 0 or closed))
                start += c
        self.point_owner = np.array(owner, np.int32)
        self.segments = np.array(segs, np.int32).reshape(-1, 2)
        self.seg_owner = np.array(seg_owner, np.int32)
        self.frame = 0  # frames stepped
        lines = np.array([sum(len(p) for p in sh.local_points) > 1 for sh in self.shapes])
        # how far each body reaches from its centre of mass: its bound for moving points and lever arms
        self._extent = np.array([max(np.linalg.norm(p, axis=1).max() + r.max() for p, r in zip(sh.local_points,
                                                                                              sh.radii))
                                 for sh in self.shapes])
        least = np.array([np.linalg.eigvalsh(sh.inertia).min() for sh in self.shapes])
        self._compliance = 1.0 / self.mass + np.where(lines, self._extent ** 2 / np.maximum(least, 1e-300), 0.0)
        self.substeps = self._substeps()
        dev = device
        f32 = np.float32
        self._b = K.Bodies()
        b = self._b
        inv = np.where(self.kind == 2, 1.0 / self.mass, 0.0)
        b.x = wp.array(self.centre0.astype(f32), dtype=wp.vec3, device=dev)
        b.q = wp.array(np.tile([0, 0, 0, 1], (n, 1)).astype(f32), dtype=wp.quat, device=dev)
        v0 = np.array([bd.initial_velocity if bd.kind == "ACTIVE" else (0.0, 0.0, 0.0) for bd in bodies], f32)
        b.v = wp.array(v0.reshape(n, 3), dtype=wp.vec3, device=dev)
        b.w = wp.zeros(n, dtype=wp.vec3, device=dev)
        b.inv_mass = wp.array(inv.astype(f32), dtype=float, device=dev)
        b.mass = wp.array(self.mass.astype(f32), dtype=float, device=dev)
        b.inertia = wp.array(np.array([s.inertia for s in self.shapes], f32).reshape(n, 3, 3), dtype=wp.mat33,
                             device=dev)
        b.kind = wp.array(self.kind, dtype=int, device=dev)
        b.restitution = wp.array(np.array([bd.restitution for bd in bodies], f32), dtype=float, device=dev)
        b.friction = wp.array(np.array([bd.friction for bd in bodies], f32), dtype=float, device=dev)
        b.slope = wp.array(self.slope.astype(f32), dtype=float, device=dev)
        b.rho = wp.array(self.rho.astype(f32), dtype=float, device=dev)
        jig = np.array([(2 * math.pi * bd.jiggle, bd.jiggle_damping) for bd in bodies], f32).reshape(n, 2)
        b.jiggle = wp.array(jig, dtype=wp.vec2, device=dev)
        b.target_x = wp.array(self.centre0.astype(f32), dtype=wp.vec3, device=dev)
        b.target_q = wp.array(np.tile([0, 0, 0, 1], (n, 1)).astype(f32), dtype=wp.quat, device=dev)
        b.target_v = wp.zeros(n, dtype=wp.vec3, device=dev)
        b.target_w = wp.zeros(n, dtype=wp.vec3, device=dev)
        b.force = wp.zeros(n, dtype=wp.vec3, device=dev)
        b.torque = wp.zeros(n, dtype=wp.vec3, device=dev)
        s = self.settings
        self._c = K.Contact()
        self._c.young = float(s.stiffness)
        self._c.ground = int(bool(s.ground))
        self._c.ground_z = float(s.ground_height)
        self._c.ground_restitution = float(s.ground_restitution)
        self._c.ground_friction = float(s.ground_friction)
        self._c.gravity = wp.vec3(*[float(g) for g in s.gravity])
        self._c.linear_damping = float(s.linear_damping)
        self._c.angular_damping = float(s.angular_damping)
        self._local = wp.array(np.concatenate(local).astype(f32), dtype=wp.vec3, device=dev)
        self._owner = wp.array(self.point_owner, dtype=int, device=dev)
        self._radius_np = np.concatenate([r for sh in self.shapes for r in sh.radii])
        self._radius = wp.array(self._radius_np.astype(f32), dtype=float, device=dev)
        self._pts = wp.empty(len(self.point_owner), dtype=wp.vec3, device=dev)
        self._seg = wp.array(self.segments, dtype=wp.vec2i, device=dev)
        self._seg_owner = wp.array(self.seg_owner, dtype=int, device=dev)
        self._seg_flags = wp.array(np.array(flags, np.int32), dtype=int, device=dev)
        self._pairs = None
        self.pair_count = 0  # candidate segment pairs of the last frame
        self.pair_search_s = 0.0  # seconds the last frame's pair search took on the host
        self._targets = None
        self._key = K.Keyed()
        self._key.on = 0
        empty3 = wp.zeros(1, dtype=wp.vec3, device=dev)
        emptyq = wp.zeros(1, dtype=wp.quat, device=dev)
        self._key.xa, self._key.qa, self._key.xb, self._key.qb = empty3, emptyq, empty3, emptyq
        counts = np.bincount(self.point_owner, minlength=n).astype(np.int32)
        self._point_count = wp.array(counts, dtype=int, device=dev)
        self._point_first = wp.array((np.cumsum(counts) - counts).astype(np.int32), dtype=int, device=dev)
        wp.launch(K.world_points_kernel, dim=len(self.point_owner), inputs=[self._b, self._owner, self._local],
                  outputs=[self._pts], device=dev)

    # --- stability (docs/math.md 13) ---------------------------------------------------------------
    def _substeps(self, pairs: np.ndarray | None = None, near_ground=None) -> int:
        """Substeps for a frame: the settings', or more, STEPS_PER_PERIOD per period of the stiffest
        mode of the frame's candidate contacts (docs/math.md 13.3). By Gershgorin's theorem its
        angular frequency squared is at most max_i 2 (sum of K over i's candidate contacts) (1 / m_i +
        [a line] e_i^2 / I_i), e_i its extent and I_i its least principal inertia; before the
        first frame's pairs, one contact a body."""
        moving = self.kind == 2
        if not moving.any():
            return self.settings.substeps
        young = self.settings.stiffness
        if pairs is None:
            load = young * self.slope * self.rho ** 2
        else:
            i, j = self.seg_owner[pairs[:, 0]], self.seg_owner[pairs[:, 1]]
            si, sj = self.slope[i], self.slope[j]
            r_eff = self.rho[i] * self.rho[j] / (self.rho[i] + self.rho[j])
            k = young * si * sj / (si + sj) * r_eff ** 2
            load = np.zeros(len(self.kind))
            np.add.at(load, i, k)
            np.add.at(load, j, k)
            if near_ground is not None:
                np.add.at(load, self.point_owner[near_ground], young * (self.slope * self.rho ** 2)[
                    self.point_owner[near_ground]])
        omega2 = float(np.max((2.0 * load * self._compliance)[moving]))
        need = math.ceil(math.sqrt(omega2) / (2.0 * math.pi) * STEPS_PER_PERIOD / self.settings.fps)
        if need > MAX_SUBSTEPS:
            raise SceneError(f"dynamics: the contacts need {need} steps a frame (at most {MAX_SUBSTEPS}): lower "
                             "the contact stiffness or make the lightest blobs heavier")
        return max(self.settings.substeps, need)

    # --- one frame ------------------------------------------------------------------------------------
    def set_targets(self, poses: np.ndarray, next_poses: np.ndarray | None = None) -> None:
        """The keyed poses (N, 4, 4: rigid motions from the first frame, as poses() gives them) of
        this frame, and of the next (for their velocity; None: the same): passive blobs follow them
        through the frame, jiggling blobs are pulled towards them. Others are ignored."""
        wp = self.wp
        poses = np.asarray(poses, np.float64)
        nxt = poses if next_poses is None else np.asarray(next_poses, np.float64)
        f32 = np.float32

        def centres_quats(m):
            x = np.einsum("nij,nj->ni", m[:, :3, :3], self.centre0) + m[:, :3, 3]
            return x.astype(f32), np.array([_matrix_quat(r) for r in m[:, :3, :3]], f32).reshape(-1, 4)

        xa, qa = centres_quats(poses)
        xb, qb = centres_quats(nxt)
        dev = self.device
        self._targets = tuple(wp.array(a, dtype=t, device=dev) for a, t in
                              ((xa, wp.vec3), (qa, wp.quat), (xb, wp.vec3), (qb, wp.quat)))
        key = self._key
        key.on = 1
        key.xa, key.qa, key.xb, key.qb = self._targets

    def _find_pairs(self):
        """Candidate segment pairs for this frame (the project's pair search on boxes grown by the
        distance any blob can move in a frame), of which one blob at least is active."""
        wp = self.wp
        pts = self._pts.numpy().astype(np.float64)
        radius = self._radius_np
        v = np.linalg.norm(self._b.v.numpy(), axis=1) if len(self.kind) else np.zeros(0)
        w = np.linalg.norm(self._b.w.numpy(), axis=1) if len(self.kind) else np.zeros(0)
        if self._targets is not None:
            xa, qa, xb, qb = (t.numpy().astype(np.float64) for t in self._targets)
            v = np.maximum(v, np.linalg.norm(xb - xa, axis=1) * self.settings.fps)
            turn = 2.0 * np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", qa, qb)), 0.0, 1.0))
            w = np.maximum(w, turn * self.settings.fps)
        reach = 2.0 * (v + w * self._extent) / self.settings.fps + 0.05 * self.rho
        a, b = pts[self.segments[:, 0]], pts[self.segments[:, 1]]
        ra, rb = radius[self.segments[:, 0]], radius[self.segments[:, 1]]
        grow = (np.maximum(ra, rb) + reach[self.seg_owner])[:, None]
        moving = self.kind > 0
        keep = moving[self.seg_owner]
        idx = np.flatnonzero(keep)
        pairs = np.zeros((0, 2), np.int32)
        if len(idx) >= 2:
            cand = candidate_pairs(np.minimum(a, b)[idx] - grow[idx], np.maximum(a, b)[idx] + grow[idx], idx)
            if len(cand):
                i, j = self.seg_owner[cand[:, 0]], self.seg_owner[cand[:, 1]]
                live = (i != j) & ((self.kind[i] == 2) | (self.kind[j] == 2))
                pairs = cand[live].astype(np.int32)
        self._pairs = wp.array(pairs if len(pairs) else np.zeros((0, 2), np.int32), dtype=wp.vec2i,
                               device=self.device)
        self.pair_count = len(pairs)
        near_ground = None
        if self.settings.ground:
            near_ground = np.flatnonzero(pts[:, 2] - radius <= self.settings.ground_height
                                         + reach[self.point_owner])
        self.substeps = self._substeps(pairs, near_ground)

    def step_frame(self) -> None:
        """Advance one frame: `substeps` semi-implicit Euler steps with the contacts of this frame's
        candidate pairs, two launches a step (recorded once a frame, then replayed)."""
        K, wp, dev = self.K, self.wp, self.device
        t0 = time.perf_counter()
        self._find_pairs()
        self.pair_search_s = time.perf_counter() - t0  # the host's share of the frame (the benchmark's)
        n_sub = self.substeps
        dt = 1.0 / self.settings.fps / n_sub
        key = self._key
        key.fps = float(self.settings.fps)
        contacts = None
        if self._pairs.shape[0]:
            contacts = wp.launch(K.pair_contacts_kernel, dim=self._pairs.shape[0],
                                 inputs=[self._b, self._c, self._pts, self._radius, self._seg, self._seg_owner,
                                         self._seg_flags, self._pairs], device=dev, record_cmd=True)
        step = wp.launch(K.step_kernel, dim=len(self.kind),
                         inputs=[self._b, self._c, key, 0.0, float(dt), self._point_first, self._point_count,
                                 self._local, self._radius, self._pts], device=dev, record_cmd=True)
        for k in range(n_sub):
            if contacts is not None:
                contacts.launch()
            step.set_param_at_index(3, float((k + 1) / n_sub))
            step.launch()
        self.frame += 1

    # --- results ----------------------------------------------------------------------------------------
    def state(self):
        """(x, q, v, w) of every body, numpy float64: centre, rotation (x, y, z, w), velocity, angular velocity."""
        b = self._b
        return tuple(a.numpy().astype(np.float64) for a in (b.x, b.q, b.v, b.w))

    def poses(self) -> np.ndarray:
        """(N, 4, 4): each blob's rigid motion since the first frame, x_now = R (x_0 - c_0) + c."""
        x, q, _, _ = self.state()
        out = np.tile(np.eye(4), (len(x), 1, 1))
        for i in range(len(x)):
            r = _quat_matrix(q[i])
            out[i, :3, :3] = r
            out[i, :3, 3] = x[i] - r @ self.centre0[i]
        return out

    def momentum(self) -> np.ndarray:
        _, _, v, _ = self.state()
        active = self.kind == 2
        return (self.mass[active, None] * v[active]).sum(axis=0)

    def kinetic_energy(self) -> float:
        """Translational and rotational kinetic energy of the active blobs."""
        _, q, v, w = self.state()
        e = 0.0
        for i in np.flatnonzero(self.kind == 2):
            r = _quat_matrix(q[i])
            inertia = r @ self.shapes[i].inertia @ r.T
            e += 0.5 * self.mass[i] * float(v[i] @ v[i]) + 0.5 * float(w[i] @ inertia @ w[i])
        return e


__all__ = ["Body", "DynamicsSettings", "Simulation", "MAX_SUBSTEPS"]
