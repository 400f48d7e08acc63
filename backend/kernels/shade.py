"""Normals, shading, camera rays and the pixels' sample pattern."""

import warp as wp

from .data import (
    MODULE_OPTIONS,
    PANO_CENTRAL_CYLINDRICAL,
    PANO_CUBEMAP_FACE,
    PANO_EQUIRECTANGULAR,
    PANO_FISHEYE_EQUIDISTANT,
    PANO_FISHEYE_POLYNOMIAL,
    PANO_MIRRORBALL,
    ZERO_GRADIENT,
    CameraData,
    SceneData,
)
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
# (docs/math.md section 9: Blender's perspective and orthographic cameras, Cycles' panoramic
# projections and thin lens)

LENS_SEQUENCE_U = wp.constant(0.6287067210378086)  # the lens's low-discrepancy sequence: the third
LENS_SEQUENCE_V = wp.constant(0.5385972572236101)  # and fourth axes of the 4-D Kronecker sequence
HALF_PI = wp.constant(1.5707963267948966)
QUARTER_PI = wp.constant(0.7853981633974483)


@wp.func
def fisheye_direction(theta: float, u: float, v: float, r: float):
    """A fisheye's direction at angle theta from the axis, towards the image point (u, v) at radius r."""
    c = float(0.0)
    if r != 0.0:
        c = u / r
    phi = wp.acos(wp.clamp(c, -1.0, 1.0))
    if v < 0.0:
        phi = -phi
    return wp.vec3(wp.cos(theta), -wp.cos(phi) * wp.sin(theta), wp.sin(phi) * wp.sin(theta))


@wp.func
def panorama_direction(cam: CameraData, u: float, v: float):
    """The direction through the panorama's point (u, v) of [0, 1]^2, in Cycles' panoramic camera
    space (+X forward, +Z up), as Cycles' panorama_to_direction; zero where no ray leaves (outside
    a fisheye's or the mirror ball's circle)."""
    t = cam.pano
    if t == PANO_EQUIRECTANGULAR:
        phi = cam.pano_range[0] * u + cam.pano_range[1]
        theta = cam.pano_range[2] * v + cam.pano_range[3]
        return wp.vec3(wp.sin(theta) * wp.cos(phi), wp.sin(theta) * wp.sin(phi), wp.cos(theta))
    if t == PANO_CUBEMAP_FACE:
        return wp.vec3(1.0, wp.tan((1.0 - u) * HALF_PI - QUARTER_PI), wp.tan(v * HALF_PI - QUARTER_PI))
    if t == PANO_MIRRORBALL:
        x = 2.0 * u - 1.0
        z = 2.0 * v - 1.0
        if x * x + z * z > 1.0:
            return wp.vec3(0.0, 0.0, 0.0)
        n = wp.vec3(x, -wp.sqrt(wp.max(1.0 - x * x - z * z, 0.0)), z)
        i = wp.vec3(0.0, -1.0, 0.0)
        return 2.0 * wp.dot(n, i) * n - i
    if t == PANO_CENTRAL_CYLINDRICAL:
        theta = cam.pano_range[0] + (cam.pano_range[1] - cam.pano_range[0]) * u
        return wp.vec3(wp.cos(theta), wp.sin(theta), cam.pano_range[2] + (cam.pano_range[3] - cam.pano_range[2]) * v)
    if t == PANO_FISHEYE_EQUIDISTANT:
        x = (u - 0.5) * 2.0
        y = (v - 0.5) * 2.0
        r = wp.sqrt(x * x + y * y)
        if r > 1.0:
            return wp.vec3(0.0, 0.0, 0.0)
        return fisheye_direction(r * cam.pano_fov * 0.5, x, y, r)
    x = (u - 0.5) * cam.pano_sensor[0]
    y = (v - 0.5) * cam.pano_sensor[1]
    r = wp.sqrt(x * x + y * y)
    if t == PANO_FISHEYE_POLYNOMIAL:
        theta = -(cam.pano_poly0 + wp.dot(cam.pano_poly, wp.vec4(r, r * r, r * r * r, r * r * r * r)))
        if wp.abs(theta) > 0.5 * cam.pano_fov:
            return wp.vec3(0.0, 0.0, 0.0)
        return fisheye_direction(theta, x, y, r)
    # equisolid
    if r > 2.0 * cam.pano_lens * wp.sin(cam.pano_fov * 0.25):
        return wp.vec3(0.0, 0.0, 0.0)
    return fisheye_direction(2.0 * wp.asin(wp.min(r / (2.0 * cam.pano_lens), 1.0)), x, y, r)


@wp.func
def panorama_to_local(pano: int, v: wp.vec3):
    """Cycles' panoramic camera space to the camera object's own (-Z forward, +Y up): the mirror
    ball looks along its -Y, the others along +X (Cycles' blender_camera_matrix)."""
    if pano == PANO_MIRRORBALL:
        return wp.vec3(v[0], v[2], v[1])
    return wp.vec3(-v[1], v[2], -v[0])


@wp.func
def aperture_point(cam: CameraData, u: float, v: float):
    """A point of the unit aperture for the sample (u, v) of [0, 1)^2: a disc (concentric
    mapping) or the blades' regular polygon, then the anamorphic ratio, as Cycles samples it."""
    p = wp.vec2(0.0, 0.0)
    if cam.blades == 0.0:
        a = 2.0 * u - 1.0
        b = 2.0 * v - 1.0
        if a != 0.0 or b != 0.0:
            r = b
            phi = HALF_PI - QUARTER_PI * (a / b)
            if wp.abs(a) > wp.abs(b):
                r = a
                phi = QUARTER_PI * (b / a)
            p = wp.vec2(r * wp.cos(phi), r * wp.sin(phi))
    else:
        n = cam.blades
        corner = wp.floor(u * n)
        s = wp.sqrt(u * n - corner)
        w = v * s
        s = 1.0 - s
        angle = 3.141592653589793 / n
        q = wp.vec2((s + w) * wp.cos(angle), (s - w) * wp.sin(angle))
        rot = cam.blade_rotation + corner * 2.0 * angle
        p = wp.vec2(wp.cos(rot) * q[0] - wp.sin(rot) * q[1], wp.sin(rot) * q[0] + wp.cos(rot) * q[1])
    return wp.vec2(p[0] * cam.inv_aperture_ratio, p[1])


@wp.func
def camera_lens_ray(cam: CameraData, x: float, y: float, lens: int, lu: float, lv: float):
    """World ray through image point (x, y) (pixels of the whole image, rows from the top): o, d,
    t0, t1, cos (of the pinhole ray to the view axis: depth = t cos). With `lens` and an aperture,
    from the aperture's point (lu, lv) (aperture_point) through the plane in focus. Where no ray
    leaves (a fisheye's corners) t0 > t1."""
    ov = wp.vec3(0.0, 0.0, 0.0)
    dv = wp.vec3(0.0, 0.0, -1.0)
    cosv = float(1.0)
    if cam.pano >= 0:
        u = cam.viewplane[0] + (cam.viewplane[1] - cam.viewplane[0]) * x / float(cam.image_width)
        v = cam.viewplane[2] + (cam.viewplane[3] - cam.viewplane[2]) * (1.0 - y / float(cam.image_height))
        dc = panorama_direction(cam, u, v)
        if wp.length_sq(dc) == 0.0:
            return wp.vec3(0.0, 0.0, 0.0), wp.vec3(0.0, 0.0, -1.0), 1.0, 0.0, 1.0
        dc = wp.normalize(dc)
        pc = wp.vec3(0.0, 0.0, 0.0)
        if lens != 0 and cam.aperture > 0.0:
            ap = aperture_point(cam, lu, lv) * cam.aperture
            a = wp.normalize(wp.vec3(1.0, 0.0, 0.0) - dc[0] * dc)
            b = wp.normalize(wp.cross(dc, a))
            pc = a * ap[0] + b * ap[1]
            dc = wp.normalize(dc * cam.focus - pc)
        ov = panorama_to_local(cam.pano, pc)
        dv = panorama_to_local(cam.pano, dc)
    else:
        ndc_x = 2.0 * x / float(cam.image_width) - 1.0
        ndc_y = 1.0 - 2.0 * y / float(cam.image_height)
        q = cam.inv_proj * wp.vec4(ndc_x, ndc_y, -1.0, 1.0)
        qv = wp.vec3(q[0], q[1], q[2]) / q[3]
        if cam.is_ortho != 0:
            ov = wp.vec3(qv[0], qv[1], 0.0)
        else:
            dv = wp.normalize(qv)
        cosv = -dv[2]
        if lens != 0 and cam.aperture > 0.0:
            ap = aperture_point(cam, lu, lv) * cam.aperture
            lp = wp.vec3(ap[0], ap[1], 0.0)
            if cam.is_ortho != 0:
                dv = wp.normalize(wp.vec3(0.0, 0.0, -cam.focus) - lp)
                ov = ov + lp
            else:
                dv = wp.normalize(dv * (cam.focus / cosv) - lp)
                ov = lp
    o = wp.transform_point(cam.inv_view, ov)
    d = wp.normalize(wp.transform_vector(cam.inv_view, dv))
    return o, d, cam.clip_start / cosv, cam.clip_end / cosv, cosv


@wp.func
def camera_ray(cam: CameraData, x: float, y: float):
    """The pinhole ray through image point (x, y) (camera_lens_ray without the lens)."""
    return camera_lens_ray(cam, x, y, 0, 0.0, 0.0)


@wp.func
def pixel_jitter(seed: int, idx: int):
    """The pixel's random rotation of its sample pattern (Cranley-Patterson)."""
    state = wp.rand_init(seed, idx)
    rx = wp.randf(state)
    ry = wp.randf(state)
    return rx, ry


@wp.func
def lens_jitter(seed: int, idx: int):
    """The pixel's random rotation of its lens samples (the draws after pixel_jitter's)."""
    state = wp.rand_init(seed, idx)
    wp.randf(state)
    wp.randf(state)
    lx = wp.randf(state)
    ly = wp.randf(state)
    return lx, ly


@wp.func
def sample_point(px: int, py: int, s: int, rx: float, ry: float):
    """Sample s's point in pixel (px, py) (image pixels, rows from the top): the centre for s = 0,
    then R2 low-discrepancy points, rotated by (rx, ry)."""
    jx = float(0.5)
    jy = float(0.5)
    if s > 0:
        jx = wp.mod(rx + float(s) * 0.7548776662, 1.0)
        jy = wp.mod(ry + float(s) * 0.5698402910, 1.0)
    return float(px) + jx, float(py) + jy


@wp.func
def sample_window(cam: CameraData, px: int, py: int, s: int, rx: float, ry: float):
    """Sample s's place in the image's [0, 1]^2 from its bottom left (the Window coordinates)."""
    x, y = sample_point(px, py, s, rx, ry)
    return wp.vec3(x / float(cam.image_width), 1.0 - y / float(cam.image_height), 0.0)


@wp.func
def sample_ray(cam: CameraData, px: int, py: int, s: int, rx: float, ry: float, lx: float, ly: float, lens: int):
    """Sample s of pixel (px, py) (sample_point); with `lens` and an aperture, through the lens's
    point s of its own sequence (rotated by lx, ly), else the pinhole's ray."""
    x, y = sample_point(px, py, s, rx, ry)
    lu = wp.mod(lx + float(s) * LENS_SEQUENCE_U, 1.0)
    lv = wp.mod(ly + float(s) * LENS_SEQUENCE_V, 1.0)
    return camera_lens_ray(cam, x, y, lens, lu, lv)
