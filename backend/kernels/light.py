"""Lighting by the scene's lights and world (docs/math.md 12): light samples in Cycles' units,
shadow rays through the marcher, and the Principled BSDF's diffuse and GGX specular layers."""

import warp as wp

from .data import (
    BRDF_TABLE,
    LIGHT_AREA,
    LIGHT_DIFFUSE,
    LIGHT_SHADOW,
    LIGHT_SPECULAR,
    LIGHT_SPOT,
    LIGHT_SUN,
    MODULE_OPTIONS,
    T_NEVER,
    MeshData,
    SceneData,
    ShadeData,
)
from .march import trace_any, trace_exact_any, trace_lattice_any
from .meshes import meshes_occlude

wp.set_module_options(MODULE_OPTIONS)

PI = wp.constant(3.141592653589793)
INV_PI = wp.constant(0.3183098861837907)
# each light's and the ambient ray's low-discrepancy samples: the fifth and sixth, and the third
# and fourth axes of the 6-D Kronecker sequence (the pixel takes R2, the lens the 4-D sequence's)
LIGHT_SEQUENCE_U = wp.constant(0.5860866975779693)
LIGHT_SEQUENCE_V = wp.constant(0.5266889867007358)
AMBIENT_SEQUENCE_U = wp.constant(0.7257334129697598)
AMBIENT_SEQUENCE_V = wp.constant(0.6521830259439716)
SHADOW_SHORTEN = wp.constant(0.9999)  # a shadow ray stops short of the light's surface
MIN_ALPHA = wp.constant(1.0e-3)  # GGX's alpha at roughness 0 (a mirror would reflect no light sample)


@wp.func
def concentric_disk(u: float, v: float):
    """A point of the unit disc for (u, v) of [0, 1)^2 (Shirley and Chiu's concentric map)."""
    a = 2.0 * u - 1.0
    b = 2.0 * v - 1.0
    if a == 0.0 and b == 0.0:
        return wp.vec2(0.0, 0.0)
    r = b
    phi = 0.5 * PI - 0.25 * PI * (a / b)
    if wp.abs(a) > wp.abs(b):
        r = a
        phi = 0.25 * PI * (b / a)
    return wp.vec2(r * wp.cos(phi), r * wp.sin(phi))


@wp.func
def basis(n: wp.vec3):
    """Two unit vectors that make an orthonormal frame with unit n (Duff et al. 2017)."""
    sign = wp.where(n[2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    return (wp.vec3(1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]),
            wp.vec3(b, sign + n[1] * n[1] * a, -n[1]))


@wp.func
def cone_direction(axis: wp.vec3, cos_max: float, u: float, v: float):
    """A direction uniform in solid angle within the cone around unit `axis` of half-angle acos(cos_max)."""
    c = 1.0 - u * (1.0 - cos_max)
    s = wp.sqrt(wp.max(1.0 - c * c, 0.0))
    phi = 2.0 * PI * v
    t, b = basis(axis)
    return axis * c + (t * wp.cos(phi) + b * wp.sin(phi)) * s


@wp.func
def cosine_direction(n: wp.vec3, u: float, v: float):
    """A direction of the hemisphere around unit n, cosine-weighted."""
    d = concentric_disk(u, v)
    z = wp.sqrt(wp.max(1.0 - d[0] * d[0] - d[1] * d[1], 0.0))
    t, b = basis(n)
    return t * d[0] + b * d[1] + n * z


@wp.func
def light_sample(sh: ShadeData, i: int, p: wp.vec3, u: float, v: float):
    """(unit direction towards light i's sample (u, v), distance to it (T_NEVER for a sun), the
    light it sends to p along that direction: what a surface facing it receives, W/m^2, before
    the cosine at p). An estimate whose mean over (u, v) is Cycles' direct light (docs/math.md 12.1)."""
    kind = sh.light_kind[i]
    pos = sh.light_pos[i]
    axis = sh.light_axis[i]
    par = sh.light_par[i]
    power = sh.light_power[i]
    if kind == LIGHT_SUN:
        return cone_direction(-axis, par[0], u, v), float(T_NEVER), power
    if kind == LIGHT_AREA:
        q = wp.vec2(2.0 * u - 1.0, 2.0 * v - 1.0)
        if par[0] > 0.5:
            q = concentric_disk(u, v)
        to = pos + sh.light_u[i] * q[0] + sh.light_v[i] * q[1] - p
        d2 = wp.max(wp.dot(to, to), 1.0e-30)
        dist = wp.sqrt(d2)
        w = to / dist
        cos_y = -wp.dot(w, axis)  # one-sided: it shines along its axis only
        return w, dist, power * (wp.max(cos_y, 0.0) / d2)
    to = pos - p
    d2 = wp.max(wp.dot(to, to), 1.0e-30)
    d = wp.sqrt(d2)
    w0 = to / d
    if kind == LIGHT_SPOT:  # Blender's cone, its edge softened by a smoothstep over the blend
        c = -wp.dot(w0, axis)
        att = float(0.0)
        if c > par[2]:
            att = 1.0
            if par[3] > 0.0:
                x = wp.min((c - par[2]) * par[3], 1.0)
                att = x * x * (3.0 - 2.0 * x)
        power = power * att
    r = par[0]
    if r <= 0.0:
        return w0, d, power / d2
    if par[1] > 0.5 or d <= r:  # Soft Falloff: a disc of the radius facing p
        t, b = basis(w0)
        q = concentric_disk(u, v) * r
        to = to + t * q[0] + b * q[1]
        dd2 = wp.dot(to, to)
        dd = wp.sqrt(dd2)
        w = to / dd
        return w, dd, power * (wp.max(wp.dot(w, w0), 0.0) / dd2)
    cos_a = wp.sqrt(wp.max(1.0 - r * r / d2, 0.0))  # a sphere: the cone it fills, uniformly
    w = cone_direction(w0, cos_a, u, v)
    bb = wp.dot(w, to)
    dist = bb - wp.sqrt(wp.max(bb * bb - (d2 - r * r), 0.0))
    return w, dist, power * (2.0 * (1.0 - cos_a) / (r * r))


@wp.func
def dielectric_fresnel(cos_i: float, f0: float):
    """The unpolarised Fresnel reflectance of a dielectric whose reflectance at normal incidence
    is f0 (its index (1 + sqrt f0) / (1 - sqrt f0)): 0 everywhere for f0 = 0."""
    s = wp.sqrt(wp.clamp(f0, 0.0, 0.9999))
    eta = (1.0 + s) / (1.0 - s)
    g2 = eta * eta - 1.0 + cos_i * cos_i
    if g2 <= 0.0:
        return 1.0
    g = wp.sqrt(g2)
    a = (g - cos_i) / (g + cos_i)
    b = (cos_i * (g + cos_i) - 1.0) / (cos_i * (g - cos_i) + 1.0)
    return 0.5 * a * a * (1.0 + b * b)


@wp.func
def specular_albedo(sh: ShadeData, roughness: float, nv: float):
    """(scale, bias) of the GGX layer's directional albedo f0 scale + bias at this roughness and
    view (ShadeData.brdf, bilinear): what the diffuse layer under it loses, what it reflects of
    a uniform world, and (scale + bias) the single scattering that multiple_scattering makes up."""
    n = BRDF_TABLE - 1
    x = wp.clamp(nv, 0.0, 1.0) * float(n)
    y = wp.clamp(roughness, 0.0, 1.0) * float(n)
    i = wp.min(int(x), n - 1)
    j = wp.min(int(y), n - 1)
    fx = x - float(i)
    fy = y - float(j)
    k = i * BRDF_TABLE + j
    low = sh.brdf[k] * (1.0 - fy) + sh.brdf[k + 1] * fy
    high = sh.brdf[k + BRDF_TABLE] * (1.0 - fy) + sh.brdf[k + BRDF_TABLE + 1] * fy
    ab = low * (1.0 - fx) + high * fx
    return ab[0], ab[1]


@wp.func
def sample_pair(seed: int, idx: int, stream: int, s: int, du: float, dv: float):
    """Sample s of one of a pixel's 2-D sample streams: the Kronecker sequence (du, dv), rotated
    by the pixel's random offset for the stream."""
    state = wp.rand_init(seed + 7919 * (stream + 3), idx)
    ju = wp.randf(state)
    jv = wp.randf(state)
    return wp.mod(ju + float(s) * du, 1.0), wp.mod(jv + float(s) * dv, 1.0)


@wp.func
def mesh_eps(sh: ShadeData, p: wp.vec3):
    """How far off a mesh's surface at p its shadow rays start: the blobs' offset, or float32's
    spacing at p's distance from the origin where that is more."""
    return wp.max(sh.shadow_eps, 4.0e-6 * wp.max(wp.max(wp.abs(p[0]), wp.abs(p[1])), wp.abs(p[2])))


def _shade_lit_function(shadow_trace):
    """shade_lit's function, its shadow rays marched by `shadow_trace`: the scene's choice
    (trace_any), or statically the paper's lattice or exact marching (a plain frame kernel's, which
    then carries one marcher's code: on a GPU the other's costs spilled registers)."""

    def occluded(sd: SceneData, ms: MeshData, o: wp.vec3, d: wp.vec3, t1: float):
        """Whether a shadow-casting blob or mesh lies along the shadow ray o + t d, 0 < t < t1."""
        t, hit = wp.static(shadow_trace)(sd, o, d, 0.0, t1)
        if hit >= 0:
            return True
        return meshes_occlude(ms, o, d, t1)

    occluded = wp.func(occluded)

    def shade_lit(sd: SceneData, ms: MeshData, sh: ShadeData, base: wp.vec3, mat: wp.vec3, p: wp.vec3, n: wp.vec3,
                  origin: wp.vec3, v: wp.vec3, s: int, seed: int, idx: int):
        """The light that leaves p (colour base, material mat: a row of ShadeData.obj_mat) towards
        the camera (along v) for sample s of pixel idx: every light's direct light through its
        shadow ray from `origin` (p just off the surface), and the world's (docs/math.md 12)."""
        rough = wp.clamp(mat[0], 0.0, 1.0)
        alpha = wp.max(rough * rough, MIN_ALPHA)
        a2 = alpha * alpha
        metal = mat[1]
        f0d = mat[2]
        nv = wp.max(wp.dot(n, v), 1.0e-4)
        scale, bias = specular_albedo(sh, rough, nv)
        dielectric = (f0d * scale + bias) * wp.min(f0d * 25.0, 1.0)  # the dielectric layer's albedo (Schlick's
        # bias fades out below f0 0.04: a Specular IOR Level of 0 reflects nothing)
        kd = base * ((1.0 - metal) * (1.0 - dielectric) * INV_PI)
        # multiple scattering between the microfacets, as Cycles' multiscatter GGX keeps it: the single
        # scattering's lost energy 1 - E given back in proportion to the Fresnel (Turquin 2019)
        f0 = base * metal + wp.vec3(f0d, f0d, f0d) * (1.0 - metal)
        lost = 1.0 / wp.max(scale + bias, 1.0e-3) - 1.0
        multiple = wp.vec3(1.0, 1.0, 1.0) + f0 * lost
        color = wp.vec3(0.0, 0.0, 0.0)
        for i in range(sh.count):
            u, w = sample_pair(seed, idx, i, s, LIGHT_SEQUENCE_U, LIGHT_SEQUENCE_V)
            wl, dist, e = light_sample(sh, i, p, u, w)
            nl = wp.dot(n, wl)
            if nl <= 0.0 or (e[0] + e[1] + e[2]) <= 0.0:
                continue
            flags = sh.light_flags[i]
            if (flags & LIGHT_SHADOW) != 0:
                if occluded(sd, ms, origin, wl, dist * SHADOW_SHORTEN):
                    continue
            f = wp.vec3(0.0, 0.0, 0.0)
            if (flags & LIGHT_DIFFUSE) != 0:
                f = kd
            if (flags & LIGHT_SPECULAR) != 0:
                h = wp.normalize(wl + v)
                nh = wp.max(wp.dot(n, h), 0.0)
                vh = wp.max(wp.dot(v, h), 0.0)
                q = nh * nh * (a2 - 1.0) + 1.0
                dist_term = a2 / (PI * q * q)
                # Smith's height-correlated masking-shadowing, over 4 (n.v)(n.l)
                vis = 0.5 / (nl * wp.sqrt(nv * nv * (1.0 - a2) + a2) + nv * wp.sqrt(nl * nl * (1.0 - a2) + a2))
                m5 = wp.pow(1.0 - vh, 5.0)
                fm = base + (wp.vec3(1.0, 1.0, 1.0) - base) * m5
                fd = dielectric_fresnel(vh, f0d)
                fr = fm * metal + wp.vec3(fd, fd, fd) * (1.0 - metal)
                f = f + wp.cw_mul(fr, multiple) * (dist_term * vis)
            color += wp.cw_mul(f, e) * nl
        if sh.world[0] + sh.world[1] + sh.world[2] > 0.0:
            seen = float(1.0)
            if sh.world_occlusion != 0:
                u, w = sample_pair(seed, idx, -1, s, AMBIENT_SEQUENCE_U, AMBIENT_SEQUENCE_V)
                if occluded(sd, ms, origin, cosine_direction(n, u, w), float(T_NEVER)):
                    seen = 0.0
            dielectric3 = wp.vec3(dielectric, dielectric, dielectric)
            spec = (base * scale + wp.vec3(bias, bias, bias)) * metal + dielectric3 * (1.0 - metal)
            color += wp.cw_mul(base * ((1.0 - metal) * (1.0 - dielectric)) + wp.cw_mul(spec, multiple), sh.world) * seen
        return color

    return shade_lit


_shade_lit = {}  # None, False, True: shade_lit with the scene's marcher, the lattice's, exact marching's


def shade_lit_for(exact):
    """shade_lit (a wp.func) whose shadow rays march as the scene says (exact None: a full frame
    kernel's) or, statically, by exact marching or the paper's lattice; defined at its first use."""
    if exact not in _shade_lit:
        trace = trace_any if exact is None else (trace_exact_any if exact else trace_lattice_any)
        _shade_lit[exact] = wp.func(_shade_lit_function(trace))
    return _shade_lit[exact]
