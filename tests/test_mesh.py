"""The deformed blobs as a mesh (backend/mesh.py, meshio.py, `python -m skeleton_blobs mesh`):
closed and consistently wound, on the ray caster's surface, per-blob shells meeting on the
contacts, the budget, and the files."""

import json
import os
import struct
import subprocess
import sys

import numpy as np
import pytest

from skeleton_blobs.backend import fields as F
from skeleton_blobs.backend import mesh as M
from skeleton_blobs.backend import meshio
from skeleton_blobs.backend.checks import SceneError

from conftest import REPO, make_scene
from helpers import assert_closed_and_wound, nearest, random_blobs, signed_volume, surface_distance

MODELS = ["single_layer_scaled", "single_layer", "dual_layer"]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("seed", [pytest.param(0, marks=pytest.mark.slow), 1])  # (seed 0's larger meshes: slow tier)
def test_random_scenes_give_closed_meshes_on_the_surface(renderer, model, seed):
    scene = make_scene(model, random_blobs(seed, n=8, box=1.5))
    mesh = M.extract(renderer, scene)
    assert len(mesh.triangles) > 1000
    assert_closed_and_wound(mesh)
    assert signed_volume(mesh) > 0  # wound outwards
    # every vertex on the surface the ray caster finds: G's root, within voxel / 2 along the
    # gradient; or, where a blob's bound rho+ cuts the surface (G jumps there: in packed dual-layer
    # scenes bulges reach the support radius R), on that bound; but where a groove thinner than two
    # voxels between colliding blobs is closed, within a voxel (docs/math.md 11)
    dist = surface_distance(renderer, scene, mesh.vertices)
    assert dist[~mesh.groove].max() <= mesh.voxel / 2
    assert dist.max() <= mesh.voxel and mesh.groove.mean() < 0.01
    assert np.median(dist) <= mesh.voxel * 1e-3
    # analytic normals: unit length, pointing the way the triangles face
    assert np.allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-4)
    face = np.cross(mesh.vertices[mesh.triangles[:, 1]] - mesh.vertices[mesh.triangles[:, 0]],
                    mesh.vertices[mesh.triangles[:, 2]] - mesh.vertices[mesh.triangles[:, 0]])
    agree = np.einsum("ij,ij->i", face, mesh.normals[mesh.triangles].sum(axis=1)) > 0
    area = np.linalg.norm(face, axis=1)
    assert (area * agree).sum() / area.sum() > 0.99  # (slivers at the creases where blobs meet may not)


@pytest.mark.parametrize("model", MODELS)
def test_separate_shells_meet_on_the_contact_without_gap_or_overlap(renderer, model):
    scene = make_scene(model, [([-0.75, 0, 0], 1.0), ([0.75, 0.1, 0], 0.9)])
    union = M.extract(renderer, scene)
    sep = M.extract(renderer, scene, separate=True)
    assert sep.blobs() == [0, 1]
    assert_closed_and_wound(sep)
    v0 = signed_volume(sep, sep.triangles[sep.triangle_blob == 0])
    v1 = signed_volume(sep, sep.triangles[sep.triangle_blob == 1])
    assert v0 > 0 and v1 > 0
    # the contact: each shell's vertices there are the other's (the same points, but where the
    # contact meets the outer surface and both fields equal iso); every vertex farther than a
    # voxel from the other shell is on the union's surface, and the shells cover it within one
    # voxel (marching cubes rounds the crease where the contact meets the outer surface, which
    # costs a little volume there)
    p0, p1 = sep.vertices[sep.vertex_blob == 0], sep.vertices[sep.vertex_blob == 1]
    d0, d1 = nearest(p0, p1), nearest(p1, p0)
    assert (d0 < 1e-3 * sep.voxel).sum() > 100 and (d0 < 1e-3 * sep.voxel).sum() == (d1 < 1e-3 * sep.voxel).sum()
    assert abs(v0 + v1 - signed_volume(union)) <= 2e-3 * signed_volume(union)
    outer = np.concatenate([p0[d0 >= sep.voxel], p1[d1 >= sep.voxel]])  # beyond a voxel from the other shell
    assert surface_distance(renderer, scene, outer).max() <= sep.voxel / 2  # on the union's surface
    assert nearest(union.vertices, np.concatenate([p0, p1])).max() <= sep.voxel


def test_parts_and_attributes(renderer):
    scene = make_scene("single_layer_scaled", [([-0.75, 0, 0], 1.0, {"color": (1, 0, 0)}),
                                               ([0.75, 0, 0], 1.0, {"color": (0, 0, 1)})])
    mesh = M.extract(renderer, scene, separate=True)
    part = mesh.part(1)
    assert set(part.triangle_blob) == {1} and set(part.vertex_blob) == {1}
    assert part.triangles.max() == len(part.vertices) - 1
    assert np.allclose(part.vertex_colors, [0, 0, 1])
    assert mesh.names == ["b0", "b1"]


def test_memory_follows_the_surface_not_the_box(renderer):
    """Two blobs far apart: the lattice covers their bounds only."""
    near = M.extract(renderer, make_scene(blobs=[([0, 0, 0], 1.0), ([4, 0, 0], 1.0)]), voxel=0.125, stats=(s1 := {}))
    far = M.extract(renderer, make_scene(blobs=[([0, 0, 0], 1.0), ([400, 0, 0], 1.0)]), voxel=0.125, stats=(s2 := {}))
    assert s1["blocks"] == s2["blocks"] and s1["cells"] == s2["cells"]
    assert len(near.triangles) == len(far.triangles)


def test_voxel_budget_and_bad_settings(renderer):
    scene = make_scene(blobs=[([0, 0, 0], 1.0)])
    assert M.default_voxel(scene) == pytest.approx(1.0 / 16, rel=1e-6)
    with pytest.raises(SceneError, match="larger voxel"):
        M.extract(renderer, scene, max_triangles=100)
    for bad in (0, -1, float("nan"), float("inf"), "x"):
        with pytest.raises(SceneError, match="voxel"):
            M.extract(renderer, scene, voxel=bad)
    with pytest.raises(SceneError, match="budget"):
        M.extract(renderer, scene, max_triangles=0)
    coarse = M.extract(renderer, scene, voxel=0.5)
    assert_closed_and_wound(coarse)
    with pytest.raises(SceneError, match="lattice blocks at voxel 0.0002; use a larger voxel") as err:
        M.extract(renderer, scene, voxel=2e-4)  # (its bounds' boxes: some 10^9 blocks, refused before the work)
    assert float(str(err.value).split("about ")[1].split()[0]) > 2e-4


def test_files_round_trip(renderer, tmp_path):
    scene = make_scene(blobs=[([-0.75, 0, 0], 1.0, {"color": (1, 0.5, 0)}), ([0.75, 0, 0], 1.0)])
    mesh = M.extract(renderer, scene, voxel=0.2)
    meshio.write_mesh(mesh, str(tmp_path / "m.ply"))
    v, n, c, blob, tri = meshio.read_ply(str(tmp_path / "m.ply"))
    assert np.array_equal(v, mesh.vertices) and np.array_equal(tri, mesh.triangles)
    assert np.array_equal(blob, mesh.vertex_blob) and np.allclose(n, mesh.normals)
    assert tuple(c[mesh.vertex_blob == 0][0]) == (255, 188, 0)  # sRGB of (1, 0.5, 0)

    meshio.write_mesh(mesh, str(tmp_path / "m.obj"))
    lines = (tmp_path / "m.obj").read_text().splitlines()
    assert sum(ln.startswith("v ") for ln in lines) == len(mesh.vertices)
    assert sum(ln.startswith("f ") for ln in lines) == len(mesh.triangles)
    assert [ln for ln in lines if ln.startswith("o ")] == ["o b0", "o b1"]

    meshio.write_mesh(mesh, str(tmp_path / "m.glb"))
    data = (tmp_path / "m.glb").read_bytes()
    magic, version, total = struct.unpack_from("<4sII", data)
    assert (magic, version, total) == (b"glTF", 2, len(data))
    jlen, jtype = struct.unpack_from("<I4s", data, 12)
    doc = json.loads(data[20:20 + jlen])
    assert [m["name"] for m in doc["meshes"]] == ["b0", "b1"]
    counts = [doc["accessors"][m["primitives"][0]["indices"]]["count"] for m in doc["meshes"]]
    assert sum(counts) == 3 * len(mesh.triangles)
    assert doc["buffers"][0]["byteLength"] == struct.unpack_from("<I", data, 20 + jlen)[0]
    assert not [p for p in os.listdir(tmp_path) if "partial" in p]
    with pytest.raises(SceneError, match="ply, .obj or .glb"):
        meshio.write_mesh(mesh, str(tmp_path / "m.stl"))


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "skeleton_blobs", "mesh", *args], capture_output=True, text=True,
                          cwd=cwd)


@pytest.mark.slow
def test_mesh_command(tmp_path):
    scene = str(REPO / "sample_scenes" / "mixed.json")
    p = _cli(scene, "--out", str(tmp_path / "mixed.ply"), "--device", "cpu", "--separate")
    assert p.returncode == 0, p.stderr
    assert "triangles" in p.stdout and (tmp_path / "mixed.ply").stat().st_size > 1000
    for bad, says in ((["--out", str(tmp_path / "x.stl")], ".ply, .obj or .glb"),
                      (["--out", str(tmp_path / "x.ply"), "--voxel", "-1"], "voxel"),
                      (["--out", str(tmp_path / "x.ply"), "--frame", "3"], "only for .blend"),
                      (["--out", str(tmp_path / "x.ply"), "--max-triangles", "10"], "larger voxel")):
        p = _cli(scene, "--device", "cpu", *bad)
        assert p.returncode == 2 and says in p.stderr and p.stderr.count("\n") == 1, p.stderr
    assert not (tmp_path / "x.ply").exists()
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    p = _cli(str(broken), "--out", str(tmp_path / "y.ply"))
    assert p.returncode == 2 and p.stderr.startswith("error: ")


@pytest.mark.slow
@pytest.mark.parametrize("separate", [False, True])
def test_two_halves_on_the_cpu_give_the_same_mesh(renderer, monkeypatch, separate):
    """Large meshes are polygonised as two halves in two threads and welded: the same mesh."""
    scene = make_scene("dual_layer", random_blobs(0, n=8, box=1.5))
    whole = M.extract(renderer, scene, separate=separate)
    monkeypatch.setattr(M, "SPLIT_MIN_CELLS", 1)
    halves = M.extract(renderer, scene, separate=separate)
    assert_closed_and_wound(halves)
    assert len(halves.vertices) == len(whole.vertices) and len(halves.triangles) == len(whole.triangles)
    for b in (whole.blobs() if separate else [None]):
        pick = (lambda m: m.triangles) if b is None else (lambda m, b=b: m.triangles[m.triangle_blob == b])  # noqa: E731
        assert signed_volume(halves, pick(halves)) == pytest.approx(signed_volume(whole, pick(whole)), rel=1e-6)


@pytest.mark.parametrize("separate", [False, True])
def test_neighbour_blocks_by_table_and_by_search_give_the_same_mesh(renderer, monkeypatch, separate):
    """A region's block neighbours come from a dense table of its box, or past DENSE_MAX blocks
    from a search: the same labels (inside, outside, or which block), so the same mesh."""
    scene = make_scene("dual_layer", random_blobs(1, n=6, box=1.5))
    voxel = M.default_voxel(scene) * 2
    table = M.extract(renderer, scene, voxel=voxel, separate=separate)
    monkeypatch.setattr(M, "DENSE_MAX", 0)
    search = M.extract(renderer, scene, voxel=voxel, separate=separate)
    assert len(table.triangles) > 1000
    for a, b in [(table.vertices, search.vertices), (table.normals, search.normals),
                 (table.triangles, search.triangles), (table.triangle_blob, search.triangle_blob)]:
        assert np.array_equal(a, b)


def shells(mesh):
    """The union mesh's connected pieces: (signed volume, triangle count) of each."""
    parent = np.arange(len(mesh.vertices))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b, c in mesh.triangles.tolist():
        ra, rb, rc = find(a), find(b), find(c)
        parent[rb] = ra
        parent[find(rc)] = ra
    roots = np.array([find(v) for v in mesh.triangles[:, 0].tolist()])
    return [(signed_volume(mesh, mesh.triangles[roots == r]), int((roots == r).sum())) for r in np.unique(roots)]


def test_micro_voids_are_small_enclosed_pockets():
    """mesh.micro_voids over enclosed points (outside, every cell around on the surface), each with
    the bits of its outside axis neighbours: a lone point or a pocket of up to eight is a void; a
    pocket next to an outside point that is not enclosed is open; a longer one is kept."""
    lone = M.micro_voids(np.array([[0, 0, 0]]), np.array([0]))
    assert lone.tolist() == [True]
    pair = np.array([[0, 0, 0], [1, 0, 0]])  # joined along x: bit 0 (+x) of the first, 1 (-x) of the second
    assert M.micro_voids(pair, np.array([1, 2])).tolist() == [True, True]
    assert M.micro_voids(pair, np.array([1, 2 | 4])).tolist() == [False, False]  # +y of the second: open
    row = np.column_stack([np.arange(9), np.zeros(9, int), np.zeros(9, int)])
    bits = np.array([1] + [3] * 7 + [2])
    assert not M.micro_voids(row, bits).any()  # nine points: not a micro void
    assert M.micro_voids(row[:8], np.array([1] + [3] * 6 + [2])).all()


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("scale", [1.0, 0.6])
def test_the_union_mesh_has_no_micro_shells_at_the_contact_rims(renderer, model, scale):
    """Two points on a line: the contact rims leave pockets of a lattice point or a few between
    the bulges, which marching cubes closed in tiny inward shells (4 to 36 of them). They are
    filled (mesh.micro_voids): one closed, outward shell."""
    scene = make_scene(model, [([-0.6, 0, 0.3], 0.6), ([0.6, 0, 0.3], 0.6), ([[-1.2, 0, -0.5], [1.2, 0, -0.5]], 0.4)])
    mesh = M.extract(renderer, scene, voxel=M.default_voxel(scene.validate()) * scale)
    assert_closed_and_wound(mesh)
    pieces = shells(mesh)
    assert len(pieces) == 1 and pieces[0][0] > 0, pieces[:5]


def euler_characteristic(mesh):
    """V - E + F of a triangle mesh: 2 for a closed surface of genus 0, 2 - 2 g with g handles."""
    edges = np.sort(np.concatenate([mesh.triangles[:, [0, 1]], mesh.triangles[:, [1, 2]], mesh.triangles[:, [2, 0]]]),
                    axis=1)
    return len(np.unique(mesh.triangles)) - len(np.unique(edges, axis=0)) + len(mesh.triangles)


PRESSED_PAIRS = {
    "point/point": [([-0.75, 0, 0], 1.0), ([0.75, 0, 0], 1.0)],
    "point/line": [([0, 0, 0.75], 0.7), ([[-1.6, 0, -0.2], [1.6, 0, -0.2]], 0.5)],
    "line/line": [([[-1.5, 0, 0.35], [1.5, 0, 0.35]], 0.5), ([[0, -1.5, -0.35], [0, 1.5, -0.35]], 0.5)],
}


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("pair", sorted(PRESSED_PAIRS))
def test_pressed_pairs_meet_without_overlap_or_handles(renderer, model, pair):
    """Bulge against bulge (docs/math.md 11): the two blobs' deformed sets {g_i > iso} never
    overlap (the float64 reference, sampled), and the union mesh is one closed surface of genus 0,
    as each blob's shell is, at two voxels. Before grooves thinner than two voxels were closed
    (kernels.regions.mesh_groove_kernel), marching cubes bridged the contact rim's groove in
    places and left it open in others: genus 1 to 8 here."""
    scene = make_scene(model, PRESSED_PAIRS[pair])
    ref = F.ReferenceScene(scene)
    assert ref.collides[0, 1]
    pts = np.random.default_rng(3).uniform(-2.0, 2.0, (200_000, 3))
    assert not np.any((ref.g(0, pts) > ref.iso()) & (ref.g(1, pts) > ref.iso()))
    for voxel in (0.0625, 0.04):
        union = M.extract(renderer, scene, voxel=voxel)
        assert euler_characteristic(union) == 2 and len(shells(union)) == 1, voxel
        sep = M.extract(renderer, scene, voxel=voxel, separate=True)
        assert [euler_characteristic(sep.part(b)) for b in (0, 1)] == [2, 2], voxel
        # the shells together hold the union, within the rims' crease rounding (as in the test of
        # the shells above): each closes its own half of a groove, and they meet on its contact
        v_sep = signed_volume(sep)
        assert abs(signed_volume(union) - v_sep) <= 2e-3 * v_sep, voxel


@pytest.mark.parametrize("model", MODELS)
def test_separate_shells_hold_what_the_owner_rule_gives_each_blob(renderer, model):
    """Four blobs pressed into one another, with cores where three overlap: each blob's shell
    encloses the part of the union the ray caster's owner and the volume integral give it
    (docs/math.md 5.1, the seam rule included), within the mesh's crease rounding. Comparing raw
    deformed fields instead moved 3-4% of a blob's volume to its neighbour here."""
    rng = np.random.default_rng(1)
    scene = make_scene(model, [(rng.uniform(-0.6, 0.6, 3), rng.uniform(0.6, 0.9)) for _ in range(4)])
    sep = M.extract(renderer, scene, separate=True, voxel=0.04)
    assert_closed_and_wound(sep)
    shells = np.array([signed_volume(sep, sep.triangles[sep.triangle_blob == b]) for b in range(4)])
    owned, rest = renderer.blob_volumes(scene, samples=96)
    assert np.all(np.abs(shells - owned) <= 0.015 * owned), (shells, owned)
