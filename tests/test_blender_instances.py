"""Particles that instance point blobs, gathered in bulk (gather.gather_blobs: foreach_get on the
particle systems, an array scene) against the one-instance-at-a-time gather (gather_objects,
depsgraph.object_instances): the same blobs, whatever the particles' life, display percentage,
size and the instanced object's scale, and with other instancers in the scene."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from helpers_blender import add_camera, new_empty  # noqa: E402

pytestmark = pytest.mark.blender


def emitter(name, count, proto, size=4.0, **settings):
    bpy.ops.mesh.primitive_plane_add(size=size)
    ob = bpy.context.active_object
    ob.name = name
    ps = ob.modifiers.new("Particles", "PARTICLE_SYSTEM").particle_system.settings
    ps.count, ps.render_type, ps.instance_object = count, "OBJECT", proto
    for key, value in settings.items():
        setattr(ps, key, value)
    return ob


def both(for_render=False):
    """(bulk, one at a time): each gather's validated scene."""
    from skeleton_blobs.addon import gather
    from skeleton_blobs.backend.scene import Scene

    dg = bpy.context.evaluated_depsgraph_get()
    model, dfm = gather.scene_settings_snapshot(bpy.context.scene)
    objects, groups, _ = gather.gather_blobs(dg, model, dfm, for_render=for_render)
    bulk = Scene(model=model, deformation=dfm, objects=objects, point_blobs=groups).validate()
    loop = Scene(model=model, deformation=dfm,
                 objects=gather.gather_objects(dg, model, dfm, for_render=for_render)).validate()
    return bulk, loop, groups


def same_blobs(a, b):
    """The same blobs, in any order: points, radii and colours."""
    def rows(s):
        t = np.column_stack([s.points, s.params, s.color, s.material])
        return t[np.lexsort(t.T[::-1])]
    assert a.num_objects == b.num_objects
    assert np.allclose(rows(a), rows(b), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("model", ["SINGLE_LAYER_SCALED", "DUAL_LAYER"])
def test_particles_in_bulk_are_the_instances(addon, model):
    scene = bpy.context.scene
    scene.skeleton_blobs.model = model
    grain = new_empty("Grain", (0, 0, 30), 0.2)
    grain.scale = (0.5, 0.7, 0.5)
    grain.skeleton_blob.color = (0.1, 0.9, 0.3)
    new_empty("Loner", (5, 0, 0), 1.0)
    emitter("Emitter", 400, grain, frame_start=1, frame_end=40, lifetime=25, particle_size=0.8, size_random=0.6,
            display_percentage=70, use_scale_instance=True)
    for frame, settings in ((12, {}), (30, {"show_unborn": True}), (50, {"use_dead": True}),
                            (30, {"use_scale_instance": False})):
        for key, value in settings.items():
            setattr(bpy.data.particles[0], key, value)
        scene.frame_set(frame)
        bulk, loop, groups = both()
        assert len(groups) == 1 and bulk.num_objects > 50, (frame, bulk.num_objects)
        same_blobs(bulk, loop)
        render_bulk, render_loop, _ = both(for_render=True)  # (all particles: no display percentage)
        same_blobs(render_bulk, render_loop)
        assert render_bulk.num_objects >= bulk.num_objects


def test_other_instancers_are_gathered_one_at_a_time(addon):
    grain = new_empty("Grain", (0, 0, 30), 0.2)
    emitter("Emitter", 50, grain, frame_start=1, frame_end=1, lifetime=100)
    coll = bpy.data.collections.new("Pair")
    for x in (0.0, 2.0):
        ob = bpy.data.objects.new(f"m{x}", None)
        coll.objects.link(ob)
        ob.location = (x, 9, 0)
        ob.skeleton_blob.enabled = True
    holder = bpy.data.objects.new("Holder", None)
    bpy.context.scene.collection.objects.link(holder)
    holder.instance_type, holder.instance_collection = "COLLECTION", coll
    holder.location = (0, 0, 5)
    hair = emitter("Hairy", 20, grain, type="HAIR", hair_length=1.0)  # hair: one at a time too
    hair.location = (0, -9, 0)
    bpy.context.scene.frame_set(3)
    bulk, loop, groups = both()
    assert [g.name for g in groups] == ["Grain (Emitter)"]
    same_blobs(bulk, loop)
    assert sum("(Holder)" in n for n in loop.names) == 2


def test_hidden_emitters_and_prototypes_follow_the_render(addon):
    grain = new_empty("Grain", (0, 0, 30), 0.2)
    em = emitter("Emitter", 60, grain, frame_start=1, frame_end=1, lifetime=100)
    bpy.context.scene.frame_set(3)
    em.hide_render = True
    bulk, loop, groups = both(for_render=True)
    same_blobs(bulk, loop)
    assert bulk.num_objects == 1  # the prototype itself
    em.hide_render = False
    grain.hide_render = True
    bulk, loop, _ = both(for_render=True)
    same_blobs(bulk, loop)
    assert bulk.num_objects == 0


def test_a_scene_of_particles_keeps_its_lights_and_renders(addon, tmp_path):
    from skeleton_blobs.addon import gather

    grain = new_empty("Grain", (0, 0, 30), 0.2)
    emitter("Emitter", 200, grain, frame_start=1, frame_end=1, lifetime=100)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    bpy.context.scene.collection.objects.link(sun)
    add_camera(loc=(0, -12, 6), rot=(1.1, 0, 0))
    bpy.context.scene.frame_set(3)
    dg = bpy.context.evaluated_depsgraph_get()
    snap = gather.build_scene(dg, gather.scene_camera(dg), 48, 32, 1).validate()
    assert snap.lit and [li.name for li in snap.lights] == ["Sun"] and snap.num_objects == 201
    scene = bpy.context.scene
    scene.render.engine, scene.render.resolution_x, scene.render.resolution_y = "SKELETON_BLOBS", 48, 32
    scene.skeleton_blobs.device = "CPU"
    scene.render.filepath = str(tmp_path / "particles.png")
    bpy.ops.render.render(write_still=True)
    assert (tmp_path / "particles.png").exists()


def node_instancer(name, proto, subdivisions=30, collection=False, scale_random=True):
    """A grid whose geometry nodes put an instance of `proto` (an object, or with collection its
    collection) on every point, at a random scale."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=subdivisions, y_subdivisions=subdivisions, size=8)
    ob = bpy.context.active_object
    ob.name = name
    ob.rotation_euler = (0.3, 0.0, 0.5)
    tree = bpy.data.node_groups.new(name, "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi, go = tree.nodes.new("NodeGroupInput"), tree.nodes.new("NodeGroupOutput")
    place = tree.nodes.new("GeometryNodeInstanceOnPoints")
    if collection:
        info = tree.nodes.new("GeometryNodeCollectionInfo")
        info.inputs["Collection"].default_value = proto
    else:
        info = tree.nodes.new("GeometryNodeObjectInfo")
        info.inputs["Object"].default_value = proto
        info.inputs["As Instance"].default_value = True
    tree.links.new(gi.outputs[0], place.inputs["Points"])
    tree.links.new(info.outputs[-1] if collection else info.outputs["Geometry"], place.inputs["Instance"])
    if scale_random:
        rnd = tree.nodes.new("FunctionNodeRandomValue")
        rnd.inputs["Min"].default_value = 0.4
        tree.links.new(rnd.outputs["Value"], place.inputs["Scale"])
    tree.links.new(place.outputs[0], go.inputs[0])
    ob.modifiers.new("Instances", "NODES").node_group = tree
    return ob


def pebbles(spacing, offset):
    """A collection (in no scene) of two point blobs, the second stretched, with an instance offset."""
    coll = bpy.data.collections.new("Pebbles")
    for i in range(2):
        pebble = bpy.data.objects.new(f"Pebble{i}", None)
        coll.objects.link(pebble)
        pebble.location, pebble.scale = (spacing * i, 0.5, 0.2), (1.0, 1.0 + i, 1.0)
        pebble.skeleton_blob.enabled = True
    coll.instance_offset = offset
    return coll


def test_geometry_node_instances_in_bulk_are_the_instances(addon):
    if not hasattr(bpy.types.Object, "evaluated_geometry"):
        pytest.skip("this Blender has no Object.evaluated_geometry (4.3+)")
    grain = new_empty("Grain", (0, 0, 30), 0.15)
    grain.scale = (0.5, 0.8, 0.5)
    node_instancer("Field", grain)
    bulk, loop, groups = both()
    assert [g.name for g in groups] == ["Grain (Field)"] and bulk.num_objects == 31 * 31 + 1
    same_blobs(bulk, loop)
    coll = pebbles(spacing=3.0, offset=(0.5, 0.0, 0.2))  # a collection's objects, whole or separate children
    beach = node_instancer("Beach", coll, subdivisions=4, collection=True)
    info = next(n for n in beach.modifiers[0].node_group.nodes if n.bl_idname == "GeometryNodeCollectionInfo")
    for separate in (False, True):
        info.inputs["Separate Children"].default_value = separate
        bulk, loop, groups = both()
        assert sorted(g.name for g in groups) == ["Grain (Field)", "Pebble0 (Beach)", "Pebble1 (Beach)"]
        same_blobs(bulk, loop)
        assert sum("(Beach)" in n for n in loop.names) == 50
    holder = bpy.data.objects.new("Holder", None)  # a collection instance of an empty: one at a time
    bpy.context.scene.collection.objects.link(holder)
    holder.instance_type, holder.instance_collection = "COLLECTION", coll
    bulk, loop, _ = both()
    same_blobs(bulk, loop)


def test_particles_in_bulk_are_motion_blurred_particle_by_particle(addon, tmp_path):
    """Motion blur with bulk particles: each step finds each particle by its index (born and dead
    ones keep the frame's place), and F12 renders the smear."""
    from skeleton_blobs.addon import gather
    from skeleton_blobs.backend.blobs import PointBlobs

    frame = PointBlobs("g", np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.ones(3), ids=np.array([3, 5, 9]))
    then = PointBlobs("g", np.array([[5.0, 0, 0], [0.5, 0, 0]]), np.ones(2), ids=np.array([9, 3]))
    assert np.array_equal(gather.moved_centres(frame, then), [[0.5, 0, 0], [1, 0, 0], [5, 0, 0]])
    assert np.array_equal(gather.moved_centres(frame, None), frame.centres)

    grain = new_empty("Grain", (0, 0, 30), 0.3)
    emitter("Emitter", 40, grain, frame_start=1, frame_end=1, lifetime=100, normal_factor=6.0)
    scene = bpy.context.scene
    add_camera(loc=(0, -25, 8), rot=(1.25, 0, 0))
    scene.frame_set(5)
    scene.render.engine, scene.render.resolution_x, scene.render.resolution_y = "SKELETON_BLOBS", 64, 40
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 1.0
    scene.skeleton_blobs.device, scene.skeleton_blobs.samples = "CPU", 4
    scene.render.filepath = str(tmp_path / "blurred.png")
    bpy.ops.render.render(write_still=True)
    assert (tmp_path / "blurred.png").exists()
    from skeleton_blobs.addon.engine import SkeletonBlobsRenderEngine  # noqa: F401 (registered)
    dg = bpy.context.evaluated_depsgraph_get()
    snap = gather.build_scene(dg, gather.scene_camera(dg), 64, 40, 4)
    scene.frame_set(5, subframe=0.5)
    later = gather.build_scene(bpy.context.evaluated_depsgraph_get(), snap.camera, 64, 40, 4)
    moved = gather.moved_centres(snap.point_blobs[0], later.point_blobs[0])
    assert np.abs(moved - snap.point_blobs[0].centres).max() > 0.05  # the particles fly


def test_particles_instancing_a_whole_collection_in_bulk_are_the_instances(addon):
    """Each particle puts each of the collection's objects where its location, rotation and size
    take it; a collection picked object by object is read one instance at a time."""
    coll = pebbles(spacing=1.5, offset=(0.3, 0.0, 0.1))
    em = emitter("Emitter", 60, None, frame_start=1, frame_end=20, lifetime=50, particle_size=0.7,
                 size_random=0.4, use_rotations=True, rotation_mode="GLOB_X", phase_factor_random=1.0,
                 rotation_factor_random=0.5)
    ps = em.particle_systems[0].settings
    ps.render_type, ps.instance_collection, ps.use_whole_collection = "COLLECTION", coll, True
    bpy.context.scene.frame_set(12)
    bulk, loop, groups = both()
    assert sorted(g.name for g in groups) == ["Pebble0 (Emitter)", "Pebble1 (Emitter)"]
    assert bulk.num_objects > 40
    same_blobs(bulk, loop)
    ps.use_whole_collection = False  # one object per particle: one instance at a time
    bulk, loop, groups = both()
    assert groups == [] and bulk.num_objects == loop.num_objects > 20
    same_blobs(bulk, loop)
