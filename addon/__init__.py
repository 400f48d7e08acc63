"""Everything that imports bpy: properties, gathering, operators, UI, render engine, overlay."""

from . import engine, live, operators, properties, runtime, ui

_MODULES = (properties, engine, operators, ui, live)


def register():
    for m in _MODULES:
        m.register()


def unregister():
    for m in reversed(_MODULES):
        m.unregister()
    runtime.clear()
