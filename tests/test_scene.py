"""The scene model: a ValidScene is a snapshot, and the defaults have one owner."""

import dataclasses

import numpy as np
import pytest

from skeleton_blobs.backend.blobs import BlobObject
from skeleton_blobs.backend.checks import SceneError
from skeleton_blobs.backend.parameters import MODEL_ID, MODELS, PARAMETERS, surface_radius_params
from skeleton_blobs.backend.scene import Deformation, Scene

from conftest import make_scene


def test_a_valid_scene_is_not_reached_by_later_edits():
    scene = make_scene(blobs=[([0, 0, 0], 1.0), ([1.5, 0, 0], 1.0)])
    valid = scene.validate()
    before = valid.params.copy(), valid.points.copy(), valid.color.copy()
    scene.objects[0].params = {"width": 9.9}  # what Scene._resolved used to miss
    scene.objects[1].points[0, 0] = 5.0  # in place, in the Scene's own array
    scene.objects[1].color = (0.0, 1.0, 0.0)
    scene.render.width = 3
    assert np.array_equal(valid.params, before[0]) and np.array_equal(valid.points, before[1])
    assert np.array_equal(valid.color, before[2]) and valid.render.width == 64
    again = scene.validate()
    assert again.params[0, 0] == 9.9 and again.points[1, 0] == 5.0 and again.render.width == 3


def test_a_valid_scenes_arrays_are_read_only():
    valid = make_scene(blobs=[([0, 0, 0], 1.0)]).validate()
    for name in ("points", "point_counts", "cyclic", "color", "pass_index", "params"):
        with pytest.raises(ValueError):
            getattr(valid, name)[0] = 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        valid.model = "dual_layer"


def test_an_edit_after_validation_reaches_the_next_render(renderer):
    scene = make_scene(blobs=[([0, 0, 0], 1.0)], width=32, height=32)
    small = renderer.render(scene)
    scene.objects[0].params = surface_radius_params(scene.model, 1.5)
    large = renderer.render(scene)
    assert (large.object_id > 0).sum() > 1.5 * (small.object_id > 0).sum()


def test_with_camera_and_with_render_validate_what_they_replace():
    valid = make_scene(blobs=[([0, 0, 0], 1.0)]).validate()
    assert valid.with_render(width=10).render.width == 10 and valid.render.width == 64
    with pytest.raises(SceneError, match="render.width: must be between 1 and"):
        valid.with_render(width=10**6)
    bad = dataclasses.replace(valid.camera, ortho_scale=-1.0)
    with pytest.raises(SceneError, match="camera.ortho_scale: must be > 0"):
        valid.with_camera(bad)


def test_defaults_come_from_one_table():
    d = Deformation()
    for key in ("c", "m", "h", "iso", "kappa", "a", "w_ratio"):
        assert getattr(d, key) == PARAMETERS[key].default
    dual = surface_radius_params("dual_layer", 0.5)
    assert dual["stiffness"] * 0.5 == pytest.approx(PARAMETERS["stiffness"].default)
    assert dual["influence_radius"] == pytest.approx(PARAMETERS["influence"].default * 0.5)
    obj = BlobObject(name="a", points=np.zeros((1, 3)), params=dual)
    p = obj.field_params("dual_layer", 1.0)
    assert p["rho"] == 0.5 and p["R"] == pytest.approx(1.0)
    single = Scene(objects=[BlobObject(name="b", points=np.zeros((1, 3)),
                                       params=surface_radius_params("single_layer", 0.5))]).validate()
    assert single.rho[0] == pytest.approx(0.5)


def test_model_ids_number_the_model_names():
    from skeleton_blobs.backend import kernels

    assert [MODEL_ID[m] for m in MODELS] == [0, 1, 2]
    assert (kernels.DUAL_LAYER, kernels.SINGLE_LAYER, kernels.SCALED_SINGLE_LAYER) == \
        (MODEL_ID["dual_layer"], MODEL_ID["single_layer"], MODEL_ID["single_layer_scaled"])


def test_the_step_rule_is_one_property_of_the_valid_scene(renderer):
    """render.step, else the thinnest tube / 8 times render.step_scale: what the preparation on
    the host and on the device, the mesh's voxel and the JSON format all read. A line thinned to
    a quarter by its width factors keeps step_scale's multiple of its own default step."""
    from skeleton_blobs.backend import mesh as M
    from skeleton_blobs.backend.prepare import prepare
    from skeleton_blobs.backend.sceneio import scene_from_dict, scene_to_dict

    line = ([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], 1.0, {"widths": np.array([0.25, 0.25])})
    base = make_scene(blobs=[line, ([0.0, 0.0, 1.5], 1.0)])
    scene = make_scene(blobs=[line, ([0.0, 0.0, 1.5], 1.0)])
    scene.render.step_scale = 1.01
    valid, default = scene.validate(), base.validate()
    assert valid.thinnest == pytest.approx(0.25 * valid.rho[0])
    assert valid.marching_step == pytest.approx(valid.thinnest / 8.0 * 1.01)
    assert valid.marching_step / default.marching_step == pytest.approx(1.01)  # not 4.04
    assert prepare(valid).dt == pytest.approx(valid.marching_step)
    assert M.default_voxel(valid) == pytest.approx(valid.thinnest / 16.0)
    again = scene_from_dict(scene_to_dict(valid))
    assert again.render.step_scale == 1.01 and again.marching_step == valid.marching_step
    scene.render.step = 0.05  # an explicit step wins
    assert scene.validate().marching_step == 0.05
    scene.render.step, scene.render.step_scale = None, 9.0
    with pytest.raises(SceneError, match=r"render.step_scale: must be between 0.05 and 4"):
        scene.validate()
