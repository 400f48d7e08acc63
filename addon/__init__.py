"""Everything that imports bpy: properties, gathering, operators, UI, render engine, overlay."""

import atexit

import bpy

from . import dynamics, engine, handlers, mesh, operators, properties, runtime, ui

_MODULES = (properties, engine, operators, mesh, dynamics, ui, handlers)
_state = {"registered": False}


def _is_python_module_build() -> bool:
    """bpy from PyPI (no Blender executable), not the Blender application."""
    return bool(getattr(bpy.app, "module", False)) or not bpy.app.binary_path


def _unregister_at_exit():
    # bpy 4.2 as a Python module segfaults at interpreter exit while a Python RenderEngine is
    # still registered, after every frame was written; unregistering first exits cleanly.
    if _state["registered"]:
        try:
            unregister()
        except Exception:
            pass


def register():
    for m in _MODULES:
        m.register()
    _state["registered"] = True
    runtime.warm_up()
    if _is_python_module_build():
        atexit.register(_unregister_at_exit)


def unregister():
    atexit.unregister(_unregister_at_exit)
    if not _state["registered"]:  # already done (at exit, then again by Blender's add-on shutdown)
        return
    _state["registered"] = False
    for m in reversed(_MODULES):
        m.unregister()
    runtime.clear()
