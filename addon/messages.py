"""Backend messages in the words of the add-on's interface: the backend names a field by its
scene path ("deformation.iso", "objects[2] (Blob).params.width"), a report by the label the user
sees in the panel ("Iso Value", "Blob: Radius")."""

import re

# backend paths -> the properties' labels (addon/properties.py)
_FIELDS = {
    "deformation.c": "Start (c)", "deformation.m": "Peak (m)", "deformation.h": "Height (h)",
    "deformation.iso": "Iso Value", "deformation.kappa": "Full Compression", "deformation.a": "Bulge Amplitude (a)",
    "deformation.w_ratio": "Bulge Width", "render.step": "Step Scale", "render.step_scale": "Step Scale",
    "render.samples": "Samples",
    "render.width": "Resolution X", "render.height": "Resolution Y",
}
_PARAMS = {"width": "Radius", "radius": "Radius", "rigid_radius": "Radius", "stiffness": "Stiffness",
           "influence_radius": "Influence"}
_OBJECT = re.compile(r"objects\[\d+\] \((?P<name>[^)]*)\)(?:\.params\.(?P<param>\w+))?")


def ui_names(message: str) -> str:
    """`message` with backend paths replaced by interface labels."""
    def obj(m):
        param = m.group("param")
        return m.group("name") + (f": {_PARAMS.get(param, param)}" if param else "")

    message = _OBJECT.sub(obj, message)
    for path in sorted(_FIELDS, key=len, reverse=True):
        message = re.sub(re.escape(path) + r"\b", _FIELDS[path], message)
    return message
