"""Three or more blobs in mutual contact (docs/math.md 5.1): each blob is the part of the union
where its deformed field is the largest, so no point lies in two blobs and contacts have no gap."""

import numpy as np
import pytest

from skeleton_blobs.backend import fields as F
from skeleton_blobs.backend.prepare import prepare

from conftest import make_scene

MODELS = ["dual_layer", "single_layer", "single_layer_scaled"]


def cluster(model, seed, n, spread=0.6, **dfm):
    """n blobs around a common centre, each touching its neighbours; every third a short line."""
    rng = np.random.default_rng(seed)
    blobs = []
    for i in range(n):
        ang = 2 * np.pi * i / n + rng.uniform(-0.2, 0.2)
        c = spread * np.array([np.cos(ang), np.sin(ang), rng.uniform(-0.2, 0.2)])
        r = rng.uniform(0.6, 0.9)
        if i % 3 == 2:
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            blobs.append((np.array([c - 0.4 * d, c + 0.4 * d]), 0.7 * r))
        else:
            blobs.append((c, r))
    return make_scene(model, blobs, **dfm)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("n,seed", [(3, 1), (4, 2), (5, 3), (6, 4)])
def test_no_point_lies_in_two_blobs_and_contacts_have_no_gap(renderer, model, n, seed):
    scene = cluster(model, seed, n)
    ref = F.ReferenceScene(scene)
    assert ref.collides.sum(axis=1).min() >= 2  # mutual contacts: every blob presses two others or more
    pts = np.random.default_rng(seed).uniform(-2.2, 2.2, (60_000, 3))
    blob = ref.blob_of(pts)
    each = [(blob == i) for i in range(n)]
    volume = [e.mean() for e in each]
    # one owner per point: the volume where two blobs are inside is none at all
    assert (np.sum(each, axis=0) <= 1).all()
    # the blobs together are the union of the deformed fields, undeformed blobs included: no gap
    inside_any = np.any([ref.g(i, pts) > ref.iso() for i in range(n)], axis=0)
    undeformed = np.any([F.skeleton_distance(pts, *ref.segs[i]) < ref.params[i]["rho"] for i in range(n)], axis=0)
    assert np.all(blob[inside_any | undeformed] >= 0)
    assert min(volume) > 0.002
    # along every contact (between the two skeletons' closest points) the union is closed
    for i in range(n):
        for j in range(i + 1, n):
            if ref.collides[i, j]:
                a, b, _ = F.closest_points_skeletons(*ref.segs[i], *ref.segs[j])
                line = a + np.linspace(0, 1, 101)[:, None] * (b - a)
                assert np.all(ref.blob_of(line) >= 0)
    # and the kernels own points as the reference does (away from ties)
    g, owner = renderer.evaluate(scene, pts)
    g_ref, owner_ref = ref.evaluate(pts)
    clear = g_ref > 1e-3
    assert np.mean(owner[clear] == owner_ref[clear]) > 0.999


def test_the_old_per_blob_sets_did_overlap():
    """What the rule mends: {g_i > iso} of different blobs overlap in a cluster of four."""
    scene = cluster("single_layer", 2, 4)
    ref = F.ReferenceScene(scene)
    pts = np.random.default_rng(0).uniform(-2.2, 2.2, (60_000, 3))
    sets = np.stack([ref.g(i, pts) > ref.iso() for i in range(4)])
    smallest = sets.mean(axis=1).min()
    assert (sets.sum(axis=0) >= 2).mean() > 0.1 * smallest


@pytest.mark.parametrize("n", [2, 3])
def test_a_40_frame_approach_has_no_jump_at_first_contact(renderer, n):
    """The scaled model grows its bulges from zero: the picture changes at first contact no more
    than it does from the approach alone, for a cluster as for a pair."""
    coverage, touching = [], []
    for frame in range(40):
        spread = 1.2 - 0.015 * frame
        scene = cluster("single_layer_scaled", 9, n, spread=spread)
        scene.render.width = scene.render.height = 96
        for o in scene.objects:
            o.params = {"width": 0.7 * 3.3}
            o.points = o.points[:1] if len(o.points) > 1 else o.points
        touching.append(len(prepare(scene.validate()).pairs) > 0)
        coverage.append((renderer.render(scene).object_id > 0).sum())
    first = touching.index(True)
    assert 0 < first < 39
    steps = np.abs(np.diff(coverage))
    assert steps[first - 1] <= 3 * np.median(steps) + 2


def press(model, n, frame, preserve):
    """n blobs (two, or four on a square) pressed together over 40 frames, from apart to deep."""
    t = frame / 39.0
    if n == 2:
        centres = [(-1.05 + 0.45 * t, 0, 0), (1.05 - 0.45 * t, 0, 0)]
    else:
        d = 1.0 - 0.35 * t
        centres = [(-d, -d, 0), (d, -d, 0), (-d, d, 0), (d, d, 0)]
    blobs = [(c, 1.0 if k % 2 == 0 else 0.85) for k, c in enumerate(centres)]
    return make_scene(model, blobs, preserve_volume=preserve)


# the dual layer's pair in the fast tier; the single layers' pairs (3-4 s each) and four blobs (8-13 s) slow
@pytest.mark.parametrize("model, n", [("dual_layer", 2)]
                         + [pytest.param(m, 2, marks=pytest.mark.slow) for m in MODELS if m != "dual_layer"]
                         + [pytest.param(m, 4, marks=pytest.mark.slow) for m in MODELS])
def test_preserve_volume_keeps_every_blob_at_its_rest_volume_through_a_press(renderer, model, n):
    worst_off, worst_on = 0.0, 0.0
    for frame in range(40):
        off, rest = renderer.blob_volumes(press(model, n, frame, False))
        on, rest_on = renderer.blob_volumes(press(model, n, frame, True))
        assert np.allclose(rest, rest_on)
        worst_off = max(worst_off, float(np.max(np.abs(off / rest - 1))))
        worst_on = max(worst_on, float(np.max(np.abs(on / rest - 1))))
    assert worst_on <= 0.01, worst_on
    assert worst_off > 0.02  # what it mends: the model alone does not keep volume


def test_rest_volume_of_a_point_blob_is_a_balls():
    from skeleton_blobs.backend.renderer import Renderer

    r = Renderer("cpu", notice=lambda m: None)
    _, rest = r.blob_volumes(make_scene(blobs=[([0, 0, 0], 0.7)]), samples=64)
    assert rest[0] == pytest.approx(4.0 / 3.0 * np.pi * 0.7 ** 3, rel=2e-3)


def test_preserve_volume_off_leaves_the_picture_and_on_changes_only_touching_blobs(renderer):
    scene = press("single_layer_scaled", 2, 30, False)
    plain = renderer.render(scene).object_id
    kept = renderer.render(press("single_layer_scaled", 2, 30, True)).object_id
    assert (plain != kept).sum() > 0  # the bulges are smaller: some pixels change
    apart = renderer.render(press("single_layer_scaled", 2, 0, True)).object_id  # no contact yet
    assert np.array_equal(apart, renderer.render(press("single_layer_scaled", 2, 0, False)).object_id)


def test_the_volumes_command(tmp_path, capsys):
    import json

    from skeleton_blobs.backend.sceneio import scene_to_dict
    from skeleton_blobs.cli import main

    path = tmp_path / "pair.json"
    path.write_text(json.dumps(scene_to_dict(press("dual_layer", 2, 39, False))))
    assert main(["volumes", str(path), "--device", "cpu"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and all("at rest" in ln and "%" in ln for ln in lines)


def _top_view_hits(renderer, scene, width):
    """Hit points, owners and normals of an orthographic top view (the camera at z = 10)."""
    res = renderer.render(scene, width, width)
    ys, xs = np.nonzero(res.object_id > 0)
    size = scene.camera.ortho_scale / width
    points = np.c_[(xs + 0.5) * size - scene.camera.ortho_scale / 2,
                   scene.camera.ortho_scale / 2 - (ys + 0.5) * size, 10.0 - res.depth[ys, xs]]
    return res, points, res.object_id[ys, xs] - 1


def _normal_jumps_off_the_rims(res, margin=2):
    """The largest angle (degrees) between the normals of neighbouring hit pixels, leaving out
    those within `margin` pixels of a change of owner (contact rims and silhouettes, creases by
    design)."""
    oid, n = res.object_id, res.normal
    near = np.zeros(oid.shape, bool)
    for axis in (0, 1):
        step = np.diff(oid, axis=axis) != 0
        pad = [(0, 0), (0, 0)]
        pad[axis] = (1, 0)
        near |= np.pad(step, pad)
        pad[axis] = (0, 1)
        near |= np.pad(step, pad)
    for _ in range(margin):
        near = near | np.roll(near, 1, 0) | np.roll(near, -1, 0) | np.roll(near, 1, 1) | np.roll(near, -1, 1)
    worst = 0.0
    for a, b, ka, kb in ((n[:, 1:], n[:, :-1], near[:, 1:], near[:, :-1]), (n[1:], n[:-1], near[1:], near[:-1])):
        ok = ~ka & ~kb & (oid[: a.shape[0], : a.shape[1]] > 0)
        cos = np.clip(np.einsum("...i,...i->...", a, b), -1.0, 1.0)[ok]
        worst = max(worst, float(np.degrees(np.arccos(cos.min()))))
    return worst


def _dual_packs():
    top = dict(eye=(0, 0, 10), target=(0, 0, 0), up=(0, 1, 0), scale=7.0)
    from conftest import ortho_camera

    cam = ortho_camera(**top)
    square = [([x, y, 0], 1.0) for x in (-0.6, 0.6) for y in (-0.6, 0.6)]
    cube = [([x, y, z], 1.0) for x in (-0.45, 0.45) for y in (-0.45, 0.45) for z in (-0.45, 0.45)]
    return {
        "pair, a = 1": make_scene("dual_layer", [([-0.5, 0, 0], 1.0), ([0.5, 0, 0], 1.0)], camera=cam, a=1.0),
        "square of 4": make_scene("dual_layer", square, camera=cam),
        "square of 4, a = 0.8": make_scene("dual_layer", square, camera=cam, a=0.8),
        "cube of 8": make_scene("dual_layer", cube, camera=cam),
    }


@pytest.mark.parametrize("name", list(_dual_packs()))
def test_dual_layer_bulges_never_reach_their_support(renderer, name):
    """docs/math.md 4.7: the bulges fade out before the support R, so the deformed surface is a
    level set of g and never the sphere r_i = R, where g jumped from above iso to 0 (before, at the
    paper's defaults but for a: 864 of 2,296 hit pixels of the pair, 44, 908 and 188 of the
    squares and the cube). Checked against the float64
    reference: every hit is on G = 0 inside the support, its normal is the reference's gradient,
    and neighbouring normals turn smoothly off the contact rims."""
    scene = _dual_packs()[name]
    ref = F.ReferenceScene(scene)
    res, points, owner = _top_view_hits(renderer, scene, 96)
    assert len(points) > 1000
    support = np.array([ref.params[o]["R"] for o in owner])
    dist = np.array([F.skeleton_distance(points[k:k + 1], *ref.segs[o])[0] for k, o in enumerate(owner)])
    assert np.all(dist < support * (1 - 1e-3)), int(np.sum(dist >= support * (1 - 1e-3)))
    g, _ = ref.evaluate(points)
    assert np.abs(g).max() < 0.02  # on the level set (the jump at the support was about 1)
    h = 1e-5
    grad = np.zeros_like(points)
    for b in np.unique(owner):
        sel = owner == b
        for ax in range(3):
            d = np.zeros(3)
            d[ax] = h
            grad[sel, ax] = (ref.g(b, points[sel] + d) - ref.g(b, points[sel] - d)) / (2 * h)
    n_ref = -grad / np.linalg.norm(grad, axis=1, keepdims=True)
    n = res.normal[res.object_id > 0]
    assert np.percentile(np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, n_ref), -1, 1))), 99) < 1.0
    assert _normal_jumps_off_the_rims(res) < 40.0
