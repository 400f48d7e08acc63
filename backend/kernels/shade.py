"""Normals, shading, camera rays and the pixels' sample pattern."""

import warp as wp

from .data import MODULE_OPTIONS, ZERO_GRADIENT, CameraData, SceneData
from .fields import deformed_field_gradient

wp.set_module_options(MODULE_OPTIONS)


@wp.func
def surface_normal(sd: SceneData, i: int, p: wp.vec3):
    """Outward unit normal: minus the normalised gradient of the owner's g_i (docs/math.md section 6)."""
    g = deformed_field_gradient(sd, i, p)
    n = wp.length(g)
    if n < ZERO_GRADIENT:
        return wp.vec3(0.0, 0.0, 0.0)
    return -g / n


@wp.func
def shade(n: wp.vec3, v: wp.vec3, albedo: wp.vec3, inv_view: wp.mat44):
    """Key and fill light fixed to the camera, an ambient term and a soft highlight (linear)."""
    key = wp.normalize(wp.transform_vector(inv_view, wp.vec3(-0.45, 0.55, 0.7)))
    fill = wp.normalize(wp.transform_vector(inv_view, wp.vec3(0.65, -0.25, 0.45)))
    nk = wp.max(wp.dot(n, key), 0.0)
    nf = wp.max(wp.dot(n, fill), 0.0)
    half = wp.normalize(key + v)
    spec = 0.22 * wp.pow(wp.max(wp.dot(n, half), 0.0), 48.0)
    light = 0.16 + 0.82 * nk + 0.28 * nf
    return albedo * light + wp.vec3(spec, spec, spec)


# --- camera ---------------------------------------------------------------------------------

@wp.func
def camera_ray(cam: CameraData, x: float, y: float):
    """World ray through image point (x, y) (pixels of the whole image, rows from the top): o, d,
    t0, t1, cos."""
    ndc_x = 2.0 * x / float(cam.image_width) - 1.0
    ndc_y = 1.0 - 2.0 * y / float(cam.image_height)
    q = cam.inv_proj * wp.vec4(ndc_x, ndc_y, -1.0, 1.0)
    qv = wp.vec3(q[0], q[1], q[2]) / q[3]
    ov = wp.vec3(0.0, 0.0, 0.0)
    dv = wp.vec3(0.0, 0.0, -1.0)
    if cam.is_ortho != 0:
        ov = wp.vec3(qv[0], qv[1], 0.0)
    else:
        dv = wp.normalize(qv)
    cosv = -dv[2]
    o = wp.transform_point(cam.inv_view, ov)
    d = wp.normalize(wp.transform_vector(cam.inv_view, dv))
    return o, d, cam.clip_start / cosv, cam.clip_end / cosv, cosv



@wp.func
def pixel_jitter(seed: int, idx: int):
    """The pixel's random rotation of its sample pattern (Cranley-Patterson)."""
    state = wp.rand_init(seed, idx)
    rx = wp.randf(state)
    ry = wp.randf(state)
    return rx, ry


@wp.func
def sample_ray(cam: CameraData, px: int, py: int, s: int, rx: float, ry: float):
    """Sample s of pixel (px, py): the centre for s = 0, then R2 low-discrepancy points, rotated."""
    jx = float(0.5)
    jy = float(0.5)
    if s > 0:
        jx = wp.mod(rx + float(s) * 0.7548776662, 1.0)
        jy = wp.mod(ry + float(s) * 0.5698402910, 1.0)
    return camera_ray(cam, float(px) + jx, float(py) + jy)
