"""Material programs (backend/shaders.py, kernels/shaders.py, docs/math.md 15): validation, the
noise seeds, and textures that stick to their blob (the picture follows the blob and its camera,
and the pattern stays on the blob through a contact)."""

import numpy as np
import pytest

from skeleton_blobs.backend.camera import look_at
from skeleton_blobs.backend.checks import SceneError
from skeleton_blobs.backend.shaders import Instruction, Program, hash_uint2, random_float3_offset

from conftest import make_scene, persp_camera


def checker_program(scale=3.0, coords=1):
    """Base colour = a red/blue checker of the Object (1) or Generated (0) coordinates."""
    return Program("checker", [
        Instruction("TEXCOORD", 4, mode=coords),
        Instruction("CONST", 5, params=(0.9, 0.1, 0.1, 0.0)),
        Instruction("CONST", 6, params=(0.1, 0.2, 0.9, 0.0)),
        Instruction("CONST", 7, params=(scale, scale, scale, 0.0)),
        Instruction("CHECKER", 8, (4, 5, 6, 7)),
        Instruction("COPY", 0, (8,)),
    ])


def rigid(angle, shift):
    c, s = np.cos(angle), np.sin(angle)
    m = np.eye(4)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[:3, 3] = shift
    return m


def textured_scene(m, camera, others=()):
    scene = make_scene("single_layer_scaled", [(m[:3, 3], 1.0)] + list(others), camera=camera, width=96, height=96,
                       samples=1)
    scene.programs = [checker_program()]
    scene.objects[0].program = 0
    scene.objects[0].matrix_world = m
    return scene


def test_the_noise_seeds_are_cycles():
    """The offsets are lookup3 hashes of the seeds' float bits: in [100, 200], distinct (the noise
    texture's pictures against Cycles' are in test_blender_textures.py)."""
    assert 0 <= hash_uint2(0, 0) < 2 ** 32 and hash_uint2(1, 0) != hash_uint2(0, 1)
    off = random_float3_offset(0.0)
    assert off.dtype == np.float32 and np.all((off >= 100.0) & (off <= 200.0))
    assert len({tuple(random_float3_offset(float(k))) for k in range(5)}) == 5


def test_a_texture_moves_with_its_blob_and_its_camera(renderer):
    cam = look_at((0.3, -6.0, 1.0), (0.0, 0.0, 0.0), (0, 0, 1))
    base = textured_scene(rigid(0.4, (0.0, 0.0, 0.0)), persp_camera(eye=(0.3, -6.0, 1.0)))
    a = renderer.render(base)
    t = rigid(0.9, (2.0, -1.0, 0.5))  # the blob and the camera moved together
    cam_moved = persp_camera()
    cam_moved.matrix_world = t @ cam
    b = renderer.render(textured_scene(t @ rigid(0.4, (0.0, 0.0, 0.0)), cam_moved))
    both = (a.object_id == 1) & (b.object_id == 1)
    assert both.sum() > 1200
    corr = np.corrcoef(a.rgba[..., 0][both], b.rgba[..., 0][both])[0, 1]
    assert corr >= 0.97, corr
    # turning the blob alone turns its pattern
    c = renderer.render(textured_scene(rigid(1.2, (0.0, 0.0, 0.0)), persp_camera(eye=(0.3, -6.0, 1.0))))
    assert np.corrcoef(a.rgba[..., 0][both], c.rgba[..., 0][both])[0, 1] < 0.9


def test_the_pattern_stays_on_the_blob_through_a_contact(renderer):
    cam = persp_camera(eye=(0.0, -7.0, 0.0))
    alone = renderer.render(textured_scene(rigid(0.3, (0.0, 0.0, 0.0)), cam))
    pressed = renderer.render(textured_scene(rigid(0.3, (0.0, 0.0, 0.0)), cam, [([1.7, 0.0, 0.0], 1.0)]))
    left = np.zeros_like(alone.object_id, bool)
    left[:, :46] = True  # the half away from the contact (x < 0 on the screen)
    both = left & (alone.object_id == 1) & (pressed.object_id == 1)
    assert both.sum() > 250
    assert np.corrcoef(alone.rgba[..., 0][both], pressed.rgba[..., 0][both])[0, 1] >= 0.97
    # and the pattern is there: both colours of the checker
    red = alone.rgba[..., 0][both] > 2 * alone.rgba[..., 2][both]
    assert 0.2 < red.mean() < 0.8


def test_generated_coordinates_span_the_blobs_texture_space(renderer):
    scene = textured_scene(rigid(0.0, (0.0, 0.0, 0.0)), persp_camera(eye=(0.0, -7.0, 0.0)))
    scene.programs = [Program("gen", [Instruction("TEXCOORD", 4, mode=0), Instruction("COPY", 0, (4,))])]
    scene.objects[0].texspace = ((-1.0, -1.0, -1.0), (2.0, 2.0, 2.0))
    res = renderer.render(scene)
    hit = res.object_id == 1
    assert hit.sum() > 1000
    # the studio look scales the albedo; its ratio red / blue is the generated x / z there
    assert res.rgba[..., 0][hit].max() > 4 * res.rgba[..., 0][hit].min()


@pytest.mark.parametrize("bad, message", [
    (Program("p", []), "one instruction"),
    (Program("p", [Instruction("SPARKLE", 4)]), "op of"),
    (Program("p", [Instruction("CONST", 70)]), "registers"),
    (Program("p", [Instruction("CONST", 4, params=(np.nan, 0, 0, 0))]), "finite"),
    (Program("p", [Instruction("RAMP", 4, (5,), params=(0, 256, 1, 0))]), "table"),
])
def test_a_broken_program_is_named(bad, message):
    scene = make_scene("single_layer_scaled", [([0.0, 0.0, 0.0], 1.0)])
    scene.programs = [bad]
    with pytest.raises(SceneError, match=message):
        scene.validate()


def test_a_program_index_out_of_range_is_named():
    scene = textured_scene(np.eye(4), persp_camera())
    scene.objects[0].program = 3
    with pytest.raises(SceneError, match="programs"):
        scene.validate()


def test_a_mesh_textured_beside_untextured_blobs(renderer):
    """Programs on a mesh's look only: every blob reads 'no program' (arrays of all the blobs)."""
    from skeleton_blobs.backend.scenemeshes import Look, MeshInstance, SceneMesh

    scene = make_scene("single_layer_scaled", [([-1.0, 0.0, 0.0], 0.5), ([1.0, 0.0, 0.0], 0.5), ([0.0, 0.0, 1.0], 0.4)],
                       camera=persp_camera(eye=(0.0, -8.0, 0.5)), width=64, height=48)
    scene.programs = [checker_program(coords=0)]
    quad = SceneMesh("wall", np.array([[-3, 2, -2], [3, 2, -2], [3, 2, 3], [-3, 2, 3]], float),
                     np.array([[0, 1, 2], [0, 2, 3]]))
    scene.meshes, scene.mesh_instances = [quad], [MeshInstance("Wall", 0, looks=[Look(program=0)])]
    res = renderer.render(scene)
    wall = res.object_id == -1
    assert (res.object_id > 0).sum() > 200 and wall.sum() > 500
    red = res.rgba[..., 0][wall] > 2 * res.rgba[..., 2][wall]
    assert 0.2 < red.mean() < 0.8  # the checker on the wall


def test_a_line_blobs_uv_runs_along_it_and_around_it(renderer):
    """UV on a line blob: u its arc length's fraction from the first point, v the angle around
    it; on a point blob v its latitude (0 at the south pole)."""
    u_program = Program("u", [Instruction("TEXCOORD", 4, mode=3), Instruction("SEPARATE", 5, (4,), 0),
                              Instruction("COPY", 0, (5,))])
    v_program = Program("v", [Instruction("TEXCOORD", 4, mode=3), Instruction("SEPARATE", 5, (4,), 1),
                              Instruction("COPY", 0, (5,))])
    line = ([[-2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]], 0.5)
    cam = persp_camera(eye=(0.0, -9.0, 0.0))
    scene = make_scene("single_layer_scaled", [line], camera=cam, width=96, height=48)
    scene.programs, scene.objects[0].program = [u_program], 0
    res = renderer.render(scene)
    hit = res.object_id == 1
    cols = np.nonzero(hit.any(axis=0))[0]
    left, right = res.rgba[:, cols[2], 0][hit[:, cols[2]]], res.rgba[:, cols[-3], 0][hit[:, cols[-3]]]
    assert left.mean() < 0.25 * right.mean()  # u rises from 0 to 1 along the line (times the studio light)
    ball = make_scene("single_layer_scaled", [([0.0, 0.0, 0.0], 1.0)], camera=cam, width=64, height=64)
    ball.programs, ball.objects[0].program = [v_program], 0
    res = renderer.render(ball)
    hit = res.object_id == 1
    rows = np.nonzero(hit.any(axis=1))[0]
    top, bottom = res.rgba[rows[3], :, 0][hit[rows[3]]], res.rgba[rows[-4], :, 0][hit[rows[-4]]]
    assert bottom.mean() < 0.3 * top.mean()  # v: 1 at the north pole (the picture's top)


def test_a_bump_tilts_the_normal_by_the_heights_surface_gradient(renderer):
    """Bump (Cycles' svm_node_set_bump) of the height h = Object x at distance s: the shading
    normal is normalize(N - s grad_t h), grad_t h the part of x's gradient along the surface;
    the heights at the footprint's neighbours are those of the same program (PROGRAM_BUMP)."""
    s = 0.3
    prog = Program("bump", [
        Instruction("TEXCOORD", 4, mode=1),
        Instruction("TEXCOORD", 5, mode=1, params=(1.0, 0.1, 0.0, 0.0)),
        Instruction("TEXCOORD", 6, mode=1, params=(2.0, 0.1, 0.0, 0.0)),
        Instruction("PACK", 7, (4, 5, 6, 4)),
        Instruction("CONST", 8, params=(1.0, s, 0.1, 0.0)),
        Instruction("BUMP", 9, (7, 8, -1)),
        Instruction("NORMAL", 10, (9,)),
    ])
    scene = make_scene("single_layer_scaled", [([0.0, 0.0, 0.0], 1.0)], camera=persp_camera(eye=(0.0, -6.0, 0.0)),
                       width=48, height=48)
    plain = renderer.render(scene)
    scene.programs, scene.objects[0].program = [prog], 0
    bumped = renderer.render(scene)
    hit = (plain.object_id == 1) & (bumped.object_id == 1)
    assert hit.sum() > 300
    n, b = plain.normal[hit], bumped.normal[hit]
    grad = np.array([1.0, 0.0, 0.0]) - (n @ np.array([1.0, 0.0, 0.0]))[:, None] * n
    want = n - s * grad
    want /= np.linalg.norm(want, axis=1)[:, None]
    err = np.degrees(np.arccos(np.clip((want * b).sum(1), -1.0, 1.0)))
    assert err.max() < 0.1, err.max()
    # inverted, it tilts the other way
    prog.instructions[5] = Instruction("BUMP", 9, (7, 8, -1), mode=1)
    inverted = renderer.render(scene).normal[hit]
    assert np.all((inverted - n) @ np.array([1.0, 0.0, 0.0]) > -1e-4) and np.all((b - n) @ [1.0, 0.0, 0.0] < 1e-4)


def test_texture_coordinates_out_of_range_are_refused():
    from skeleton_blobs.backend.shaders import TEXCOORDS, validate_programs

    for ins in (Instruction("TEXCOORD", 4, mode=len(TEXCOORDS)), Instruction("TEXCOORD", 4, params=(3.0, 0, 0, 0))):
        with pytest.raises(SceneError, match="offset"):
            validate_programs([Program("bad", [ins])])
    assert validate_programs([Program("ok", [Instruction("TEXCOORD", 4, params=(1.0, 0.1, 0, 0))])]).flags[0] == 1


@pytest.mark.parametrize("mode", ["GENERATED", "OBJECT", "UV"])
def test_the_numpy_coordinates_are_the_kernels(renderer, mode):
    """backend/texcoords.py (a mesh's corners) against the kernels' blob_hit: a program emitting
    the coordinates, read back where the camera's rays hit, a point blob and a line blob turned."""
    from skeleton_blobs.backend.camera import Camera, camera_matrices
    from skeleton_blobs.backend.scene import Scene, World
    from skeleton_blobs.backend.shaders import TEXCOORDS
    from skeleton_blobs.backend.texcoords import blob_uv

    scene = make_scene("single_layer_scaled", [([-1.3, 0.0, 0.2], 0.9), ([[0.4, 0.0, -0.8], [1.2, 0.3, 0.2],
                                                                        [1.0, -0.2, 1.1]], 0.45)],
                       width=96, height=96)
    scene = Scene(model=scene.model, objects=scene.objects, camera=Camera(
        type="ORTHO", matrix_world=look_at((0.0, -8.0, 0.0), (0.0, 0.0, 0.0), (0, 0, 1)), ortho_scale=5.0,
        clip_start=0.1, clip_end=20.0), render=scene.render, lighting="SCENE", lights=[], world=World(color=(0, 0, 0)))
    scene.programs = [Program("coords", [Instruction("TEXCOORD", 4, mode=TEXCOORDS.index(mode)),
                                         Instruction("CONST", 0, params=(0.0, 0.0, 0.0, 0.0)),
                                         Instruction("COPY", 2, (4,))])]
    for k, o in enumerate(scene.objects):
        o.program = 0
        o.matrix_world = rigid(0.5 + k, (0.1 * k, 0.2, -0.1))
    res = renderer.render(scene)
    valid = scene.validate()
    mats = camera_matrices(valid.camera, 96, 96)
    ys, xs = np.nonzero(res.object_id > 0)
    ones = np.ones(len(xs))
    ndc = np.column_stack([2.0 * (xs + 0.5) / 96 - 1.0, 1.0 - 2.0 * (ys + 0.5) / 96, -ones, ones])
    local = ndc @ mats.inv_projection.T
    origin = np.column_stack([local[:, :2] / local[:, 3:], 0.0 * ones, ones]) @ mats.inv_view.T
    direction = mats.inv_view[:3, :3] @ [0.0, 0.0, -1.0]
    p = origin[:, :3] + direction * res.depth[ys, xs][:, None]
    got = res.rgba[ys, xs, :3]
    for b in (0, 1):
        rows = res.object_id[ys, xs] == b + 1
        m = valid.to_local[b]
        obj = p[rows] @ m[:3, :3].T + m[:3, 3]
        want = {"OBJECT": obj, "GENERATED": (obj - valid.texspace[b][0]) / valid.texspace[b][1],
                "UV": np.column_stack([blob_uv(valid, b, obj), np.zeros(rows.sum())])}[mode]
        err = np.abs(got[rows] - want)
        if mode == "UV":  # (the periodic coordinate, at its seam)
            err = np.minimum(err, np.abs(1.0 - err))
        assert rows.sum() > 300 and np.median(err) < 1e-4 and np.percentile(err, 99) < 5e-3, (b, err.max())


def test_partly_transparent_blobs_let_through_each_of_their_surfaces(renderer):
    """A program of weight 1/2 letting 1/2 through (OUT_ALPHA): a ray through one blob meets two
    surfaces (film alpha 1 - 1/4), through two blobs pressed together along it four (their
    contact is a surface of each: 1 - 1/16); an opaque blob behind takes what is left."""
    half = Program("half", [Instruction("CONST", 4, params=(0.5, 0.5, 0.0, 0.0)), Instruction("COPY", 3, (4,))])
    cam = look_at((0.0, -10.0, 0.0), (0.0, 0.0, 0.0), (0, 0, 1))
    from skeleton_blobs.backend.camera import Camera

    def render(blobs, programs):
        scene = make_scene("single_layer_scaled", blobs, width=64, height=64)
        scene.camera = Camera(type="ORTHO", matrix_world=cam, ortho_scale=8.0, clip_start=0.1, clip_end=30.0)
        scene.programs = [half]
        for o, prog in zip(scene.objects, programs):
            o.program = prog
        return renderer.render(scene)

    one = render([([-2.0, 0.0, 0.0], 1.0)], [0])
    assert abs(one.rgba[32, 16, 3] - 0.75) < 1e-6 and one.object_id[32, 16] == 1
    pair = render([([2.0, -0.7, 0.0], 1.0), ([2.0, 0.7, 0.0], 1.0)], [0, 0])
    assert abs(pair.rgba[32, 48, 3] - 0.9375) < 1e-6
    behind = render([([0.0, -2.0, 0.0], 1.0), ([0.0, 2.0, 0.0], 1.5)], [0, -1])
    assert behind.rgba[32, 32, 3] == 1.0 and behind.object_id[32, 32] == 1  # (the passes: the first half-opaque)
    alone = render([([0.0, 2.0, 0.0], 1.5)], [-1])
    # the opaque blob's colour comes through a quarter of itself, plus the front blob's own two sides
    assert np.all(behind.rgba[32, 32, :3] > 0.25 * alone.rgba[32, 32, :3] - 1e-6)


def test_a_meshs_corners_carry_their_own_blobs_coordinates(renderer):
    """texcoords.corner_coordinates on the union mesh of two pressed, turned blobs: each corner
    in its triangle's blob's space (the contact's vertices in both), Generated its texture space,
    the UV continuous over every triangle, and only the coordinates asked for."""
    from skeleton_blobs.backend import mesh as backend_mesh
    from skeleton_blobs.backend.texcoords import corner_coordinates

    scene = textured_scene(rigid(0.4, (0.0, 0.0, 0.0)), persp_camera(), [([1.6, 0.2, 0.0], 1.0)])
    scene.objects[1].program, scene.objects[1].matrix_world = 0, rigid(-0.7, (1.6, 0.2, 0.0))
    valid = scene.validate()
    m = backend_mesh.extract(renderer, valid, voxel=0.08)
    c = corner_coordinates(valid, m.vertices, m.normals, m.triangles, m.triangle_blob, m.vertex_blob)
    p = m.vertices[m.triangles].astype(np.float64)
    shared = m.vertex_blob[m.triangles] != m.triangle_blob[:, None]
    assert shared.any()  # the contact's vertices, in triangles of both blobs
    for b in (0, 1):
        rows = m.triangle_blob == b
        t = valid.to_local[b]
        want = p[rows] @ t[:3, :3].T + t[:3, 3]
        assert np.abs(c["object"][rows] - want).max() < 1e-5
        lo, size = valid.texspace[b]
        assert np.abs(c["generated"][rows] - (want - lo) / size).max() < 1e-5
    # the longitude continuous over each triangle away from the poles (at a pole every longitude meets)
    lon, lat = c["uv"][:, :, 0], c["uv"][:, :, 1]
    away = (lat.min(axis=1) > 0.1) & (lat.max(axis=1) < 0.9)
    assert away.sum() > 1000 and (lon.max(axis=1) - lon.min(axis=1))[away].max() < 0.1
    assert lon.max() > 1.0  # (the seam's corners taken one turn up)
    assert np.all(np.abs(np.linalg.norm(c["normal"], axis=2) - 1.0) < 1e-5)
    only = corner_coordinates(valid, m.vertices, m.normals, m.triangles, m.triangle_blob, m.vertex_blob, ("object",))
    assert set(only) == {"object"} and np.array_equal(only["object"], c["object"])
