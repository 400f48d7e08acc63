"""Skeleton Blobs backend: scene model, fields, collision, deformation, Warp ray casting,
shading and image output. No bpy: it runs wherever Python, numpy and Warp run."""

from .blobs import BlobObject, PointBlobs
from .camera import Camera, DepthOfField, Panorama
from .checks import SceneError
from .parameters import MODELS, surface_radius_params
from .scene import Deformation, Light, RenderSettings, Scene, World

__all__ = ["BlobObject", "Camera", "Deformation", "DepthOfField", "Light", "MODELS", "Panorama", "PointBlobs",
           "RenderSettings", "Scene", "SceneError", "World",
           "surface_radius_params", "Renderer", "RenderResult", "load_scene", "save_scene"]


def __getattr__(name):  # keep `import skeleton_blobs.backend` light: Warp loads on first use
    if name in ("Renderer", "RenderResult"):
        from . import renderer
        return getattr(renderer, name)
    if name in ("load_scene", "save_scene", "scene_from_dict", "scene_to_dict"):
        from . import sceneio
        return getattr(sceneio, name)
    raise AttributeError(name)
