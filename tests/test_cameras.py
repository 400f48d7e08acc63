"""Panoramic cameras and depth of field in the backend (docs/math.md 9.1, 9.2): where the
projections put things, what a lens blurs and what it leaves alone, the JSON format's version 2
and its reading of version 1. Against Cycles: test_blender_cameras.py."""

import json
import math

import numpy as np
import pytest

from skeleton_blobs.backend.camera import Camera, DepthOfField, Panorama, look_at
from skeleton_blobs.backend.checks import SceneError
from skeleton_blobs.backend.sceneio import VERSION, scene_from_dict, scene_to_dict

from conftest import make_scene, ortho_camera, persp_camera


def pano_camera(kind, **settings):
    # at the origin, looking along +X with +Z up (Blender's rotation (90, 0, -90) degrees)
    return Camera(type="PANO", matrix_world=look_at((0, 0, 0), (1, 0, 0)), clip_start=0.01, clip_end=100.0,
                  panorama=Panorama(type=kind, **settings))


def centroid(mask):
    ys, xs = np.nonzero(mask)
    return xs.mean(), ys.mean()


def test_equirectangular_puts_each_direction_at_its_longitude_and_latitude(renderer):
    # blobs ahead (+X), to the left (+Y), behind (-X) and above (+Z)
    blobs = [([6, 0, 0], 0.5), ([0, 6, 0], 0.5), ([-6, 0, 0], 0.5), ([0, 0, 6], 0.5)]
    scene = make_scene(blobs=blobs, camera=pano_camera("EQUIRECTANGULAR"), width=128, height=64, samples=1)
    ids = renderer.render(scene).object_id
    ahead, left = centroid(ids == 1), centroid(ids == 2)
    assert ahead == pytest.approx((64, 32), abs=1)  # the image's centre
    assert left == pytest.approx((32, 32), abs=1)  # a quarter turn towards -u: longitude +90 degrees
    behind = np.nonzero(ids == 3)[1]
    assert behind.min() == 0 and behind.max() == 127  # split across the seam
    assert centroid(ids == 4)[1] < 4  # the zenith is the top row


def test_fisheye_corners_are_opaque_black_and_the_axis_is_the_centre(renderer):
    scene = make_scene(blobs=[([5, 0, 0], 0.6)], camera=pano_camera("FISHEYE_EQUIDISTANT", fisheye_fov=math.pi),
                       width=64, height=64, samples=2)
    res = renderer.render(scene)
    assert centroid(res.object_id == 1) == pytest.approx((32, 32), abs=0.6)
    corner = res.rgba[:6, :6]
    assert np.all(corner[..., 3] == 1.0) and np.all(corner[..., :3] == 0.0)  # no ray leaves there
    ring = res.rgba[32, 5:27, 3]  # inside the circle, nothing: transparent
    assert np.all(ring == 0.0)


@pytest.mark.parametrize("kind", ["EQUIANGULAR_CUBEMAP_FACE", "MIRRORBALL", "FISHEYE_EQUISOLID",
                                  "FISHEYE_LENS_POLYNOMIAL", "CENTRAL_CYLINDRICAL"])
def test_every_projection_looks_down_the_cameras_axis(renderer, kind):
    """A blob straight ahead lands in the image's centre (the mirror ball: the ball's centre sees
    straight behind the camera, so there the blob stands behind it)."""
    where = [-5, 0, 0] if kind == "MIRRORBALL" else [5, 0, 0]
    scene = make_scene(blobs=[(where, 0.6)], camera=pano_camera(kind), width=64, height=64, samples=1)
    mask = renderer.render(scene).object_id == 1
    assert mask.sum() > 4
    assert centroid(mask) == pytest.approx((32, 32), abs=1.0)


def two_depths(camera):
    # a blob in focus at 10 and one far out of it at 4, side by side
    return make_scene(blobs=[([-1.5, 0, 0], 0.8), ([1.2, -6, 0], 0.4)], camera=camera, width=96, height=64,
                      samples=64)


def test_depth_of_field_blurs_out_of_focus_and_keeps_the_data_passes(renderer):
    pinhole = persp_camera(eye=(0, -10, 0), lens=35)
    lens = persp_camera(eye=(0, -10, 0), lens=35)
    lens.dof = DepthOfField(focus_distance=10.0, aperture_fstop=0.05)
    sharp, blurred = renderer.render(two_depths(pinhole)), renderer.render(two_depths(lens))
    # the data passes are the pinhole's, bit for bit
    assert np.array_equal(sharp.object_id, blurred.object_id) and np.array_equal(sharp.depth, blurred.depth)
    partial = lambda r, box: ((r.rgba[box][..., 3] > 0.02) & (r.rgba[box][..., 3] < 0.98)).sum()  # noqa: E731

    def around(i, pad):
        ys, xs = np.nonzero(sharp.object_id == i)
        return slice(max(ys.min() - pad, 0), ys.max() + pad + 1), slice(max(xs.min() - pad, 0), xs.max() + pad + 1)

    near, focused = around(2, 10), around(1, 2)
    assert partial(blurred, near) > 4 * max(partial(sharp, near), 1)  # the near one spreads
    assert partial(blurred, focused) <= 1.6 * partial(sharp, focused) + 4  # the one in focus stays crisp
    # the blur keeps the coverage: as much alpha, spread
    assert blurred.rgba[..., 3].sum() == pytest.approx(sharp.rgba[..., 3].sum(), rel=0.03)


def aperture_points(renderer, n=64, **dof):
    """aperture_point of a camera with this lens at a stratified n x n set of samples."""
    import warp as wp

    from skeleton_blobs.backend.camera import camera_matrices

    cam = persp_camera()
    cam.dof = DepthOfField(**dof)
    cam.validate()
    cd = renderer.camera_data(camera_matrices(cam, 8, 8), 8, 8)
    out = wp.empty(n * n, dtype=wp.vec2, device=renderer.device)
    wp.launch(_aperture_kernel, dim=n * n, inputs=[cd, n, out], device=renderer.device)
    return out.numpy().astype(np.float64)


def _make_aperture_kernel():
    import warp as wp

    from skeleton_blobs.backend.kernels import CameraData, shade

    @wp.kernel
    def aperture_kernel(cam: CameraData, n: int, out: wp.array(dtype=wp.vec2)):
        tid = wp.tid()
        i = tid / n
        out[tid] = shade.aperture_point(cam, (float(i) + 0.5) / float(n), (float(tid - i * n) + 0.5) / float(n))

    return aperture_kernel


_aperture_kernel = _make_aperture_kernel()


def test_the_aperture_is_a_disc_or_the_blades_polygon_and_takes_the_ratio(renderer):
    disc = aperture_points(renderer)
    r = np.linalg.norm(disc, axis=1)
    assert r.max() <= 1.0 + 1e-6 and np.mean(r * r) == pytest.approx(0.5, abs=0.01)  # uniform on the unit disc
    assert np.abs(disc.mean(axis=0)).max() < 0.01
    for blades, rotation in ((3, 0.0), (5, 0.4), (8, -1.0)):
        p = aperture_points(renderer, aperture_blades=blades, aperture_rotation=rotation)
        normals = [(math.cos(rotation + 2 * math.pi * k / blades), math.sin(rotation + 2 * math.pi * k / blades))
                   for k in range(blades)]
        # inside the polygon with corners at radius 1 (its edges at cos(pi / n) from the centre) ...
        assert (p @ np.array(normals).T).max() <= math.cos(math.pi / blades) + 1e-5
        # ... and uniform over it: its polar moment over its area is (2 + cos(2 pi / n)) / 6
        assert np.mean((p * p).sum(axis=1)) == pytest.approx((2 + math.cos(2 * math.pi / blades)) / 6, abs=0.01)
    wide = aperture_points(renderer, aperture_ratio=2.0)
    assert np.allclose(wide[:, 0], disc[:, 0] / 2.0) and np.array_equal(wide[:, 1], disc[:, 1])


def test_an_orthographic_lens_blurs_too(renderer):
    cam = ortho_camera(scale=6.0)
    cam.dof = DepthOfField(focus_distance=2.0, aperture_fstop=0.5)
    scene = make_scene(blobs=[([0, 0, 0], 1.0)], camera=cam, width=64, height=64, samples=32)
    a = renderer.render(scene).rgba[..., 3]
    sharp = renderer.render(make_scene(blobs=[([0, 0, 0], 1.0)], camera=ortho_camera(scale=6.0), width=64,
                                       height=64, samples=32)).rgba[..., 3]
    partial = lambda x: ((x > 0.02) & (x < 0.98)).sum()  # noqa: E731
    assert partial(a) > 3 * partial(sharp)


def test_scene_files_carry_the_panorama_and_the_lens_and_read_version_1(renderer, tmp_path):
    cam = pano_camera("EQUIRECTANGULAR", latitude_min=-0.4, longitude_max=2.0)
    cam.dof = DepthOfField(focus_distance=3.0, aperture_fstop=1.4, aperture_blades=6, aperture_rotation=0.2,
                           aperture_ratio=1.3)
    scene = make_scene(blobs=[([4, 0, 0], 0.6)], camera=cam, width=48, height=24, samples=2)
    data = scene_to_dict(scene)
    assert data["version"] == VERSION >= 2
    assert data["camera"]["panorama"]["latitude_min"] == -0.4 and data["camera"]["dof"]["aperture_blades"] == 6
    again = scene_from_dict(json.loads(json.dumps(data)))
    assert again.camera.panorama == scene.validate().camera.panorama and again.camera.dof == cam.dof
    assert np.array_equal(renderer.render(again).rgba, renderer.render(scene).rgba)
    # version 1: the same file without the new keys reads; the new keys in it are unknown
    v1 = dict(data, version=1, camera=dict(data["camera"], type="PERSP"))
    v1["camera"].pop("panorama"), v1["camera"].pop("dof")
    assert scene_from_dict(v1).camera.dof is None
    with pytest.raises(SceneError, match="unknown key 'dof'"):
        scene_from_dict(dict(v1, camera=dict(v1["camera"], dof={})))


@pytest.mark.parametrize("bad, message", [
    (dict(panorama=Panorama(type="FISHEYE_WIDE")), "camera.panorama.type"),
    (dict(panorama=Panorama(fisheye_fov=0.0)), "camera.panorama.fisheye_fov"),
    (dict(panorama=Panorama(latitude_min=float("nan"))), "camera.panorama.latitude_min"),
    (dict(panorama=Panorama(type="FISHEYE_LENS_POLYNOMIAL", fisheye_polynomial_k1=0.0)), "fisheye_polynomial_k1"),
    (dict(dof=DepthOfField(aperture_fstop=0.0)), "camera.dof.aperture_fstop"),
    (dict(dof=DepthOfField(focus_distance=-1.0)), "camera.dof.focus_distance"),
    (dict(dof=DepthOfField(aperture_blades=2.5)), "camera.dof.aperture_blades"),
    (dict(dof=DepthOfField(aperture_ratio=-2.0)), "camera.dof.aperture_ratio"),
    (dict(dof="wide open"), "camera.dof"),
    (dict(view_window=(0.5, 0.2, 0.0, 1.0)), "camera.view_window"),
])
def test_bad_lens_settings_name_the_field(bad, message):
    cam = Camera(**{"type": "PANO", "matrix_world": np.eye(4), **bad})
    with pytest.raises(SceneError, match=message):
        make_scene(blobs=[([0, 0, -4], 0.5)], camera=cam)


def test_shutter_times_follow_blenders_shutter():
    from skeleton_blobs.backend.scene import shutter_times

    assert shutter_times(0.5, "CENTER", None, 4) == pytest.approx([-0.1875, -0.0625, 0.0625, 0.1875])
    assert min(shutter_times(1.0, "START", None, 8)) > 0 and max(shutter_times(1.0, "END", None, 8)) < 0
    # a shutter closed for its first quarter, opening linearly to halfway (the curve's samples
    # are evenly spaced): no sample before a quarter, and the open half takes most of them
    late = np.array(shutter_times(1.0, "START", [0.0, 0.0, 1.0, 1.0, 1.0], 16))
    assert late.min() >= 0.25 and late.max() < 1.0 and (late > 0.5).sum() >= 12
    with pytest.raises(SceneError, match="motion_blur_position"):
        shutter_times(0.5, "MIDDLE")
    with pytest.raises(SceneError, match="motion_blur_shutter"):
        shutter_times(0.0)


def moving_scene(samples=16, speed=2.0):
    from skeleton_blobs.backend.scene import MotionStep, shutter_times

    scene = make_scene(blobs=[([-1.5, 0, 0], 0.5), ([1.5, 0, 0], 0.5)], camera=ortho_camera(scale=6.0), width=96,
                       height=64, samples=samples)
    points = scene.validate().points
    scene.motion = [MotionStep(t, points + np.array([[speed * t, 0, 0], [0, 0, 0]]))
                    for t in shutter_times(0.5, "CENTER", None, samples)]
    return scene


def test_motion_blur_smears_a_moving_blob_and_leaves_a_still_one(renderer):
    scene = moving_scene()
    blurred = renderer.render(scene)
    scene.motion = []
    sharp = renderer.render(scene)
    right, left = (slice(None), slice(48, None)), (slice(None), slice(None, 48))
    assert np.abs(blurred.rgba[right] - sharp.rgba[right]).max() < 1e-6  # the still blob
    partial = lambda r: ((r.rgba[left][..., 3] > 0.02) & (r.rgba[left][..., 3] < 0.98)).sum()  # noqa: E731
    assert partial(blurred) > 5 * partial(sharp)
    # the smear is the distance moved over the shutter: 2 units a frame for 0.5 frames, 16 px a unit
    row = blurred.rgba[32, :48, 3]
    assert (row > 0.02).sum() - (sharp.rgba[32, :48, 3] > 0.02).sum() == pytest.approx(16, abs=2)
    assert blurred.rgba[..., 3].sum() == pytest.approx(sharp.rgba[..., 3].sum(), rel=0.01)
    # into the caller's buffers, the same
    buffers = renderer.host_buffers(96, 64)
    again = renderer.render(moving_scene(), into=buffers)
    assert np.array_equal(again.rgba, blurred.rgba) and buffers.holds(again.rgba) and buffers.holds(again.depth)


def test_scene_files_carry_the_motion_steps(renderer, tmp_path):
    scene = moving_scene(samples=4)
    scene.motion[1].camera_matrix = look_at((0, -10, 0.2), (0, 0, 0))
    data = json.loads(json.dumps(scene_to_dict(scene)))
    assert len(data["motion"]) == 4 and "camera_matrix" in data["motion"][1]
    again = scene_from_dict(data)
    assert np.array_equal(renderer.render(again).rgba, renderer.render(scene).rgba)
    with pytest.raises(SceneError, match="unknown key 'motion'"):
        scene_from_dict(dict(data, version=1))
    bad = dict(data, motion=[dict(data["motion"][0], points=[[0, 0, 0]])])
    with pytest.raises(SceneError, match=r"motion\[0\]\.points"):
        scene_from_dict(bad)
    bad = dict(data, motion=[dict(data["motion"][0], points=[[float("nan")] * 3] * 2)])
    with pytest.raises(SceneError, match=r"motion\[0\]\.points"):
        scene_from_dict(bad)
    with pytest.raises(SceneError, match=r"motion\[0\]\.time"):
        scene_from_dict(dict(data, motion=[{"points": data["motion"][0]["points"]}]))
