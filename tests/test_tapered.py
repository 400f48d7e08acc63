"""Tapered lines (docs/math.md 1.1): a line blob whose width changes along each segment. The
silhouette is the tube of radius rho w(t); the fast path gives the naive reference's picture;
the field's gradient is its derivative; tapered blobs in contact meet on one surface; untapered
scenes are as before; and scene files carry the widths."""

import json

import numpy as np
import pytest

from skeleton_blobs.backend import mesh as M
from skeleton_blobs.backend.bench import agreement, naive_render
from skeleton_blobs.backend.checks import SceneError
from skeleton_blobs.backend.sceneio import scene_from_dict, scene_to_dict

from conftest import make_scene, ortho_camera
from helpers import assert_closed_and_wound, nearest, signed_volume, surface_distance

MODELS = ["single_layer_scaled", "single_layer", "dual_layer"]
LINE = [[-2.2, 0, -0.4], [0.1, 0, 0.6], [2.0, 0, -0.2]]


def tube_mask(points, widths, rho, width, height, scale):
    """Pixels an orthographic camera looking along +Y sees inside the tube: a point of the plane
    y = 0 (the skeleton's) within rho w(t) of the segment, t its nearest point's parameter."""
    xs = (np.arange(width) + 0.5) / width * scale - scale / 2
    zs = scale * height / width / 2 - (np.arange(height) + 0.5) / height * scale * height / width
    X, Z = np.meshgrid(xs, zs)
    p = np.stack([X, np.zeros_like(X), Z], axis=-1).reshape(-1, 3)
    best = np.full(len(p), np.inf)
    for a, b, wa, wb in zip(points[:-1], points[1:], widths[:-1], widths[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        d = np.linalg.norm(p - (a + t[:, None] * (b - a)), axis=1)
        best = np.minimum(best, d / (wa + (wb - wa) * t))
    return (best < rho).reshape(height, width)


@pytest.mark.parametrize("model", MODELS)
def test_a_tapered_line_is_the_tube_of_its_widths(renderer, model):
    widths = [0.25, 1.6, 0.5]
    scene = make_scene(model, [(LINE, 0.5, {"widths": widths})], camera=ortho_camera(scale=6.0), width=120, height=80)
    got = renderer.render(scene).object_id > 0
    want = tube_mask(LINE, widths, 0.5, 120, 80, 6.0)
    assert (got & want).sum() / (got | want).sum() >= 0.99
    # thicker in the middle than at the thin end
    cols = got.sum(axis=0)
    assert cols[60] > 2.5 * cols[12]


@pytest.mark.parametrize("model", MODELS)
def test_the_fast_path_matches_the_naive_reference_on_tapered_lines(renderer, model):
    blobs = [(LINE, 0.5, {"widths": [0.3, 1.5, 0.6]}), ([0.3, 0, 1.2], 0.6),
             ([[-1, 0.2, -1.3], [1.5, -0.1, -1.0]], 0.4, {"widths": [1.6, 0.5]})]
    scene = make_scene(model, blobs, camera=ortho_camera(scale=7.0), width=96, height=72)
    frame = renderer.prepare(scene.validate())
    assert frame.tapered and len(frame.pairs) >= 1
    iou, owner, depth = agreement(renderer.render(scene), naive_render(renderer, scene))
    assert iou == 1.0 and owner == 1.0 and depth == 0.0


def test_the_gradient_is_the_derivative_of_the_tapered_field(renderer):
    scene = make_scene(blobs=[(LINE, 0.5, {"widths": [0.3, 1.5, 0.6]}), ([0.4, 0.3, 1.1], 0.6)])
    rng = np.random.default_rng(3)
    pts = np.array(LINE[1]) + rng.normal(scale=0.5, size=(200, 3))
    g, owner = renderer.evaluate(scene, pts)
    pts, owner = pts[owner == 0], owner[owner == 0]
    grad = renderer.object_gradient(scene, 0, pts)
    h = 1e-3
    num = np.stack([(renderer.evaluate(scene, pts + h * e)[0] - renderer.evaluate(scene, pts - h * e)[0]) / (2 * h)
                    for e in np.eye(3)], axis=1)
    ok = np.linalg.norm(num, axis=1) > 0.05
    rel = np.linalg.norm(grad[ok] - num[ok], axis=1) / np.linalg.norm(num[ok], axis=1)
    assert ok.sum() > 50 and np.median(rel) < 1e-2


@pytest.mark.slow  # (two meshes at voxel 0.03: seconds)
def test_tapered_blobs_in_contact_meet_on_one_surface(renderer):
    blobs = [([[-2.0, 0, 0], [-0.1, 0, 0.2]], 0.5, {"widths": [0.4, 1.4]}),
             ([[0.2, 0.1, -0.2], [2.0, 0, 0.1]], 0.5, {"widths": [1.5, 0.5]})]
    scene = make_scene(blobs=blobs)
    assert len(renderer.prepare(scene.validate()).pairs) == 1
    union = M.extract(renderer, scene, voxel=0.03)
    sep = M.extract(renderer, scene, voxel=0.03, separate=True)
    assert_closed_and_wound(sep)
    p0, p1 = sep.vertices[sep.vertex_blob == 0], sep.vertices[sep.vertex_blob == 1]
    d0, d1 = nearest(p0, p1), nearest(p1, p0)
    shared = d0 < 1e-3 * sep.voxel
    assert shared.sum() > 100 and shared.sum() == (d1 < 1e-3 * sep.voxel).sum()  # the same points: no gap
    v0 = signed_volume(sep, sep.triangles[sep.triangle_blob == 0])
    v1 = signed_volume(sep, sep.triangles[sep.triangle_blob == 1])
    assert abs(v0 + v1 - signed_volume(union)) <= 2e-3 * signed_volume(union)  # no overlap
    dist = surface_distance(renderer, scene, union.vertices)  # (a closed groove's within a voxel: docs/math.md 11)
    assert dist[~union.groove].max() <= union.voxel / 2 and dist.max() <= union.voxel
    assert np.median(dist) <= union.voxel * 1e-3


def test_widths_of_one_are_no_tapering(renderer):
    plain = make_scene(blobs=[(LINE, 0.5), ([0.3, 0, 1.2], 0.6)], camera=ortho_camera(), width=64, height=48)
    ones = make_scene(blobs=[(LINE, 0.5, {"widths": [1.0, 1.0, 1.0]}), ([0.3, 0, 1.2], 0.6)], camera=ortho_camera(),
                      width=64, height=48)
    assert ones.validate().widths is None
    a, b = renderer.render(plain), renderer.render(ones)
    assert np.array_equal(a.rgba, b.rgba) and np.array_equal(a.depth, b.depth)
    # a constant width is a thicker line: the same as its radius times the width
    twice = make_scene(blobs=[(LINE, 0.5, {"widths": [2.0, 2.0, 2.0]})], camera=ortho_camera(), width=64, height=48)
    thick = make_scene(blobs=[(LINE, 1.0)], camera=ortho_camera(), width=64, height=48)
    assert np.array_equal(renderer.render(twice).object_id > 0, renderer.render(thick).object_id > 0)


def test_scene_files_carry_widths_and_bad_ones_are_named(renderer):
    scene = make_scene(blobs=[(LINE, 0.5, {"widths": [0.3, 1.5, 0.6]}), ([0.3, 0, 1.2], 0.6)], width=48, height=32)
    data = json.loads(json.dumps(scene_to_dict(scene)))
    assert data["objects"][0]["widths"] == [0.3, 1.5, 0.6] and "widths" not in data["objects"][1]
    assert np.array_equal(renderer.render(scene_from_dict(data)).rgba, renderer.render(scene).rgba)
    with pytest.raises(SceneError, match=r"unknown key 'widths'"):
        scene_from_dict(dict(data, version=1, camera=dict(data["camera"])))
    for bad in ([1.0, 2.0], [1.0, 0.0, 1.0], [1.0, float("nan"), 1.0], "wide"):
        broken = json.loads(json.dumps(data))
        broken["objects"][0]["widths"] = bad
        with pytest.raises(SceneError, match=r"objects\[0\].*widths"):
            scene_from_dict(broken)


def test_a_tapered_lines_rest_volume_is_its_tubes(renderer):
    """A straight line tapering from 0.25 to 0.75: a conical frustum with its round ends."""
    scene = make_scene(blobs=[([[-2, 0, 0], [2, 0, 0]], 0.5, {"widths": [0.5, 1.5]})]).validate()
    r1, r2 = 0.25, 0.75
    want = np.pi * 4 / 3 * (r1 * r1 + r1 * r2 + r2 * r2) + 2 / 3 * np.pi * (r1 ** 3 + r2 ** 3)
    assert renderer.rest_volumes(scene)[0] == pytest.approx(want, rel=0.01)


def test_a_line_tapered_to_a_point_keeps_a_usable_step(renderer):
    """Blender curves often taper to 0: the step follows the line down to a sixteenth of its
    widest part, not to the vanishing tip (which would make every ray crawl)."""
    tip = make_scene(blobs=[(LINE, 0.5, {"widths": [0.001, 1.5, 0.001]})], width=48, height=32).validate()
    frame = renderer.prepare(tip)
    assert frame.dt == pytest.approx(tip.render.marching_step(0.5 * 1.5 / 16))
    assert renderer.render(tip).object_id.any()
