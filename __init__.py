"""Skeleton Blobs: contact-deforming skeleton implicit blobs, ray cast with NVIDIA Warp.

This folder is both the Python package `skeleton_blobs` and the Blender extension. Importing
it never imports bpy: Blender calls register()/unregister(), which load the add-on lazily.
"""

__version__ = "0.1.0"


def register():
    from .addon import register as _register

    _register()


def unregister():
    from .addon import unregister as _unregister

    _unregister()
