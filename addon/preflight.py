"""The farm preflight's scene check, inside the add-on (it reads Blender's data): the scene renders
with this engine, has a camera, and its blobs and settings validate. The doctor (doctor.py, the
Skeleton Blobs Doctor operator) runs it on a worker."""

from .engine import ENGINE


def check_scene(report, scene, depsgraph, renderer):
    """A Blender scene renders with this engine, with a camera and valid settings (report: the
    doctor's Report; renderer: its Renderer, or None)."""
    from ..backend.checks import SceneError
    from . import gather

    engine = scene.render.engine
    if engine != ENGINE:
        report.fail("engine", f"the scene '{scene.name}' renders with {engine}, not Skeleton Blobs: "
                              f"set Render Engine to Skeleton Blobs before saving")
    else:
        report.ok("engine", "Skeleton Blobs")
    if scene.camera is None:
        report.fail("camera", f"the scene '{scene.name}' has no camera")
        return
    report.ok("camera", scene.camera.name)
    device = scene.skeleton_blobs.device
    if renderer is not None and device == "CUDA" and renderer.device == "cpu":
        report.note("device", "the file asks for CUDA; there is none here, so the CPU renders")
    try:
        w, h = gather.render_size(scene)
        snap = gather.build_scene(depsgraph, gather.camera_from_object(scene.camera.evaluated_get(depsgraph)), w, h,
                                  scene.skeleton_blobs.samples).validate()
    except (SceneError, ValueError) as exc:
        report.fail("scene", str(exc))
        return
    report.ok("scene", f"'{scene.name}': {snap.num_objects} blobs at frame {scene.frame_current}, {w}x{h}, "
                       f"frames {scene.frame_start}-{scene.frame_end}")
