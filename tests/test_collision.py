"""docs/math.md section 3: closest points, collision, compression and the contact point."""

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
    frame = prepare(scene.validate())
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
            fr = prepare(scene.validate())
            ref = F.ReferenceScene(scene)
            got = {tuple(p) for p in fr.pairs.tolist()}
            want = {(i, j) for i, j in zip(*np.nonzero(np.triu(ref.collides)))}
            assert got == want
            for (i, j), (di, dj) in zip(fr.pairs.tolist(), fr.pair_delta):
                assert di == pytest.approx(ref.delta[i, j]) and dj == pytest.approx(ref.delta[j, i])


def _flat(objs):
    """points, point counts and cyclic flags of BlobObjects, as a ValidScene holds them."""
    return (np.concatenate([o.points for o in objs]), [len(o.points) for o in objs], [o.cyclic for o in objs])


def test_flat_segment_arrays_match_per_object_segments():
    from skeleton_blobs.backend.blobs import BlobObject
    from skeleton_blobs.backend.prepare import skeleton_segment_arrays

    r = np.random.default_rng(3)
    objs = [BlobObject(name=str(i), points=r.normal(size=(int(r.integers(1, 6)), 3)), cyclic=bool(r.random() < 0.5))
            for i in range(40)]
    a, b, obj_seg = skeleton_segment_arrays(*_flat(objs))
    for o, (first, count) in zip(objs, obj_seg):
        ea, eb = F.skeleton_segments(o.points, o.cyclic)
        assert np.array_equal(a[first:first + count], ea) and np.array_equal(b[first:first + count], eb)


def _random_segments(r, n_obj, spread, outliers=False):
    """Flat segment arrays of n_obj skeletons: points, open and closed polylines, some degenerate."""
    from skeleton_blobs.backend.blobs import BlobObject
    from skeleton_blobs.backend.prepare import skeleton_segment_arrays

    objs = []
    for i in range(n_obj):
        k = int(r.choice([1, 1, 2, 3, 5]))
        p = r.uniform(-spread, spread, 3) + np.cumsum(r.normal(scale=0.7, size=(k, 3)), axis=0)
        if r.random() < 0.05:
            p[:] = p[0]  # all points equal: zero-length segments
        objs.append(BlobObject(name=str(i), points=p, cyclic=bool(r.random() < 0.3)))
    a, b, obj_seg = skeleton_segment_arrays(*_flat(objs))
    rho = r.uniform(0.1, 0.8, n_obj)
    if outliers:
        rho[:3] = [6.0, 0.001, 3.0]  # one huge blob, one tiny one
    return a, b, np.repeat(np.arange(n_obj), obj_seg[:, 1]), rho


def _colliding(pairs, dist, rho):
    hit = rho[pairs[:, 0]] + rho[pairs[:, 1]] - dist > 0
    return pairs[hit], dist[hit]


@pytest.mark.parametrize("seed,n_obj,spread,outliers", [(0, 60, 3.0, False), (1, 400, 8.0, True), (2, 2, 0.5, False),
                                                        (3, 300, 1.0, False)])
def test_device_pair_search_matches_numpy(renderer, seed, n_obj, spread, outliers):
    """DeviceOps.pairs (a BVH on the Warp device) finds exactly collide_numpy's pairs and D."""
    from skeleton_blobs.backend.prepare import collide_numpy

    a, b, owner, rho = _random_segments(np.random.default_rng(seed), n_obj, spread, outliers)
    want, want_d = _colliding(*collide_numpy(a, b, owner, rho), rho)
    got, got_d = _colliding(*renderer.prepare_ops.pairs(a, b, owner, rho), rho)
    assert len(want) > 0 or n_obj == 2
    assert np.array_equal(got, want)
    np.testing.assert_allclose(got_d, want_d, rtol=0, atol=1e-12)


def test_device_pair_search_grows_its_output():
    """More touching segment pairs than the first buffer holds: counted, then searched again larger."""
    from skeleton_blobs.backend.prepare import collide_numpy
    from skeleton_blobs.backend.prepare.ops import DeviceOps

    finder = DeviceOps("cpu")
    r = np.random.default_rng(5)
    n = 120  # all in one small ball: every pair collides, 7140 pairs > the 1024 first held
    a = r.uniform(-0.5, 0.5, (n, 3))
    owner, rho = np.arange(n), np.full(n, 1.0)
    got, d = finder.pairs(a, a.copy(), owner, rho)
    want, want_d = collide_numpy(a, a.copy(), owner, rho)
    assert finder.last_hits == n * (n - 1) // 2 and finder.capacity >= finder.last_hits
    assert np.array_equal(got, want) and np.allclose(d, want_d, rtol=0, atol=1e-12)


def test_device_pair_search_in_parts_and_refitted_matches_numpy():
    """From 4096 segments the CPU searches in parts at once; a frame with as many segments refits
    the last frame's tree instead of building one: both find collide_numpy's pairs."""
    from skeleton_blobs.backend.prepare import collide_numpy
    from skeleton_blobs.backend.prepare.ops import DeviceOps

    finder = DeviceOps("cpu")
    r = np.random.default_rng(11)
    a, b, owner, rho = _random_segments(r, 2400, 14.0)
    assert len(a) >= 4096
    for frame in range(3):  # built, then refitted to moved segments
        move = r.normal(scale=0.3, size=(owner.max() + 1, 3))[owner]
        fa, fb = a + move * frame, b + move * frame
        want, want_d = _colliding(*collide_numpy(fa, fb, owner, rho), rho)
        got, got_d = _colliding(*finder.pairs(fa, fb, owner, rho), rho)
        assert finder._tree[4] == frame and len(want) > 500
        assert np.array_equal(got, want)
        np.testing.assert_allclose(got_d, want_d, rtol=0, atol=1e-12)


def test_renderer_prepare_matches_reference_frame(renderer):
    """The renderer's prepare (pair search and grid on its device) builds the numpy reference's frame."""
    from skeleton_blobs.backend.bench import generate_scene

    scene = generate_scene(160, 40, 64, 48, seed=3)
    ref, got = prepare(scene), renderer.prepare(scene)
    assert len(ref.pairs) > 100
    assert np.array_equal(got.pairs, ref.pairs)
    np.testing.assert_allclose(got.pair_delta, ref.pair_delta, rtol=0, atol=1e-12)
    assert np.array_equal(got.nbr_obj, ref.nbr_obj)
    assert np.array_equal(got.cell_start, ref.cell_start) and np.array_equal(got.cell_items, ref.cell_items)
    assert got.grid_cell == ref.grid_cell and np.array_equal(got.grid_dims, ref.grid_dims)


@pytest.mark.parametrize("seed,n_obj,spread,outliers", [(0, 60, 3.0, False), (1, 400, 8.0, True), (2, 1, 0.5, False)])
def test_device_grid_matches_numpy(renderer, seed, n_obj, spread, outliers):
    """DeviceOps.grid builds grid_runs_numpy's cell runs, item for item, for boxes of any size."""
    from skeleton_blobs.backend.prepare import grid_over, grid_runs_numpy

    a, b, owner, rho = _random_segments(np.random.default_rng(seed), n_obj, spread, outliers)
    lo, hi = np.minimum(a, b) - rho[owner][:, None], np.maximum(a, b) + rho[owner][:, None]
    for hint in (2.0 * np.median(rho), 0.05, 1e3):  # typical, many small cells (clamped), one cell
        origin, cell, dims = grid_over(lo, hi, hint)
        want_start, want_items = grid_runs_numpy(lo, hi, owner, origin, cell, dims)
        got_start, got_items = renderer.prepare_ops.grid(lo, hi, owner, origin, cell, dims)
        assert np.array_equal(got_start, want_start) and np.array_equal(got_items, want_items)
        assert got_items[:, 2].max() >= 1 and got_start[-1] == len(want_items)


def test_candidate_pairs_by_brute_force_and_by_grid_agree(monkeypatch):
    """prepare.host.candidate_pairs tests every pair of a few boxes and bins many in a grid: the
    same pairs, boxes that only touch included, and owners numbered as the caller has them (the
    dynamics' segment indices, some of them past the box count)."""
    from skeleton_blobs.backend.prepare import host

    rng = np.random.default_rng(3)
    cases = []
    for trial in range(120):
        n = int(rng.integers(2, 160))
        c = rng.uniform(-5, 5, (n, 3)) * rng.uniform(0.2, 3)
        s = rng.uniform(0.1, 2, (n, 1))
        lo, hi = c - s, c + s * rng.uniform(0.5, 1.5, (n, 3))
        if trial % 3 == 0:  # boxes that touch another's face exactly
            hi[1:, 0] = np.maximum(hi[1:, 0], lo[:-1, 0])
        owner = np.sort(rng.integers(0, max(1, n // 2), n)) + int(rng.integers(0, 3)) * n
        cases.append((lo, hi, owner))
    brute = [host.candidate_pairs(*c) for c in cases]
    monkeypatch.setattr(host, "BRUTE_FORCE_BOXES", 1)
    grid = [host.candidate_pairs(*c) for c in cases]
    for case, ((lo, hi, owner), b, g) in enumerate(zip(cases, brute, grid)):
        assert np.array_equal(b, g)
        for i, j in b if case < 20 else ():  # each pair's owners have boxes that overlap
            assert i < j
            a, c = np.flatnonzero(owner == i), np.flatnonzero(owner == j)
            assert np.any(np.all((lo[a][:, None] <= hi[c][None]) & (lo[c][None] <= hi[a][:, None]), axis=2))
    assert sum(len(b) for b in brute) > 200
    far = host.candidate_pairs(np.array([[0.0, 0, 0], [0.5, 0, 0], [10, 0, 0]]),
                               np.array([[1.0, 1, 1], [1.5, 1, 1], [11, 1, 1]]), np.array([5, 9, 12]))
    assert far.tolist() == [[5, 9]]
