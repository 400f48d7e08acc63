"""The one parameter table: the models, each parameter's default and offered range (the add-on's
properties, the JSON format and the docs read them), the paper's defaults for objects given no
size, and the object parameters that give a surface radius (docs/math.md section 8)."""

from __future__ import annotations

from dataclasses import dataclass

# The scene's model names. A model's index here is its id in the kernels (kernels.data's
# DUAL_LAYER, SINGLE_LAYER, SCALED_SINGLE_LAYER) and in prepared frames.
MODELS = ("dual_layer", "single_layer", "single_layer_scaled")
MODEL_ID = {name: i for i, name in enumerate(MODELS)}


@dataclass(frozen=True)
class Parameter:
    """A model parameter's default and the range a user is offered (the add-on's properties read
    these). Validation enforces the mathematical limits of docs/math.md section 8; `minimum` is
    inside them."""

    default: float
    minimum: float
    soft_max: float
    maximum: float | None = None


PARAMETERS = {
    # deformation, the paper's values (docs/math.md section 8)
    "c": Parameter(0.4, 1e-4, 2.3),
    "m": Parameter(1.3, 1e-4, 2.3),
    "h": Parameter(0.5, 0.0, 3.0),
    "iso": Parameter(2.3, 1e-3, 10.0),
    "kappa": Parameter(0.5, 1e-3, 1.0),
    "a": Parameter(0.3, 0.0, 2.0),
    "w_ratio": Parameter(2.0, 0.01, 10.0),  # dual layer: w = w_ratio r0 of the deformed object
    # objects, as an artist sets them: the surface radius, and the dual layer's ratios k r0 and R / r0
    "radius": Parameter(0.5, 1e-4, 10.0),
    "stiffness": Parameter(2.5, 0.01, 3.0, maximum=3.0),
    "influence": Parameter(2.0, 1.01, 5.0),
}

# A JSON object with no size at all takes the paper's own (docs/math.md section 8).
DUAL_DEFAULT_RIGID_RADIUS = 5.0
SINGLE_DEFAULT_WIDTH = 1.0
# The dual layer's field decreases only while k (R - r0) <= 3 (docs/math.md section 2.1).
DUAL_SLOPE_LIMIT = 3.0
DEFAULT_COLOR = (0.8, 0.8, 0.8)

# the resolved object parameters, the columns of ValidScene.params
PARAM_COLUMNS = ("k", "r0", "support", "rho")


def dual_stiffness_limit(influence: float) -> float:
    """The largest k r0 whose field still decreases, for R = influence r0: 3 / (influence - 1)."""
    return DUAL_SLOPE_LIMIT / (influence - 1.0)


def surface_radius_params(model: str, radius: float, iso: float = PARAMETERS["iso"].default,
                          stiffness: float = PARAMETERS["stiffness"].default,
                          influence: float = PARAMETERS["influence"].default) -> dict:
    """Object parameters (JSON names) that give surface radius `radius` (docs/math.md section 8):
    for the dual layer, k r0 = stiffness and R = influence r0; for the single layers k = radius (iso + 1)."""
    if model == "dual_layer":
        return {"rigid_radius": radius, "stiffness": stiffness / radius, "influence_radius": influence * radius}
    return {"width": radius * (iso + 1.0)}
