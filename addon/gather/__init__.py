"""Evaluated depsgraph -> backend Scene (plain arrays): the one place that reads bpy data for a
render, by job (the add-on's README lists the files).

Enabled empties become point skeletons at their world position (radius times the largest axis
scale); enabled curves become one polyline per spline: the evaluated centre line (hooks, shape
keys, animation) in world space, sampled at the curve's resolution. Instances (collection
instances, particles, geometry nodes) count; hidden objects don't. Each blob's colour and
material come from its Blender material; with the scene's lighting (Lighting: Auto with lights,
or Scene) the lights and the world come along (docs/math.md 12). The engine's pictures also take
the scene's meshes: every other visible object with geometry (docs/math.md 14).
"""

from .camera import camera_from_object, render_size, scene_camera
from .common import deformation_from
from .curves import curve_radii, elliptic_cross_section, spline_polylines
from .looks import (
    blob_material,
    film_color,
    gather_lights,
    light_emission,
    light_from_object,
    material_look,
    material_unread,
    world_color,
    world_from,
    world_is_textured,
)
from .meshes import MESH_TYPES, VIEWPORT_MESHES, MeshCache, gather_meshes, is_scene_mesh
from .motion import motion_steps, moved_centres
from .objects import current_depsgraph, gather_blobs, gather_objects
from .scene import build_scene, scene_settings_snapshot

__all__ = ["MESH_TYPES", "VIEWPORT_MESHES", "MeshCache", "gather_meshes", "is_scene_mesh",
           "blob_material", "build_scene", "camera_from_object", "current_depsgraph", "curve_radii",
           "deformation_from", "elliptic_cross_section", "film_color", "gather_blobs", "gather_lights",
           "gather_objects", "light_emission", "light_from_object", "material_look", "material_unread", "motion_steps",
           "moved_centres", "render_size", "scene_camera", "scene_settings_snapshot", "spline_polylines",
           "world_color", "world_from", "world_is_textured"]
