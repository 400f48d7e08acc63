"""The scene's meshes beside the blobs (docs/math.md 14, backend/scenemeshes.py, meshtrace.py,
kernels/meshes.py): occlusion both ways, shadows both ways, normals as Blender has them, the
passes, Blender's object rules, and BVHs refitted rather than rebuilt."""

import math

import numpy as np
import pytest

from skeleton_blobs.backend.camera import look_at
from skeleton_blobs.backend.checks import SceneError
from skeleton_blobs.backend.output import index_planes
from skeleton_blobs.backend.scene import Light, World
from skeleton_blobs.backend.scenemeshes import Look, MeshInstance, SceneMesh

from conftest import make_scene, ortho_camera, persp_camera


def quad(key, half=3.0, z=0.0):
    """A square in the plane z, facing +z, as two triangles."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], float)
    return SceneMesh(key, v, np.array([[0, 1, 2], [0, 2, 3]]))


def uv_sphere(key, radius=1.0, rings=24, segments=48, smooth=True):
    """A UV sphere about the origin, its corner normals the exact ones (smooth) or none (flat)."""
    verts = [(0.0, 0.0, -radius)]
    for i in range(1, rings):
        t = -math.pi / 2 + math.pi * i / rings
        for k in range(segments):
            a = 2 * math.pi * k / segments
            verts.append((radius * math.cos(t) * math.cos(a), radius * math.cos(t) * math.sin(a), radius * math.sin(t)))
    verts.append((0.0, 0.0, radius))
    v = np.array(verts)
    tris = []
    ring = lambda i, k: 1 + (i - 1) * segments + k % segments  # noqa: E731
    for k in range(segments):
        tris.append((0, ring(1, k + 1), ring(1, k)))
        tris.append((len(v) - 1, ring(rings - 1, k), ring(rings - 1, k + 1)))
    for i in range(1, rings - 1):
        for k in range(segments):
            a, b, c, d = ring(i, k), ring(i, k + 1), ring(i + 1, k + 1), ring(i + 1, k)
            tris += [(a, b, c), (a, c, d)]
    t = np.array(tris)
    normals = v[t] / radius if smooth else None
    return SceneMesh(key, v, t, normals=normals)


def with_meshes(scene, meshes, instances):
    scene.meshes, scene.mesh_instances = meshes, instances
    return scene.validate()


def moved(x=0.0, y=0.0, z=0.0, scale=1.0):
    m = np.eye(4)
    m[:3, :3] *= scale
    m[:3, 3] = (x, y, z)
    return m


def test_a_wall_hides_the_blob_behind_it_and_a_blob_in_front_hides_the_wall(renderer):
    """Seen from -y: a wall at y = 0 (the quad turned to face the camera), one blob in front of
    it, one behind it (poking out past its edge); depths are each surface's own."""
    wall = quad("wall", half=1.5)
    turn = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], float)  # z -> -y
    scene = make_scene("single_layer_scaled", [([-0.8, -1.0, 0.0], 0.5), ([1.6, 1.0, 0.0], 0.5)],
                       camera=ortho_camera(scale=5.0), width=100, height=100)
    scene = with_meshes(scene, [wall], [MeshInstance("Wall", 0, matrix_world=turn)])
    res = renderer.render(scene)
    ids, depth = res.object_id, res.depth
    wall_px, front, behind = ids == -1, ids == 1, ids == 2
    assert wall_px.sum() > 2000 and front.sum() > 200
    # the blob behind shows only beyond the wall's edge (x > 1.5: columns past 80 of 100)
    cols = np.nonzero(behind)[1]
    assert behind.sum() > 20 and cols.min() >= 79
    assert np.allclose(depth[wall_px], 10.0, atol=1e-4)  # the wall at y = 0, the camera at y = -10
    assert depth[front].max() < 9.5 + 1e-3  # the front blob's near side
    assert res.rgba[..., 3][wall_px | front | behind].min() == 1.0
    # without the wall the second blob shows whole, where the wall was
    alone = renderer.render(make_scene("single_layer_scaled", [([-0.8, -1.0, 0.0], 0.5), ([1.6, 1.0, 0.0], 0.5)],
                                       camera=ortho_camera(scale=5.0), width=100, height=100))
    assert (alone.object_id == 2).sum() > behind.sum() + 80


def test_a_blob_just_in_front_of_a_mesh_is_found_between_the_lattice_points(renderer):
    """A blob resting on a floor: every ray that meets the blob before the floor shows the blob
    (the marcher goes a step past the triangle), as the blob-only picture's hits there are."""
    scene = make_scene("single_layer_scaled", [([0.0, 0.0, 0.5], 0.5)],
                       camera=persp_camera(eye=(0, -6, 1.5), target=(0, 0, 0.4)), width=120, height=90)
    blob_only = renderer.render(scene)
    res = renderer.render(with_meshes(scene, [quad("floor")], [MeshInstance("Floor", 0)]))
    seen = blob_only.object_id == 1
    nearer = seen & (blob_only.depth < np.where(res.object_id == -1, res.depth, np.inf) + 1e-6)
    in_front = seen & (res.object_id != 1)
    # every blob pixel in front of the floor (the floor is at z = 0, the blob's lowest point)
    assert (res.object_id[seen] == 1).mean() > 0.99, in_front.sum()
    assert nearer.sum() >= seen.sum() * 0.99


def test_smooth_normals_are_interpolated_and_flat_ones_are_the_triangles(renderer):
    scene = make_scene("single_layer_scaled", [([5.0, 5.0, 5.0], 0.1)], camera=ortho_camera(scale=3.0),
                       width=80, height=80)
    for smooth in (True, False):
        res = renderer.render(with_meshes(scene, [uv_sphere("ball", smooth=smooth)], [MeshInstance("Ball", 0)]))
        hit = res.object_id == -1
        assert hit.sum() > 2000  # (a disc of 26.7 pixels' radius)
        # the hit point from the depth (ortho camera along +y from y = -10)
        ys, xs = np.nonzero(hit)
        px = (xs + 0.5) / 80 * 3.0 - 1.5
        pz = 1.5 - (ys + 0.5) / 80 * 3.0
        py = res.depth[hit] - 10.0
        exact = np.column_stack([px, py, pz])
        exact /= np.linalg.norm(exact, axis=1, keepdims=True)
        cos = np.einsum("ij,ij->i", res.normal[hit], exact)
        if smooth:  # the sphere's own normal, to the tessellation's accuracy
            assert np.median(cos) > 0.99999 and cos.min() > 0.999
        else:  # a facet's normal: off by up to half a facet's angle (360 / 48 / 2 = 3.75 degrees)
            assert np.median(cos) < 0.9999 and cos.min() > math.cos(math.radians(6))
            # neighbouring pixels on one facet share one normal exactly
            assert len(np.unique(res.normal[hit].round(6), axis=0)) < 1200


def test_a_back_face_shades_with_its_normal_turned_to_the_camera(renderer):
    scene = make_scene("single_layer_scaled", [([5.0, 5.0, 5.0], 0.1)],
                       camera=ortho_camera(eye=(0, 0, -10), up=(0, 1, 0)), width=32, height=32)
    res = renderer.render(with_meshes(scene, [quad("floor")], [MeshInstance("Floor", 0)]))  # seen from below
    assert (res.object_id == -1).all()
    assert np.allclose(res.normal[res.object_id == -1], (0.0, 0.0, -1.0))


def test_instances_share_one_bvh_and_vertices_that_move_refit_it():
    from skeleton_blobs.backend.renderer import Renderer

    r = Renderer("cpu")
    scene = make_scene("single_layer_scaled", [([0.0, 0.0, 0.0], 0.4)], camera=ortho_camera(scale=8.0),
                       width=64, height=64)
    ball = uv_sphere("ball", radius=0.5)
    a = r.render(with_meshes(scene, [ball], [MeshInstance("A", 0, moved(x=-2.0)), MeshInstance("B", 0, moved(x=2.0)),
                                             MeshInstance("C", 0, moved(z=2.0, scale=2.0))]))
    assert r.scene_meshes.builds == 1 and r.scene_meshes.refits == 0
    assert set(np.unique(a.object_id).tolist()) == {-3, -2, -1, 0, 1}
    # the same triangles with moved vertices (an armature, a shape key): refitted
    squashed = SceneMesh("ball", ball.vertices * (1.0, 1.0, 0.5), ball.triangles, normals=ball.normals)
    b = r.render(with_meshes(scene, [squashed], [MeshInstance("A", 0, moved(x=-2.0))]))
    assert r.scene_meshes.builds == 1 and r.scene_meshes.refits == 1
    assert (b.object_id == -1).sum() < 0.7 * (a.object_id == -1).sum()
    # other triangles under the key: built afresh; an unchanged mesh: neither
    r.render(with_meshes(scene, [uv_sphere("ball", radius=0.5, rings=12)], [MeshInstance("A", 0)]))
    r.render(with_meshes(scene, [uv_sphere("ball", radius=0.5, rings=12)], [MeshInstance("A", 0)]))
    assert r.scene_meshes.builds == 2 and r.scene_meshes.refits == 1


def lit(scene, sun_from=(0.0, 0.0, 1.0)):
    scene.lighting = "SCENE"
    scene.lights = [Light(name="sun", type="SUN", matrix_world=look_at(np.array(sun_from) * 10, (0, 0, 0), (0, 1, 0)),
                          energy=3.0, angle=0.02)]
    scene.world = World(color=(0.0, 0.0, 0.0))
    return scene


def test_a_blob_shadows_the_floor_and_a_mesh_shadows_the_blob(renderer):
    cam = persp_camera(eye=(0, -7, 3), target=(0, 0, 0))
    scene = lit(make_scene("single_layer_scaled", [([0.0, 0.0, 0.6], 0.5)], camera=cam, width=96, height=72,
                           samples=4))
    floor = [MeshInstance("Floor", 0, moved(z=0.0))]
    with_blob = renderer.render(with_meshes(scene, [quad("floor")], floor))
    scene.objects[0].visible_shadow = False
    without = renderer.render(with_meshes(scene, [quad("floor")], floor))
    scene.objects[0].visible_shadow = True
    on_floor = (with_blob.object_id == -1) & (without.object_id == -1)
    dark = on_floor & (with_blob.rgba[..., 0] < 0.2 * without.rgba[..., 0])
    assert dark.sum() > 40  # the shadow under the blob (a disc of radius 0.5 on the floor, partly behind it)
    assert (on_floor & (with_blob.rgba[..., 0] > 1.01 * without.rgba[..., 0])).sum() == 0
    # a plate above the blob shadows it; one that casts no shadow does not
    plate = [quad("plate", half=1.0)]
    above = [MeshInstance("Plate", 0, moved(z=3.0))]
    shaded = renderer.render(with_meshes(scene, plate, above))
    above[0].visible_shadow = False
    unshaded = renderer.render(with_meshes(scene, plate, above))
    blob = (shaded.object_id == 1) & (unshaded.object_id == 1)
    assert blob.sum() > 150
    top = blob & (unshaded.rgba[..., 0] > 0.1)
    assert shaded.rgba[..., 0][top].mean() < 0.1 * unshaded.rgba[..., 0][top].mean()


def test_holdouts_and_ray_visibility_follow_blenders_rules(renderer):
    scene = make_scene("single_layer_scaled", [([0.0, -1.0, 0.0], 0.5)], camera=ortho_camera(scale=5.0),
                       width=64, height=64)
    turn = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], float)
    inst = MeshInstance("Wall", 0, matrix_world=turn, pass_index=5)
    valid = with_meshes(scene, [quad("wall", half=1.0)], [inst])
    plain = renderer.render(valid)
    wall = plain.object_id == -1
    assert wall.sum() > 400 and (plain.rgba[..., 3][wall] == 1.0).all()
    index, blob_id = index_planes(plain.object_id, valid.pass_index, valid.meshes.pass_index)
    assert (index[wall] == 5).all() and (blob_id[wall] == 0).all() and (blob_id[plain.object_id == 1] == 1).all()
    inst.holdout = True  # cuts the alpha where it is seen, hides what is behind it
    held = renderer.render(with_meshes(scene, [quad("wall", half=1.0)], [inst]))
    assert (held.rgba[..., 3][wall] == 0.0).all() and (held.object_id[wall] == -1).all()
    inst.holdout, inst.visible_camera = False, False  # not seen at all
    unseen = renderer.render(with_meshes(scene, [quad("wall", half=1.0)], [inst]))
    assert not (unseen.object_id == -1).any() and (unseen.rgba[..., 3][wall] == 0.0).all()


def test_the_lens_and_samples_see_the_meshes_as_the_blobs(renderer):
    from skeleton_blobs.backend.camera import DepthOfField

    cam = persp_camera(eye=(0, -6, 2), target=(0, 0, 0))
    cam.dof = DepthOfField(focus_distance=6.3, aperture_fstop=0.5)
    scene = make_scene("single_layer_scaled", [([0.0, 0.0, 0.5], 0.5)], camera=cam, width=64, height=48, samples=16)
    res = renderer.render(with_meshes(scene, [quad("floor", half=2.0)], [MeshInstance("Floor", 0)]))
    alpha = res.rgba[..., 3]
    # the floor's edges are blurred by the lens: fractional alpha there, full coverage inside
    assert ((alpha > 0.05) & (alpha < 0.95)).sum() > 40 and (alpha == 1.0).sum() > 500
    assert (res.object_id == -1).sum() > 500  # the data passes through the lens: the pinhole's


@pytest.mark.parametrize("bad, message", [
    (dict(triangles=np.array([[0, 1, 7]])), "outside 0..3"),
    (dict(vertices=np.array([[0, 0, np.nan], [1, 0, 0], [1, 1, 0], [0, 1, 0]])), "not finite"),
    (dict(normals=np.zeros((5, 3, 3))), "corner normals"),
    (dict(slots=np.array([0.5, 1.0])), "material slot"),
])
def test_a_broken_mesh_is_named(bad, message):
    fields = dict(key="m", vertices=quad("m").vertices, triangles=quad("m").triangles)
    fields.update(bad)
    scene = make_scene("single_layer_scaled", [([0.0, 0.0, 0.0], 0.5)])
    scene.meshes, scene.mesh_instances = [SceneMesh(**fields)], [MeshInstance("M", 0)]
    with pytest.raises(SceneError, match=message):
        scene.validate()


def test_a_zero_scale_instance_and_a_bad_look_are_named():
    scene = make_scene("single_layer_scaled", [([0.0, 0.0, 0.0], 0.5)])
    scene.meshes, scene.mesh_instances = [quad("m")], [MeshInstance("M", 0, matrix_world=np.diag([1.0, 0.0, 1.0, 1.0]))]
    with pytest.raises(SceneError, match="zero scale"):
        scene.validate()
    scene.mesh_instances = [MeshInstance("M", 0, looks=[Look(roughness=2.0)])]
    with pytest.raises(SceneError, match="roughness"):
        scene.validate()
    scene.mesh_instances = [MeshInstance("M", 3)]
    with pytest.raises(SceneError, match="mesh"):
        scene.validate()


def test_material_slots_colour_each_triangle_and_a_mesh_without_triangles_is_skipped(renderer):
    scene = make_scene("single_layer_scaled", [([5.0, 5.0, 5.0], 0.1)],
                       camera=ortho_camera(eye=(0, 0, 10), up=(0, 1, 0), scale=6.0), width=40, height=40)
    two = quad("two")
    two.slots = np.array([0, 1])
    empty = SceneMesh("empty", np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    looks = [Look(color=(1.0, 0.0, 0.0)), Look(color=(0.0, 0.0, 1.0))]
    res = renderer.render(with_meshes(scene, [empty, two], [MeshInstance("E", 0), MeshInstance("T", 1, looks=looks)]))
    hit = res.object_id == -2  # the second instance (the first's mesh has no triangles: left out)
    red = hit & (res.rgba[..., 0] > res.rgba[..., 2] + 0.3)  # (the studio look adds a white highlight)
    blue = hit & (res.rgba[..., 2] > res.rgba[..., 0] + 0.3)
    assert hit.all() and red.sum() > 600 and blue.sum() > 600 and red.sum() + blue.sum() == hit.sum()


def test_a_moving_mesh_is_blurred_by_the_shutter(renderer):
    """Motion steps carry the meshes of their time: a wall sliding sideways leaves a band of
    fractional alpha as wide as its travel, where the still wall's edge is sharp."""
    from skeleton_blobs.backend.scene import MotionStep

    turn = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], float)
    scene = make_scene("single_layer_scaled", [([5.0, 5.0, 5.0], 0.1)], camera=ortho_camera(scale=4.0),
                       width=80, height=20, samples=8)
    wall = quad("wall", half=1.0)

    def at(x):
        m = turn.copy()
        m[0, 3] = x
        return [wall], [MeshInstance("Wall", 0, matrix_world=m)]

    still = renderer.render(with_meshes(scene, *at(0.0)))
    scene.motion = [MotionStep(t, scene.objects[0].points.copy(), meshes=at(0.4 * t)) for t in
                    np.linspace(-0.5, 0.5, 8)]
    moving = renderer.render(with_meshes(scene, *at(0.0)))
    row = 10
    partial = lambda res: ((res.rgba[row, :, 3] > 0.02) & (res.rgba[row, :, 3] < 0.98)).sum()  # noqa: E731
    assert partial(still) <= 2 and partial(moving) >= 6  # 0.4 units of travel: 8 pixels at 20 per unit
