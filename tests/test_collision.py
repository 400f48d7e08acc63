"""SPEC 3: closest points, collision, compression and the contact point."""

import numpy as np
import pytest

from skeleton_blobs.backend import fields as F
from skeleton_blobs.backend.prepare import prepare
from conftest import make_scene

rng = np.random.default_rng(7)


def brute_segment_distance(p1, q1, p2, q2, n=2001):
    s = np.linspace(0, 1, n)
    a = p1 + np.outer(s, q1 - p1)
    b = p2 + np.outer(s, q2 - p2)
    # exact in t for each sample of s: project onto segment 2
    return F.point_segment_distance(a, p2, q2).min(), F.point_segment_distance(b, p1, q1).min()


@pytest.mark.parametrize("case", [
    ("crossing", [0, 0, 0], [2, 0, 0], [1, -1, 0], [1, 1, 0], 0.0),
    ("skew", [0, 0, 0], [2, 0, 0], [1, -1, 1], [1, 1, 1], 1.0),
    ("parallel_overlap", [0, 0, 0], [2, 0, 0], [1, 1, 0], [3, 1, 0], 1.0),
    ("parallel_apart", [0, 0, 0], [1, 0, 0], [3, 1, 0], [4, 1, 0], np.sqrt(5.0)),
    ("collinear", [0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], 1.0),
    ("touching_end", [0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 1, 0], 0.0),
    ("zero_length_first", [1, 1, 0], [1, 1, 0], [0, 0, 0], [2, 0, 0], 1.0),
    ("zero_length_second", [0, 0, 0], [2, 0, 0], [3, 0, 0], [3, 0, 0], 1.0),
    ("both_points", [0, 0, 0], [0, 0, 0], [0, 3, 4], [0, 3, 4], 5.0),
    ("t_shape", [0, 0, 0], [2, 0, 0], [1, 0.5, 0], [1, 3, 0], 0.5),
])
def test_segment_segment_cases(case):
    _, p1, q1, p2, q2, expect = case
    p1, q1, p2, q2 = (np.array(v, float) for v in (p1, q1, p2, q2))
    c1, c2, s, t = F.closest_points_segments(p1, q1, p2, q2)
    assert np.linalg.norm(c2 - c1) == pytest.approx(expect, abs=1e-9)
    assert 0 <= s <= 1 and 0 <= t <= 1
    # c1 is on segment 1, c2 on segment 2
    assert F.point_segment_distance(c1, p1, q1) == pytest.approx(0, abs=1e-9)
    assert F.point_segment_distance(c2, p2, q2) == pytest.approx(0, abs=1e-9)


def test_segment_segment_random_against_brute_force():
    for _ in range(200):
        p1, q1, p2, q2 = rng.normal(size=(4, 3))
        if rng.random() < 0.2:  # nearly parallel
            q2 = p2 + (q1 - p1) * rng.uniform(0.2, 2) + rng.normal(scale=1e-7, size=3)
        c1, c2, _, _ = F.closest_points_segments(p1, q1, p2, q2)
        d = np.linalg.norm(c2 - c1)
        b1, b2 = brute_segment_distance(p1, q1, p2, q2)
        assert d <= min(b1, b2) + 1e-6  # near-parallel: float64 cancellation, far below float32
        assert d == pytest.approx(min(b1, b2), abs=2e-3)


def collide_pair(model, a, ra, b, rb, **kw):
    scene = make_scene(model, [(a, ra, kw.get("ea", {})), (b, rb, kw.get("eb", {}))])
    frame = prepare(scene)
    return scene, frame


@pytest.mark.parametrize("model", ["dual_layer", "single_layer", "single_layer_scaled"])
def test_point_point(model):
    _, fr = collide_pair(model, [0, 0, 0], 1.0, [1.5, 0, 0], 1.0)
    assert fr.pairs.tolist() == [[0, 1]]
    e = 2.0 - 1.5
    assert fr.pair_delta[0] == pytest.approx([e / 2, e / 2])
    _, fr = collide_pair(model, [0, 0, 0], 1.0, [2.0001, 0, 0], 1.0)  # just apart: D >= rho_i + rho_j
    assert len(fr.pairs) == 0


def test_point_segment_and_segment_segment():
    _, fr = collide_pair("single_layer", [[-2, 0, 0], [2, 0, 0]], 0.5, [[0.3, 0.9, 0]], 0.5)
    assert fr.pairs.tolist() == [[0, 1]]
    assert fr.pair_delta[0].sum() == pytest.approx(1.0 - 0.9)
    # crossing line skeletons at distance 0.6 in z
    _, fr = collide_pair("single_layer", [[-2, 0, 0], [2, 0, 0]], 0.5, [[0, -2, 0.6], [0, 2, 0.6]], 0.5)
    assert fr.pair_delta[0].sum() == pytest.approx(0.4)
    # parallel
    _, fr = collide_pair("single_layer", [[-2, 0, 0], [2, 0, 0]], 0.5, [[-1, 0.8, 0], [3, 0.8, 0]], 0.5)
    assert fr.pair_delta[0].sum() == pytest.approx(0.2)
    # zero-length segment in a polyline and a degenerate (all points equal) curve
    _, fr = collide_pair("single_layer", [[0, 0, 0], [0, 0, 0], [1, 0, 0]], 0.5, [[0.5, 0.7, 0]] * 3, 0.5)
    assert fr.pair_delta[0].sum() == pytest.approx(0.3)
    # touching exactly: no collision (D = rho_i + rho_j is not < )
    _, fr = collide_pair("single_layer", [[-2, 0, 0], [2, 0, 0]], 0.5, [[-2, 1.0, 0], [2, 1.0, 0]], 0.5)
    assert len(fr.pairs) == 0


def test_polyline_minimum_over_segments():
    zig = [[-3, 0, 0], [-1, 2, 0], [1, 0, 0], [3, 2, 0]]
    _, fr = collide_pair("single_layer", zig, 0.4, [[1, -0.5, 0]], 0.4)
    assert fr.pair_delta[0].sum() == pytest.approx(0.8 - 0.5)
    # closed polyline: the closing segment counts
    sq = [[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]]
    _, fr = collide_pair("single_layer", sq, 0.3, [[-0.4, 1.0, 0]], 0.3, ea={"cyclic": True})
    assert fr.pair_delta[0].sum() == pytest.approx(0.2)
    _, fr = collide_pair("single_layer", sq, 0.3, [[-0.4, 1.0, 0]], 0.3)
    assert len(fr.pairs) == 0


def test_unequal_widths_single_layer_contact_point_is_F():
    scene, fr = collide_pair("single_layer", [0, 0, 0], 1.0, [1.2, 0, 0], 0.5)
    rho_i, rho_j, dist = 1.0, 0.5, 1.2
    e = rho_i + rho_j - dist
    di, dj = fr.pair_delta[0]
    assert di == pytest.approx(rho_i * e / (rho_i + rho_j))
    assert dj == pytest.approx(rho_j * e / (rho_i + rho_j))
    x = rho_i - di  # |X - C_i|
    assert x == pytest.approx(dist * rho_i / (rho_i + rho_j))  # X = F
    # f_i = f_j at X (k_i / |X - C_i| = k_j / |X - C_j|)
    k_i, k_j = rho_i * 3.3, rho_j * 3.3
    assert F.single_layer_field(x, k_i) == pytest.approx(F.single_layer_field(dist - x, k_j))


def test_unequal_stiffness_dual_layer():
    scene, fr = collide_pair("dual_layer", [0, 0, 0], 1.0, [1.5, 0, 0], 1.0,
                             ea={"params": {"rigid_radius": 1.0, "stiffness": 2.0, "influence_radius": 2.0}},
                             eb={"params": {"rigid_radius": 1.0, "stiffness": 0.5, "influence_radius": 2.0}})
    e = 0.5
    di, dj = fr.pair_delta[0]
    assert di == pytest.approx(e * 0.5 / 2.5)  # the stiffer object gives way less
    assert dj == pytest.approx(e * 2.0 / 2.5)
    assert di + dj == pytest.approx(e)


def test_compression_clamped_to_radius():
    di, dj = F.compressions("dual_layer", 1.9, 1.0, 1.0, 100.0, 0.01)
    assert di <= 1.0 and dj <= 1.0 and dj == 1.0


def test_prepare_matches_reference_pairs_on_random_scenes():
    for seed in range(5):
        r = np.random.default_rng(seed)
        blobs = []
        for _ in range(14):
            if r.random() < 0.3:
                p = r.uniform(-2, 2, 3)
                blobs.append((np.array([p, p + r.normal(size=3), p + r.normal(size=3)]), r.uniform(0.2, 0.6)))
            else:
                blobs.append((r.uniform(-2, 2, 3), r.uniform(0.2, 0.8)))
        for model in ("dual_layer", "single_layer_scaled"):
            scene = make_scene(model, blobs)
            fr = prepare(scene)
            ref = F.ReferenceScene(scene)
            got = {tuple(p) for p in fr.pairs.tolist()}
            want = {(i, j) for i, j in zip(*np.nonzero(np.triu(ref.collides)))}
            assert got == want
            for (i, j), (di, dj) in zip(fr.pairs.tolist(), fr.pair_delta):
                assert di == pytest.approx(ref.delta[i, j]) and dj == pytest.approx(ref.delta[j, i])


def test_flat_segment_arrays_match_per_object_segments():
    from skeleton_blobs.backend.prepare import skeleton_segment_arrays
    from skeleton_blobs.backend.scene import BlobObject

    r = np.random.default_rng(3)
    objs = [BlobObject(name=str(i), points=r.normal(size=(int(r.integers(1, 6)), 3)), cyclic=bool(r.random() < 0.5))
            for i in range(40)]
    a, b, obj_seg = skeleton_segment_arrays(objs)
    for o, (first, count) in zip(objs, obj_seg):
        ea, eb = F.skeleton_segments(o.points, o.cyclic)
        assert np.array_equal(a[first:first + count], ea) and np.array_equal(b[first:first + count], eb)
