"""The backend Scene of an evaluated depsgraph for one camera: the scene's model and settings,
its blobs (objects.py), its lights and world (looks.py), its meshes (meshes.py), handed over as
plain arrays."""
from ...backend.camera import Camera
from ...backend.scene import RenderSettings, Scene
from ..properties import model_name
from .common import deformation_from
from .looks import film_color, gather_lights, world_from
from .meshes import gather_meshes
from .nodes import Programs
from .objects import gather_blobs


def scene_settings_snapshot(scene):
    s = scene.skeleton_blobs
    model = model_name(s.model)
    return model, deformation_from(s, model)


def build_scene(depsgraph, camera: Camera, width: int, height: int, samples: int, report=None,
                for_render: bool = False, include=None, with_meshes: bool = False, mesh_cache=None) -> Scene:
    """The backend snapshot of the evaluated scene for one camera (not yet validated);
    for_render and include as gather_objects. with_meshes: the scene's meshes too, unless the
    scene's Scene Meshes option is off (the engine's pictures; the overlay sits on Blender's own
    drawing of them); mesh_cache: a gather.MeshCache the meshes are kept in (the viewport's)."""
    scene = depsgraph.scene
    s = scene.skeleton_blobs
    model, dfm = scene_settings_snapshot(scene)
    programs = Programs()
    objects, point_blobs, real = gather_blobs(depsgraph, model, dfm, report, for_render=for_render, include=include,
                                              programs=programs)
    snap = Scene(model=model, deformation=dfm, camera=camera, render=RenderSettings(width, height, samples),
                 objects=objects, point_blobs=point_blobs)
    if s.lighting != "STUDIO":  # AUTO: the scene's lights when it has any
        lights = gather_lights(depsgraph, report, for_render=for_render, include=include, instances=real)
        if lights or s.lighting == "SCENE":
            snap.lighting, snap.lights, snap.world = "SCENE", lights, world_from(scene)
    if with_meshes and s.use_scene_meshes:
        snap.meshes, snap.mesh_instances = gather_meshes(depsgraph, report, for_render=for_render, include=include,
                                                         cache=mesh_cache, programs=programs)
    snap.programs = programs.programs
    snap.render.step_scale = s.step_scale  # of the default step (ValidScene.marching_step)
    snap.render.marching = s.marching
    snap.render.film_transparent = bool(scene.render.film_transparent)
    snap.render.film_color = film_color(scene)
    return snap
