"""Backend messages in the words of the add-on's interface: the backend names a field by its
scene path ("deformation.iso", "objects[2] (Blob).params.width"), a report by the label the user
sees in the panel ("Iso Value", "Blob: Radius")."""

import re

# backend paths -> the properties' labels (addon/properties.py)
_FIELDS = {
    "deformation.c": "Start (c)", "deformation.m": "Peak (m)", "deformation.h": "Height (h)",
    "deformation.iso": "Iso Value", "deformation.kappa": "Full Compression", "deformation.a": "Bulge Amplitude (a)",
    "deformation.w_ratio": "Bulge Width", "render.step": "Step Scale", "render.step_scale": "Step Scale",
    "render.marching": "Marching",
    "render.samples": "Samples",
    "render.width": "Resolution X", "render.height": "Resolution Y",
}
_PARAMS = {"width": "Radius", "radius": "Radius", "rigid_radius": "Radius", "stiffness": "Stiffness",
           "influence_radius": "Influence"}
_OBJECT = re.compile(r"objects\[\d+\] \((?P<name>[^)]*)\)(?:\.params\.(?P<param>\w+))?")


# the deformation's fields as messages name them in their text ("greater than m (1.3)")
_BARE = {"c": "Start", "m": "Peak", "h": "Height", "iso": "Iso Value"}
_BARE_FIELD = re.compile(r"\b(than|and|below|above) (c|m|h|iso) \(")
# a float at full precision (a float32 value read back as float64: 0.8999999761581421)
_LONG_FLOAT = re.compile(r"(?<![\w.])-?\d+\.\d{5,}(?:e[-+]?\d+)?")


def ui_names(message: str) -> str:
    """`message` with backend paths replaced by interface labels, and numbers rounded as the
    interface shows them (4 significant digits)."""
    def obj(m):
        param = m.group("param")
        return m.group("name") + (f": {_PARAMS.get(param, param)}" if param else "")

    message = _OBJECT.sub(obj, message)
    for path in sorted(_FIELDS, key=len, reverse=True):
        message = re.sub(re.escape(path) + r"\b", _FIELDS[path], message)
    message = _BARE_FIELD.sub(lambda m: f"{m.group(1)} {_BARE[m.group(2)]} (", message)
    return _LONG_FLOAT.sub(lambda m: f"{float(m.group(0)):.4g}", message)
