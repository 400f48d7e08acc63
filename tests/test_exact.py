"""Exact marching (docs/math.md 6.5, `render.marching = "EXACT"`): steps a Lipschitz bound of the
deformed fields proves safe, so that no stretch of blob thicker than EXACT_FEATURE of the
thinnest radius is stepped over, where the paper's fixed step misses thin features."""

from dataclasses import replace

import numpy as np
import pytest

from skeleton_blobs.backend.bench import naive_render
from skeleton_blobs.backend.camera import Camera, look_at
from skeleton_blobs.backend.checks import SceneError

from conftest import make_scene

MODELS = ["single_layer_scaled", "single_layer", "dual_layer"]


def _camera(eye, ortho=False, near=None, far=None):
    """A camera at `eye` looking at the origin, its clipping range held tight around the scene
    (the reference marcher walks all of it)."""
    dist = float(np.linalg.norm(eye))
    kw = dict(ortho_scale=4.0) if ortho else dict(lens=50.0)
    return Camera(type="ORTHO" if ortho else "PERSP", matrix_world=look_at(eye, (0, 0, 0), (0, 0, 1)),
                  clip_start=near or dist - 2.5, clip_end=far or dist + 2.5, **kw)


def _scenes(model):
    """The seam (a symmetric pair at an odd width), slivers (crossed lines' ends, seen edge on) and
    grazing views (a pair seen along its contact, a cluster from a diagonal)."""
    seam = make_scene(model, [([-0.45, 0, 0], 0.5), ([0.45, 0, 0], 0.5)], camera=_camera((0, -6, 2.5)),
                      width=41, height=31)
    lines = [([[-1.2, 0, 0.05], [1.2, 0, 0.05]], 0.18), ([[0.3, -1.2, -0.1], [0.3, 1.2, -0.1]], 0.18)]
    sliver = make_scene(model, lines, camera=_camera((0.3, -6, 0.02), ortho=True), width=48, height=48)
    graze = make_scene(model, [([-0.4, 0, 0], 0.5), ([0.4, 0.05, 0.02], 0.45)], camera=_camera((6, 0.3, 0.1)),
                       width=48, height=48)
    rng = np.random.default_rng(5)
    cluster = make_scene(model, [(rng.uniform(-0.6, 0.6, 3), rng.uniform(0.25, 0.45)) for _ in range(5)],
                         camera=_camera((4, -4, 3.5)), width=48, height=48)
    return {"seam": seam, "sliver": sliver, "grazing": graze, "diagonal cluster": cluster}


def _exact(scene):
    return replace(scene, render=replace(scene.render, marching="EXACT"))


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("name", ["seam", "sliver", "grazing", "diagonal cluster"])
def test_exact_marching_finds_every_hit_of_a_64_times_finer_reference(renderer, model, name):
    """Every pixel the naive marcher hits with a 64 times finer step, exact marching hits too, on
    the same surface (depth within a thousandth of the radius, or the reference's own step, where
    the fine step's first sample is late) and mostly the same owner."""
    scene = _scenes(model)[name]
    valid = scene.validate()
    fine = replace(scene, render=replace(scene.render, step=valid.marching_step / 64))
    ref = naive_render(renderer, fine)
    res = renderer.render(_exact(scene))
    want, got = ref.object_id > 0, res.object_id > 0
    assert want.sum() > 80
    assert not np.any(want & ~got), f"{int(np.sum(want & ~got))} of {int(want.sum())} reference hits missed"
    both = want & got
    err = np.abs(res.depth[both] - ref.depth[both])
    assert np.percentile(err, 99) < max(1e-3 * valid.thinnest, valid.marching_step / 64)
    assert np.mean(res.object_id[both] == ref.object_id[both]) > 0.98


@pytest.mark.parametrize("model", MODELS)
def test_exact_marching_of_tapered_lines_and_a_hidden_blob(renderer, model):
    """Tapered lines, whose blobs are no capsules (their windows are bounded through the taper),
    pressed by points, one of them hidden from the camera (its deformation of its neighbours stays):
    every pixel the paper's lattice hits with a 64 times finer step, exact marching hits, on the same
    surface and mostly the same owner."""
    line = [[-1.2, 0, -0.2], [0.1, 0, 0.3], [1.1, 0, -0.1]]
    blobs = [(line, 0.35, {"widths": [0.4, 1.5, 0.6]}), ([0.1, 0.1, 0.75], 0.4),
             ([-0.9, -0.1, 0.15], 0.3, {"visible_camera": False}), ([0.9, 0.2, 0.2], 0.3)]
    scene = make_scene(model, blobs, camera=_camera((3.5, -4.5, 1.5)), width=64, height=48)
    valid = scene.validate()
    fine = renderer.render(replace(scene, render=replace(scene.render, step=valid.marching_step / 64)))
    res = renderer.render(_exact(scene))
    want, got = fine.object_id > 0, res.object_id > 0
    assert want.sum() > 300
    assert not np.any(want & ~got), f"{int(np.sum(want & ~got))} of {int(want.sum())} reference hits missed"
    assert not np.any(res.object_id == 3), "the hidden blob is drawn"
    both = want & got
    err = np.abs(res.depth[both] - fine.depth[both])
    assert np.percentile(err, 99) < max(1e-3 * valid.thinnest, valid.marching_step / 64)
    assert np.mean(res.object_id[both] == fine.object_id[both]) > 0.98


@pytest.mark.parametrize("step_scale,missed", [(1.0, 3), (4.0, 20)])
def test_the_paper_step_misses_grazing_pixels_that_exact_marching_finds(renderer, step_scale, missed):
    """What exact marching is for: crossed lines from a diagonal lose grazing pixels to the paper's
    step (4 of 3,381 at the default step, 28 at Step Scale 4), and exact marching, which does not
    depend on the step, finds them and loses none."""
    lines = [([[-1.2, 0, 0.05], [1.2, 0, 0.05]], 0.18), ([[0.3, -1.2, -0.1], [0.3, 1.2, -0.1]], 0.18)]
    scene = make_scene("single_layer_scaled", lines, camera=_camera((3, -3, 2)), width=160, height=160)
    scene.render.step_scale = step_scale
    paper = renderer.render(scene).object_id > 0
    exact = renderer.render(_exact(scene)).object_id > 0
    assert not np.any(paper & ~exact)
    assert np.sum(exact & ~paper) >= missed


@pytest.mark.parametrize("model", MODELS)
def test_exact_marching_lands_on_the_same_surface_as_the_paper_where_both_hit(renderer, model):
    scene = _scenes(model)["diagonal cluster"]
    paper = renderer.render(scene)
    exact = renderer.render(_exact(scene))
    both = (paper.object_id > 0) & (exact.object_id > 0)
    assert np.median(np.abs(paper.depth[both] - exact.depth[both])) < 1e-3
    assert np.mean(paper.object_id[both] == exact.object_id[both]) > 0.99
    # the paper's mode is the default and its pictures do not move: only the chosen mode changes
    again = renderer.render(scene)
    assert np.array_equal(again.rgba, paper.rgba) and np.array_equal(again.depth, paper.depth)


def test_shadow_rays_march_exactly_too(renderer):
    """A lit scene in exact mode: the blobs' shadows on their neighbours, as the paper's mode casts
    them, away from the contact creases (where a hit a little elsewhere on the crease moves the
    shadow ray's start into the neighbour)."""
    from skeleton_blobs.backend.scene import Light

    scene = _scenes("single_layer_scaled")["diagonal cluster"]
    key = np.eye(4)
    key[:3, 3] = (2.0, -2.0, 4.0)
    lit = replace(scene.validate(), lighting="SCENE", render=replace(scene.render, width=96, height=96),
                  lights=(Light(name="key", type="POINT", matrix_world=key, energy=400.0, radius=0.0),))
    paper = renderer.render(lit)
    exact = renderer.render(_exact(lit))
    oid = paper.object_id
    crease = np.zeros(oid.shape, bool)
    crease[:, 1:] |= oid[:, 1:] != oid[:, :-1]
    crease[:, :-1] |= oid[:, 1:] != oid[:, :-1]
    crease[1:] |= oid[1:] != oid[:-1]
    crease[:-1] |= oid[1:] != oid[:-1]
    both = (oid > 0) & (exact.object_id == oid) & ~crease
    assert both.sum() > 300
    diff = np.abs(paper.rgba[both][:, :3] - exact.rgba[both][:, :3]).max(axis=1)
    assert np.mean(diff < 1e-2) > 0.98


def test_a_marching_mode_is_checked():
    scene = make_scene("single_layer_scaled", [([0, 0, 0], 0.5)])
    scene.render.marching = "SPHERE"
    with pytest.raises(SceneError, match="render.marching"):
        scene.validate()
