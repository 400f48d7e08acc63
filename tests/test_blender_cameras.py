"""Cameras, optics, motion and curve shape as Blender defines them, against Cycles (bpy, CPU, small
sizes): each panoramic projection's silhouette of a point blob and a line blob, the blur depth of
field gives an out-of-focus blob, the smear motion blur gives a moving one, and the tube a
beveled, tapered, scaled curve is. Cycles renders the blobs converted to a mesh (addon/mesh.py),
or the curve as Blender meshes it."""

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from helpers_blender import add_camera, load_alpha, new_curve, new_empty  # noqa: E402

pytestmark = pytest.mark.blender


def render_alpha(scene, engine, path, samples):
    scene.render.engine = engine
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = str(path)
    if engine == "CYCLES":
        scene.cycles.samples = samples
        scene.cycles.device = "CPU"
        scene.cycles.use_denoising = False
        scene.cycles.pixel_filter_type = "BOX"
        scene.cycles.filter_width = 1.0  # a pixel's area, as the engine samples it
        scene.cycles.use_adaptive_sampling = False
    else:
        scene.skeleton_blobs.samples = samples
    bpy.ops.render.render(write_still=True)
    return load_alpha(path)[::-1]  # rows from the top


def blobs_and_mesh():
    """A point blob and a line blob around the origin, where the panoramic cameras stand, and
    their mesh for Cycles (hidden from the engine, which renders blobs only)."""
    new_empty("Ball", (2.2, 0.9, 0.4), 1.0)
    new_curve("Line", "POLY", [(1.6, -1.8, -1.0), (2.4, -1.2, 0.9)], 0.45)
    scene = bpy.context.scene
    scene.skeleton_blobs.device = "CPU"
    assert bpy.ops.skeleton_blobs.convert_to_mesh() == {"FINISHED"}
    return scene, bpy.context.active_object


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


PANORAMAS = [  # type, resolution, the camera's settings
    ("EQUIRECTANGULAR", (192, 96), {}),
    ("EQUIRECTANGULAR", (128, 96), {"latitude_min": -0.6, "latitude_max": 1.0, "longitude_min": -1.3,
                                    "longitude_max": 1.1}),
    ("FISHEYE_EQUIDISTANT", (112, 112), {"fisheye_fov": math.radians(200)}),
    ("FISHEYE_EQUISOLID", (128, 96), {"fisheye_lens": 8.0, "fisheye_fov": math.radians(180)}),
    ("MIRRORBALL", (112, 112), {}),
    ("EQUIANGULAR_CUBEMAP_FACE", (112, 112), {}),
    ("CENTRAL_CYLINDRICAL", (160, 80), {"central_cylindrical_range_u_min": -2.0,
                                        "central_cylindrical_range_u_max": 1.5,
                                        "central_cylindrical_range_v_min": -1.2,
                                        "central_cylindrical_range_v_max": 0.8}),
    ("FISHEYE_LENS_POLYNOMIAL", (128, 96), {}),
]


@pytest.mark.slow
@pytest.mark.parametrize("kind, size, settings", PANORAMAS, ids=[f"{p[0]}-{i}" for i, p in enumerate(PANORAMAS)])
def test_panoramic_cameras_see_what_cycles_sees(addon, tmp_path, kind, size, settings):
    scene, mesh = blobs_and_mesh()
    # at the origin looking along +X, a little tilted so that nothing is symmetric
    cam = add_camera(loc=(0, 0, 0), rot=(math.radians(80), math.radians(4), math.radians(-100)))
    cam.data.type = "PANO"
    if not hasattr(cam.data, "panorama_type"):
        pytest.skip("this Blender keeps panoramic settings in Cycles")
    if kind not in {i.identifier for i in cam.data.bl_rna.properties["panorama_type"].enum_items}:
        pytest.skip(f"this Blender has no {kind} projection")
    cam.data.panorama_type = kind
    for name, value in settings.items():
        setattr(cam.data, name, value)
    cam.data.shift_x = 0.03
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    mesh.hide_render = True
    ours = render_alpha(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 16) > 0.5
    mesh.hide_render = False
    for ob in scene.objects:  # Cycles sees the mesh alone
        if ob.skeleton_blob.enabled:
            ob.hide_render = True
    cycles = render_alpha(scene, "CYCLES", tmp_path / "cycles.exr", 16) > 0.5
    assert ours.sum() > 300 and cycles.sum() > 300
    assert iou(ours, cycles) >= 0.97, iou(ours, cycles)


def edge_width(alpha):
    """Pixels between alpha 0.1 and 0.9 along the middle row's right edge (sub-pixel, linear)."""
    row = alpha[alpha.shape[0] // 2]
    centre = int(np.argmax(row))
    right = row[centre:]

    def crossing(level):
        k = int(np.argmax(right < level))
        return k - 1 + (right[k - 1] - level) / (right[k - 1] - right[k])

    return crossing(0.1) - crossing(0.9)


@pytest.mark.slow
def test_depth_of_field_blurs_as_in_cycles(addon, tmp_path):
    new_empty("Ball", (0.0, 0.0, 0.0), 1.0)
    scene = bpy.context.scene
    scene.skeleton_blobs.device = "CPU"
    assert bpy.ops.skeleton_blobs.convert_to_mesh() == {"FINISHED"}
    mesh = bpy.context.active_object
    cam = add_camera(loc=(0, -8, 0))
    target = bpy.data.objects.new("Focus", None)
    scene.collection.objects.link(target)
    target.location = (0.4, 12.0, 3.0)  # 20 along the view axis, wherever it is across it
    cam.data.dof.use_dof = True
    cam.data.dof.focus_object = target
    cam.data.dof.aperture_fstop = 0.05
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 128, 96, 100
    mesh.hide_render = True
    sharp_cam = cam.data.copy()
    sharp_cam.dof.use_dof = False
    cam.data, blurred_cam = sharp_cam, cam.data
    sharp = render_alpha(scene, "SKELETON_BLOBS", tmp_path / "sharp.exr", 4)
    cam.data = blurred_cam
    ours = render_alpha(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 256)
    mesh.hide_render = False
    bpy.data.objects["Ball"].hide_render = True
    cycles = render_alpha(scene, "CYCLES", tmp_path / "cycles.exr", 256)
    w_ours, w_cycles, w_sharp = edge_width(ours), edge_width(cycles), edge_width(sharp)
    assert w_sharp < 1.5 and w_cycles > 6, (w_sharp, w_cycles)
    assert abs(w_ours - w_cycles) <= 0.1 * w_cycles, (w_ours, w_cycles, w_sharp)


def linear_keys(ob, frames_and_x):
    bpy.context.preferences.edit.keyframe_new_interpolation_type = "LINEAR"
    for f, x in frames_and_x:
        ob.location.x = x
        ob.keyframe_insert("location", index=0, frame=f)


@pytest.mark.slow
def test_motion_blur_smears_as_in_cycles_and_leaves_a_still_blob_alone(addon, tmp_path):
    scene = bpy.context.scene
    scene.skeleton_blobs.device = "CPU"
    moving = new_empty("Moving", (0.0, 0.0, 1.2), 0.8)
    new_empty("Still", (0.0, 0.0, -1.4), 0.8)
    scene.frame_set(2)
    assert bpy.ops.skeleton_blobs.convert_to_mesh(separate=True) == {"FINISHED"}
    mesh = bpy.data.objects["Moving (mesh)"]
    still_mesh = bpy.data.objects["Still (mesh)"]
    keys = [(1, -1.2), (3, 1.2)]  # 1.2 units a frame, through x = 0 at frame 2
    linear_keys(moving, keys)
    linear_keys(mesh, keys)
    scene.frame_set(2)
    add_camera(loc=(0, -8, 0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 128, 96, 100
    scene.render.motion_blur_shutter = 0.8
    for ob in (mesh, still_mesh):
        ob.hide_render = True
    scene.render.use_motion_blur = False
    sharp = render_alpha(scene, "SKELETON_BLOBS", tmp_path / "sharp.exr", 64)
    scene.render.use_motion_blur = True
    ours = render_alpha(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 64)
    assert scene.frame_current == 2 and scene.frame_subframe == 0.0  # the frame is back
    for ob in (mesh, still_mesh):
        ob.hide_render = False
    for name in ("Moving", "Still"):
        bpy.data.objects[name].hide_render = True
    cycles = render_alpha(scene, "CYCLES", tmp_path / "cycles.exr", 64)
    top, bottom = slice(10, 46), slice(58, 90)  # the moving blob's rows and the still one's
    assert np.abs(ours[bottom] - sharp[bottom]).max() < 1e-5  # the still blob as without motion blur
    smear = lambda a: ((a[top] > 0.04) & (a[top] < 0.96)).sum()  # noqa: E731
    assert smear(ours) > 3 * smear(sharp)
    assert smear(ours) == pytest.approx(smear(cycles), rel=0.1)
    row = slice(26, 30)
    assert np.abs(ours[row].mean(axis=0) - cycles[row].mean(axis=0)).mean() < 0.03


def tapered_curve(taper=False, taper_x=(0.0, 0.4, 1.0)):
    """A Bezier curve with a bevel, per-point radii (or a taper object, its points at x =
    taper_x) and a scaled object."""
    cu = bpy.data.curves.new("Tube", "CURVE")
    cu.dimensions = "3D"
    cu.resolution_u = 16
    cu.bevel_depth, cu.bevel_resolution, cu.use_fill_caps = 0.35, 32, True  # (a round tube, not a polygon)
    sp = cu.splines.new("BEZIER")
    sp.bezier_points.add(2)
    for bp, co, r in zip(sp.bezier_points, [(-2.2, 0, -0.6), (0.0, 0, 0.7), (2.1, 0, -0.3)], [0.05, 1.6, 0.05]):
        bp.co, bp.radius = co, r
        bp.handle_left_type = bp.handle_right_type = "AUTO"
    ob = bpy.data.objects.new("Tube", cu)
    bpy.context.scene.collection.objects.link(ob)
    ob.scale = (1.3, 1.3, 1.3)
    ob.rotation_euler = (0.2, 0.3, 0.1)
    if taper:
        tc = bpy.data.curves.new("Taper", "CURVE")
        tsp = tc.splines.new("BEZIER")
        tsp.bezier_points.add(2)
        for bp, co in zip(tsp.bezier_points, [(taper_x[0], 0.05, 0), (taper_x[1], 1.2, 0), (taper_x[2], 0.1, 0)]):
            bp.co = co
            bp.handle_left_type = bp.handle_right_type = "AUTO"
        tob = bpy.data.objects.new("Taper", tc)
        bpy.context.scene.collection.objects.link(tob)
        cu.taper_object = tob
        cu.taper_radius_mode = "MULTIPLY"
        tob.hide_render = True
        for bp in sp.bezier_points:
            bp.radius = 1.0
    return ob


CURVE_CASES = {
    "radii": {},
    "taper": {"taper": True},
    # Add > Curve > Bezier as the taper: its points from x = -1 to 1 map to the whole curve
    "primitive taper": {"taper": True, "taper_x": (-1.0, -0.2, 1.0)},
    # Bevel Start & End: the tube grows along the curve (the taper over the whole curve)
    "bevel end": {"taper": True, "bevel": (0.1, 0.55, "RESOLUTION", False)},
    "bevel by length": {"bevel": (0.0, 0.6, "SPLINE", False)},
    # scaled along its length, a curve keeps its bevel's thickness
    "scaled 2,1,1": {"scale": (2.0, 1.0, 1.0)},
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CURVE_CASES))
def test_a_tapered_beveled_scaled_curve_is_the_tube_cycles_renders(addon, tmp_path, case):
    scene = bpy.context.scene
    scene.skeleton_blobs.device = "CPU"
    settings = dict(CURVE_CASES[case])
    bevel, scale = settings.pop("bevel", None), settings.pop("scale", None)
    ob = tapered_curve(**settings)
    if bevel is not None:
        cu = ob.data
        cu.bevel_factor_start, cu.bevel_factor_end = bevel[0], bevel[1]
        cu.bevel_factor_mapping_start = cu.bevel_factor_mapping_end = bevel[2]
        cu.use_map_taper = bevel[3]
    if scale is not None:
        ob.scale, ob.rotation_euler = scale, (0.0, 0.0, 0.0)
    # Blender's own mesh of the curve, for Cycles
    mesh_ob = bpy.data.objects.new("TubeMesh", bpy.data.meshes.new_from_object(ob.evaluated_get(
        bpy.context.evaluated_depsgraph_get())))
    mesh_ob.matrix_world = ob.matrix_world
    scene.collection.objects.link(mesh_ob)
    ob.skeleton_blob.enabled = True
    add_camera(loc=(0, -9, 0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 160, 96, 100
    mesh_ob.hide_render = True
    ours = render_alpha(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 16) > 0.5
    mesh_ob.hide_render = False
    ob.hide_render = True
    cycles = render_alpha(scene, "CYCLES", tmp_path / "cycles.exr", 16) > 0.5
    assert cycles.sum() > 600
    assert iou(ours, cycles) >= (0.97 if case in ("radii", "taper") else 0.9), iou(ours, cycles)


def test_rendered_shading_in_camera_view_sees_the_cameras_panorama_and_lens(addon):
    from skeleton_blobs.addon import gather
    from skeleton_blobs.addon.live import overlay
    from skeleton_blobs.addon.runtime import get_renderer

    blobs_and_mesh()
    scene = bpy.context.scene
    cam = add_camera(loc=(0, 0, 0), rot=(math.radians(80), math.radians(4), math.radians(-100)))
    cam.data.type, cam.data.panorama_type = "PANO", "EQUIRECTANGULAR"
    w, h = 96, 48
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = w, h, 100
    dg = bpy.context.evaluated_depsgraph_get()
    view = cam.matrix_world.inverted()
    proj = cam.calc_matrix_camera(dg, x=w, y=h)
    renderer = get_renderer("CPU")
    f12 = renderer.render(gather.build_scene(dg, gather.scene_camera(dg), w, h, 1).validate())
    # the region is the camera's frame: the viewport sees what F12 renders
    camera = overlay.camera_view(dg, view, proj, (w, h), (0.0, 0.0, float(w), float(h)))
    assert camera.type == "PANO" and camera.view_window == (0.0, 1.0, 0.0, 1.0)
    seen = renderer.render(overlay.view_scene(dg, view, proj, w, h, camera=camera).validate())
    assert np.array_equal(seen.object_id, f12.object_id)
    # a region twice the frame's size around it: the frame's part of the view is F12's picture
    camera = overlay.camera_view(dg, view, proj, (2 * w, 2 * h), (w / 2, h / 2, 1.5 * w, 1.5 * h))
    wide = renderer.render(overlay.view_scene(dg, view, proj, 2 * w, 2 * h, camera=camera).validate())
    middle = wide.object_id[h // 2:h // 2 + h, w // 2:w // 2 + w]
    assert iou(middle > 0, f12.object_id > 0) >= 0.97
    # a perspective camera with depth of field: the viewport's matrices, the camera's lens
    cam.data.type = "PERSP"
    cam.data.dof.use_dof, cam.data.dof.focus_distance, cam.data.dof.aperture_fstop = True, 20.0, 0.05
    dg = bpy.context.evaluated_depsgraph_get()
    proj = cam.calc_matrix_camera(dg, x=w, y=h)
    camera = overlay.camera_view(dg, view, proj, (w, h), (0.0, 0.0, float(w), float(h)))
    assert camera.type == "MATRIX" and camera.dof.aperture_fstop == pytest.approx(0.05)
    lens = renderer.render(overlay.view_scene(dg, view, proj, w, h, 32, camera=camera).validate())
    sharp = renderer.render(overlay.view_scene(dg, view, proj, w, h, 32).validate())
    f12 = renderer.render(gather.build_scene(dg, gather.scene_camera(dg), w, h, 32).validate())
    partial = lambda r: ((r.rgba[..., 3] > 0.02) & (r.rgba[..., 3] < 0.98)).sum()  # noqa: E731
    assert partial(lens) > 2 * partial(sharp)
    assert np.abs(lens.rgba[..., 3] - f12.rgba[..., 3]).mean() < 0.02
    # no camera view, or a camera without a lens: the viewport's matrices alone
    cam.data.dof.use_dof = False
    assert overlay.camera_view(bpy.context.evaluated_depsgraph_get(), view, proj, (w, h), (0, 0, w, h)) is None
    assert overlay.camera_view(dg, view, proj, (w, h), None) is None
