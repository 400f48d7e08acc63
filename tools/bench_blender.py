"""Blender's share of a 1920x1080 frame, measured in bpy (CPU side; no GPU needed):

- gather: evaluated depsgraph -> backend Scene (50 empties + 10 curves), validation, preparation;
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
    from skeleton_blobs.addon import gather, image, overlay
    from skeleton_blobs.backend.prepare import prepare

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
    print(f"blender_share_image_ms: {t_gather + t_prep + t_image:.2f}")
    print(f"blender_share_overlay_ms: {t_gather + t_prep + t_upload:.2f}")


if __name__ == "__main__":
    main()
