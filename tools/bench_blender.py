"""Blender's share of a 1920x1080 frame, measured in bpy (CPU side; no GPU needed):

- gather: evaluated depsgraph -> backend Scene (50 empties + 10 curves), validation, preparation;
- gather of 10 000 particle instances of a point blob, and of 10 000 geometry nodes instances:
  in bulk (gather.build_scene), and one instance at a time (gather.gather_objects,
  depsgraph.object_instances) for comparison;
- image: the result handed to the "Skeleton Blobs" Image (flip + pixels.foreach_set + update);
- overlay: the result converted to display space and uploaded as a GPU texture.

    python tools/bench_blender.py [--repeats N]
"""

import argparse
import math
import statistics
import time

import bpy
import numpy as np

import skeleton_blobs


def build(n_points=50, n_lines=10, seed=0):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    skeleton_blobs.register()
    rng = np.random.default_rng(seed)
    scene = bpy.context.scene
    for i in range(n_points):
        ob = bpy.data.objects.new(f"p{i}", None)
        scene.collection.objects.link(ob)
        ob.location = rng.uniform(-6, 6, 3)
        ob.skeleton_blob.enabled = True
        ob.skeleton_blob.radius = float(rng.uniform(0.6, 1.0))
    for i in range(n_lines):
        cu = bpy.data.curves.new(f"l{i}", "CURVE")
        cu.dimensions = "3D"
        cu.resolution_u = 12
        sp = cu.splines.new("BEZIER")
        sp.bezier_points.add(2)
        c = rng.uniform(-5, 5, 3)
        for k, bp in enumerate(sp.bezier_points):
            bp.co = c + rng.normal(size=3) * 1.5 * k
            bp.handle_left_type = bp.handle_right_type = "AUTO"
        ob = bpy.data.objects.new(f"l{i}", cu)
        scene.collection.objects.link(ob)
        ob.skeleton_blob.enabled = True
        ob.skeleton_blob.radius = 0.4
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (0, -30, 0), (math.pi / 2, 0, 0)
    scene.camera = cam
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 1920, 1080, 100
    return scene


def add_particles(count=10000):
    """A grid emitter whose particle system instances a point blob `count` times."""
    import bmesh

    scene = bpy.context.scene
    grain = bpy.data.objects.new("grain", None)
    scene.collection.objects.link(grain)
    grain.location = (0, 0, 40)
    grain.skeleton_blob.enabled = True
    grain.skeleton_blob.radius = 0.1
    me = bpy.data.meshes.new("emitter")
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=6.0)
    bm.to_mesh(me)
    bm.free()
    em = bpy.data.objects.new("emitter", me)
    scene.collection.objects.link(em)
    ps = em.modifiers.new("particles", "PARTICLE_SYSTEM").particle_system.settings
    ps.count, ps.frame_start, ps.frame_end, ps.lifetime, ps.physics_type = count, 1, 1, 1000, "NO"
    ps.render_type, ps.instance_object, ps.display_percentage = "OBJECT", grain, 100
    ps.use_emit_random = True
    scene.frame_set(2)


def add_node_instances(side=100):
    """A grid whose geometry nodes instance the point blob "grain" on each of its side^2 points."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=side - 1, y_subdivisions=side - 1, size=12)
    grid = bpy.context.active_object
    tree = bpy.data.node_groups.new("instances", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi, go = tree.nodes.new("NodeGroupInput"), tree.nodes.new("NodeGroupOutput")
    place, info = tree.nodes.new("GeometryNodeInstanceOnPoints"), tree.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = bpy.data.objects["grain"]
    info.inputs["As Instance"].default_value = True
    tree.links.new(gi.outputs[0], place.inputs["Points"])
    tree.links.new(info.outputs["Geometry"], place.inputs["Instance"])
    tree.links.new(place.outputs[0], go.inputs[0])
    grid.modifiers.new("instances", "NODES").node_group = tree


def median_ms(fn, repeats):
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    from skeleton_blobs.addon import gather
    from skeleton_blobs.addon.live import image, overlay
    from skeleton_blobs.backend.prepare import prepare
    from skeleton_blobs.backend.scene import Scene

    scene = build()
    w, h = 1920, 1080
    dg = bpy.context.evaluated_depsgraph_get()

    def gather_only():
        cam = gather.camera_from_object(scene.camera.evaluated_get(dg))
        return gather.build_scene(dg, cam, w, h, 1).validate()

    snap = gather_only()
    rgba = np.random.default_rng(1).random((h, w, 4), dtype=np.float32)
    t_gather = median_ms(gather_only, args.repeats)
    t_prep = median_ms(lambda: prepare(snap), args.repeats)
    t_image = median_ms(lambda: image.store_image(rgba), args.repeats)
    # the overlay's GPU upload needs a GPU context: one tiny Workbench render makes it
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = 8
    bpy.ops.render.render()
    t_upload = median_ms(lambda: overlay.upload_texture(rgba), max(3, args.repeats // 4))
    print(f"# Blender's share at {w}x{h}, {snap.num_objects} skeletons, bpy {bpy.app.version_string}, "
          f"median of {args.repeats}")
    print(f"gather (depsgraph -> Scene, validate)   {t_gather:8.2f} ms")
    print(f"prepare (collision, bounds, grid)       {t_prep:8.2f} ms")
    print(f"image (foreach_set + update)            {t_image:8.2f} ms")
    print(f"overlay: GPU texture upload (Mesa)      {t_upload:8.2f} ms   (sRGB in the fragment shader)")
    add_particles()
    dg = bpy.context.evaluated_depsgraph_get()
    model, dfm = gather.scene_settings_snapshot(scene)
    cam = gather.camera_from_object(scene.camera.evaluated_get(dg))
    n = gather.build_scene(dg, cam, w, h, 1).validate().num_objects
    t_bulk = median_ms(lambda: gather.build_scene(dg, cam, w, h, 1).validate(), args.repeats)
    t_loop = median_ms(lambda: Scene(model=model, deformation=dfm,
                                            objects=gather.gather_objects(dg, model, dfm)).validate(),
                       max(3, args.repeats // 4))
    print(f"gather, {n} skeletons of which 10 000 particle instances:")
    print(f"  in bulk (foreach_get, array scene)     {t_bulk:8.2f} ms")
    print(f"  one instance at a time                 {t_loop:8.2f} ms   (x{t_loop / t_bulk:.1f})")
    t_nodes = None
    if hasattr(bpy.types.Object, "evaluated_geometry"):  # Blender 4.3+: geometry nodes instances in bulk
        bpy.data.objects.remove(bpy.data.objects["emitter"])
        add_node_instances()
        dg = bpy.context.evaluated_depsgraph_get()
        t_nodes = median_ms(lambda: gather.build_scene(dg, cam, w, h, 1).validate(), args.repeats)
        t_nodes_loop = median_ms(lambda: Scene(model=model, deformation=dfm,
                                                      objects=gather.gather_objects(dg, model, dfm)).validate(),
                                 max(3, args.repeats // 4))
        print("gather, 10 000 geometry nodes instances (Instance on Points) of a point blob:")
        print(f"  in bulk (evaluated geometry)           {t_nodes:8.2f} ms")
        print(f"  one instance at a time                 {t_nodes_loop:8.2f} ms   (x{t_nodes_loop / t_nodes:.1f})")
    print(f"blender_share_image_ms: {t_gather + t_prep + t_image:.2f}")
    print(f"gather_particles_ms: {t_bulk:.2f}")
    if t_nodes is not None:
        print(f"gather_node_instances_ms: {t_nodes:.2f}")
    print(f"blender_share_overlay_ms: {t_gather + t_prep + t_upload:.2f}")


if __name__ == "__main__":
    main()
