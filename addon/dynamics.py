"""Bake Dynamics and Clear Dynamics (docs/math.md section 13): the blobs simulated as rigid bodies
over a frame range and written as location and rotation keyframes on the active blobs, in Blender
(modal, with progress and Esc, one undo step) and headless (`python -m skeleton_blobs simulate`).

A bake replaces the active blobs' location and rotation keys inside its range and keeps every
other key. A jiggling blob's own keys (its target) are kept in `skeleton_blob.keyed_action` at its
first bake, so that a re-bake follows them and not the last bake; Clear Dynamics removes the baked
keys and puts them back."""

from __future__ import annotations

import re

import bpy
import numpy as np

from ..backend.camera import Camera
from ..backend.checks import SceneError, printable
from ..backend.dynamics import Body, DynamicsSettings, Simulation
from ..backend.scene import Scene
from .frames import BLENDER_FRAMES, operator_range
from .gather.common import to_matrix
from .gather.objects import current_depsgraph, gather_objects
from .gather.scene import scene_settings_snapshot
from .modal import end_modal, start_modal

BAKED = "skeleton_blobs_baked"  # an object's custom property: the frame range its keys were baked over
LINEAR = 1  # Keyframe.interpolation's enum index of LINEAR, for foreach_set


def _settings(scene) -> DynamicsSettings:
    s = scene.skeleton_blobs
    fps = scene.render.fps / scene.render.fps_base
    gravity = tuple(scene.gravity) if scene.use_gravity else (0.0, 0.0, 0.0)
    return DynamicsSettings(fps=fps, substeps=s.dynamics_substeps, stiffness=s.contact_stiffness, gravity=gravity,
                            ground=s.use_ground, ground_height=s.ground_height,
                            ground_restitution=s.ground_restitution, ground_friction=s.ground_friction,
                            linear_damping=s.linear_damping, angular_damping=s.angular_damping)


def _body(ob) -> Body:
    s = ob.skeleton_blob
    return Body(kind=s.body, mass=s.mass, restitution=s.restitution, friction=s.friction,
                initial_velocity=tuple(s.initial_velocity), jiggle=s.jiggle if s.body == "ACTIVE" else 0.0,
                jiggle_damping=s.jiggle_damping)


def _object_of(name: str):
    """The Blender object a gathered blob comes from (a curve's splines are `name[k]`), None for an
    instance."""
    ob = bpy.data.objects.get(name)
    if ob is None:
        m = re.fullmatch(r"(.*)\[(\d+)\]", name)
        ob = bpy.data.objects.get(m.group(1)) if m else None
    return ob


def gather_bodies(context, report=None):
    """(backend scene, objects, groups) at the current frame: every enabled blob with a body, the
    Blender object of each body, and each gathered blob's body."""
    depsgraph = current_depsgraph(context)
    model, dfm = scene_settings_snapshot(context.scene)
    blobs = gather_objects(depsgraph, model, dfm, report)
    objects, groups, kept = [], [], []
    for blob in blobs:
        ob = _object_of(blob.name)
        if ob is None or ob.skeleton_blob.body == "NONE":
            continue
        if ob not in objects:
            objects.append(ob)
        groups.append(objects.index(ob))
        kept.append(blob)
    snap = Scene(model=model, deformation=dfm, camera=Camera(), objects=kept)
    return snap.validate(), objects, np.array(groups, np.int64)


# --- keyframes ----------------------------------------------------------------------------------------

def _fcurve(ob, data_path: str, index: int):
    ad = ob.animation_data_create()
    if ad.action is None:
        ad.action = bpy.data.actions.new(f"{ob.name}Action")
    act = ad.action
    if hasattr(act, "fcurve_ensure_for_datablock"):  # Blender 4.4 on: layered actions
        return act.fcurve_ensure_for_datablock(ob, data_path, index=index, group_name="Object Transforms")
    fc = act.fcurves.find(data_path, index=index)
    return fc if fc is not None else act.fcurves.new(data_path, index=index, action_group="Object Transforms")


def _existing_fcurve(ob, data_path: str, index: int):
    ad = ob.animation_data
    if ad is None or ad.action is None:
        return None
    act = ad.action
    if hasattr(act, "fcurve_ensure_for_datablock"):
        from bpy_extras.anim_utils import action_get_channelbag_for_slot

        bag = action_get_channelbag_for_slot(act, ad.action_slot)
        return None if bag is None else bag.fcurves.find(data_path, index=index)
    return act.fcurves.find(data_path, index=index)


def _replace_keys(fc, first: int, last: int, frames: np.ndarray, values: np.ndarray) -> None:
    """fc's keys inside [first, last] replaced by (frames, values), linear; the others kept as they were."""
    n = len(fc.keyframe_points)
    co = np.empty(2 * n, np.float32)
    interp = np.empty(n, np.int32)
    if n:
        fc.keyframe_points.foreach_get("co", co)
        fc.keyframe_points.foreach_get("interpolation", interp)
    co = co.reshape(-1, 2)
    keep = (co[:, 0] < first - 1e-3) | (co[:, 0] > last + 1e-3)
    new = np.c_[frames, values].astype(np.float32)
    allco = np.concatenate([co[keep], new])
    allint = np.concatenate([interp[keep], np.full(len(new), LINEAR, np.int32)])
    order = np.argsort(allco[:, 0], kind="stable")
    fc.keyframe_points.clear()
    fc.keyframe_points.add(len(allco))
    fc.keyframe_points.foreach_set("co", allco[order].ravel())
    fc.keyframe_points.foreach_set("interpolation", allint[order])
    fc.update()


def _remove_keys(fc, first: int, last: int) -> None:
    _replace_keys(fc, first, last, np.zeros(0), np.zeros(0))


def _rotation_paths(ob):
    mode = ob.rotation_mode
    if mode == "QUATERNION":
        return "rotation_quaternion", 4
    if mode == "AXIS_ANGLE":
        return "rotation_axis_angle", 4
    return "rotation_euler", 3


def _basis_values(ob, world_mats: np.ndarray):
    """Location and rotation channel values of ob for each world matrix (its parent's as now), the
    rotation continuous from frame to frame."""
    from mathutils import Matrix

    parent = None
    if ob.parent is not None:
        parent = (ob.parent.matrix_world @ ob.matrix_parent_inverse).inverted_safe()
    locs, rots = [], []
    prev_e, prev_q = None, None
    path, _ = _rotation_paths(ob)
    for m in world_mats:
        mat = Matrix(m.tolist())
        if parent is not None:
            mat = parent @ mat
        loc, rot, _scale = mat.decompose()
        locs.append(tuple(loc))
        if path == "rotation_euler":
            e = rot.to_euler(ob.rotation_mode, prev_e) if prev_e is not None else rot.to_euler(ob.rotation_mode)
            prev_e = e
            rots.append(tuple(e))
        else:
            if prev_q is not None and rot.dot(prev_q) < 0:
                rot.negate()
            prev_q = rot.copy()
            if path == "rotation_quaternion":
                rots.append(tuple(rot))
            else:
                axis, angle = rot.to_axis_angle()
                rots.append((angle, *axis))
    return np.array(locs), np.array(rots)


def write_keys(ob, first: int, mats: np.ndarray) -> None:
    """Location and rotation keys of ob at frames first, first + 1, ... from world matrices."""
    frames = np.arange(first, first + len(mats), dtype=np.float64)
    locs, rots = _basis_values(ob, mats)
    last = first + len(mats) - 1
    for i in range(3):
        _replace_keys(_fcurve(ob, "location", i), first, last, frames, locs[:, i])
    path, n = _rotation_paths(ob)
    for i in range(n):
        _replace_keys(_fcurve(ob, path, i), first, last, frames, rots[:, i])
    ob[BAKED] = [first, last]


def clear_keys(ob) -> bool:
    """Remove the keys a bake wrote on ob, and give a jiggling blob its own keys back."""
    rng = ob.get(BAKED)
    if rng is None:
        return False
    first, last = int(rng[0]), int(rng[1])
    s = ob.skeleton_blob
    if s.keyed_action is not None and ob.animation_data is not None:
        ob.animation_data.action = s.keyed_action
        s.keyed_action = None
    else:
        for path, n in (("location", 3), _rotation_paths(ob)):
            for i in range(n):
                fc = _existing_fcurve(ob, path, i)
                if fc is not None:
                    _remove_keys(fc, first, last)
    del ob[BAKED]
    return True


# --- the bake -----------------------------------------------------------------------------------------

class Bake:
    """A bake over [first, last], in steps: `targets` reads each frame's keyed poses (frame_set),
    `simulate` steps the simulation, `write` puts the keys on the objects. Nothing is written
    until `write`; `restore` puts the scene back as it was before the bake started."""

    def __init__(self, context, first: int, last: int, report=None, device="cpu"):
        self.context, self.first, self.last = context, first, last
        self.scene = context.scene
        self.frame0 = self.scene.frame_current
        if last < first:
            raise SceneError("Bake Dynamics: the frame range is empty")
        self.scene.frame_set(first)
        self.swapped = []  # (object, action) of jiggling blobs now showing their own keys
        self.valid, self.objects, self.groups = gather_bodies(context, report)
        self.bodies = [_body(ob) for ob in self.objects]
        if not any(b.kind == "ACTIVE" for b in self.bodies):
            raise SceneError("Bake Dynamics: no blob has an Active body (Object > Skeleton Blob > Dynamics)")
        for ob, b in zip(self.objects, self.bodies):
            if b.jiggle > 0.0 and ob.animation_data is not None and ob.animation_data.action is not None:
                s = ob.skeleton_blob
                if s.keyed_action is None:  # the first bake: keep the blob's own keys as its target
                    s.keyed_action = ob.animation_data.action.copy()
                    s.keyed_action.use_fake_user = True
                    s.keyed_action.name = f"{ob.name} Keys"
                self.swapped.append((ob, ob.animation_data.action))
                ob.animation_data.action = s.keyed_action
        self.scene.frame_set(first)
        self.m0 = np.array([to_matrix(ob.matrix_world) for ob in self.objects])
        self.inv0 = np.linalg.inv(self.m0)
        self.sim = Simulation(self.valid, self.bodies, _settings(self.scene), device=device, groups=self.groups)
        self.count = last - first + 1
        self.poses = [np.tile(np.eye(4), (len(self.objects), 1, 1))]  # the keyed poses, frame by frame
        self.result = [np.tile(np.eye(4), (len(self.objects), 1, 1))]  # the simulated poses

    @property
    def needs_targets(self) -> bool:
        return any(b.kind == "PASSIVE" or b.jiggle > 0.0 for b in self.bodies)

    def read_targets(self) -> bool:
        """The next frame's keyed poses; False once every frame is read."""
        if len(self.poses) >= self.count:
            return False
        frame = self.first + len(self.poses)
        if self.needs_targets:
            self.scene.frame_set(frame)
            mats = np.array([to_matrix(ob.matrix_world) for ob in self.objects])
            self.poses.append(mats @ self.inv0)
        else:
            self.poses.append(self.poses[0])
        return True

    def simulate(self) -> bool:
        """The next frame simulated; False once every frame is."""
        k = len(self.result)
        if k >= self.count:
            return False
        self.sim.set_targets(self.poses[k - 1], self.poses[k])
        self.sim.step_frame()
        self.result.append(self.sim.poses())
        return True

    def run(self) -> None:
        """Every frame's targets read and simulated, in one go; on a failure the scene as it was."""
        try:
            while self.read_targets():
                pass
            while self.simulate():
                pass
        except BaseException:
            self.restore()
            raise

    def restore(self, frame: bool = True) -> None:
        """The jiggling blobs' actions back, and (frame) the frame the bake started on."""
        for ob, action in self.swapped:
            ob.animation_data.action = action
        self.swapped = []
        if frame:
            self.scene.frame_set(self.frame0)

    def write(self) -> int:
        """The active blobs' keys from the simulated poses; the number of blobs keyed."""
        self.restore(frame=False)  # (the frame is set once the keys are in)
        poses = np.array(self.result)  # (frames, bodies, 4, 4)
        n = 0
        for b, (ob, body) in enumerate(zip(self.objects, self.bodies)):
            if body.kind != "ACTIVE":
                continue
            write_keys(ob, self.first, poses[:, b] @ self.m0[b])
            n += 1
        self.scene.frame_set(self.frame0)
        return n


def bake(context, first: int, last: int, report=None, device="cpu") -> int:
    """Bake Dynamics in one go (headless, tests): the number of blobs keyed."""
    job = Bake(context, first, last, report, device)
    job.run()
    return job.write()


class SKELETON_BLOBS_OT_bake_dynamics(bpy.types.Operator):
    """Simulate the active blobs over the frame range and write their location and rotation
    keyframes (Esc cancels; re-baking replaces only those keys)"""

    bl_idname = "skeleton_blobs.bake_dynamics"
    bl_label = "Bake Dynamics"
    bl_options = {"REGISTER", "UNDO"}

    frame_start: bpy.props.IntProperty(name="Start", default=-1, min=-1, soft_max=BLENDER_FRAMES[1],
                                       description="First frame (-1: the scene's)")
    frame_end: bpy.props.IntProperty(name="End", default=-1, min=-1, soft_max=BLENDER_FRAMES[1],
                                     description="Last frame (-1: the scene's)")

    modal_timer = None  # modal.start_modal sets it

    def execute(self, context):
        try:
            first, last = operator_range(self.frame_start, self.frame_end, context.scene)
            self._job = Bake(context, first, last, self.report)
            if bpy.app.background or not context.window_manager.windows:
                self._job.run()
                return self._finish(context)
        except SceneError as exc:
            self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
            return {"CANCELLED"}
        return start_modal(self, context, 2 * self._job.count)

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC":
            end_modal(self, context)
            job.restore()
            self.report({"WARNING"}, "Skeleton Blobs: Bake Dynamics stopped: no keys were written")
            return {"CANCELLED"}
        if event.type == "TIMER":
            try:
                if not job.read_targets():
                    for _ in range(8):  # several frames a tick: the simulation is fast
                        if not job.simulate():
                            return self._finish(context)
            except SceneError as exc:
                end_modal(self, context)
                job.restore()
                self.report({"ERROR"}, f"Skeleton Blobs: {exc}")
                return {"CANCELLED"}
            done = len(job.poses) + len(job.result)
            context.window_manager.progress_update(done)
            context.workspace.status_text_set(f"Bake Dynamics {done}/{2 * job.count} (Esc to cancel)")
        return {"RUNNING_MODAL"}

    def _finish(self, context):
        end_modal(self, context)
        n = self._job.write()
        self.report({"INFO"}, f"Skeleton Blobs: baked {n} blob{'s' if n != 1 else ''} over frames "
                              f"{self._job.first}-{self._job.last}")
        return {"FINISHED"}


class SKELETON_BLOBS_OT_clear_dynamics(bpy.types.Operator):
    """Remove the keyframes Bake Dynamics wrote (a jiggling blob gets its own keys back)"""

    bl_idname = "skeleton_blobs.clear_dynamics"
    bl_label = "Clear Dynamics"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        n = sum(clear_keys(ob) for ob in context.scene.objects)
        self.report({"INFO"}, f"Skeleton Blobs: cleared the baked keys of {n} blob{'s' if n != 1 else ''}")
        return {"FINISHED"}


class SKELETON_BLOBS_MT_object(bpy.types.Menu):
    bl_idname = "SKELETON_BLOBS_MT_object"
    bl_label = "Skeleton Blobs"

    def draw(self, context):
        self.layout.operator(SKELETON_BLOBS_OT_bake_dynamics.bl_idname)
        self.layout.operator(SKELETON_BLOBS_OT_clear_dynamics.bl_idname)


def menu_object(self, context):
    self.layout.menu(SKELETON_BLOBS_MT_object.bl_idname, icon="META_BALL")


def simulate_blend(path: str, out: str, frames=None, device="cpu", log=print) -> int:
    """`python -m skeleton_blobs simulate X.blend --out Y.blend`: Bake Dynamics over the range, the
    result saved as a new .blend (written whole or not at all; the input is never touched)."""
    import os

    from ..backend.files import atomic_write, check_output
    from .frames import parse_frames
    from .headless import open_blend

    if os.path.abspath(out) == os.path.abspath(path):
        raise SceneError("--out: give a new file; the scene file is never overwritten")
    check_output(out, "blend")
    scene = open_blend(path)
    first, last = parse_frames(frames, scene)
    n = bake(bpy.context, first, last, report=lambda kind, msg: log(printable(msg)), device=device)

    def save(tmp):
        bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True, compress=True)

    atomic_write(os.path.abspath(out), save)
    log(f"baked {n} blob{'s' if n != 1 else ''} over frames {first}-{last} into {out}")
    return 0


CLASSES = (SKELETON_BLOBS_OT_bake_dynamics, SKELETON_BLOBS_OT_clear_dynamics, SKELETON_BLOBS_MT_object)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_object.append(menu_object)


def unregister():
    bpy.types.VIEW3D_MT_object.remove(menu_object)
    for cls in reversed(CLASSES):
        if cls.is_registered:
            bpy.utils.unregister_class(cls)
