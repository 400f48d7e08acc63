"""Material programs (backend/shaders.py, docs/math.md 15) run at a hit point: one function for
every material, its nodes as Cycles defines them (intern/cycles/kernel/svm: Perlin noise with
the Jenkins hash, the fBm, checker, gradient, mapping, math, mix, ramp, colour operations)."""

import warp as wp

from ..shaders import PROGRAM_BUMP, REGISTERS, random_float3_offset
from .data import MODULE_OPTIONS, CameraData, MeshData, SceneData, ShadeData

wp.set_module_options(MODULE_OPTIONS)

# the noise texture's seeds (Cycles' random_float3_offset(0 .. 4)): distortion x, y, z, colour g, b
NOISE_OFFSET_0 = wp.constant(wp.vec3(*random_float3_offset(0.0).tolist()))
NOISE_OFFSET_1 = wp.constant(wp.vec3(*random_float3_offset(1.0).tolist()))
NOISE_OFFSET_2 = wp.constant(wp.vec3(*random_float3_offset(2.0).tolist()))
NOISE_OFFSET_3 = wp.constant(wp.vec3(*random_float3_offset(3.0).tolist()))
NOISE_OFFSET_4 = wp.constant(wp.vec3(*random_float3_offset(4.0).tolist()))

Registers = wp.types.matrix(shape=(REGISTERS, 4), dtype=wp.float32)
BUMP_FLAG = wp.constant(PROGRAM_BUMP)
TWO_PI = wp.constant(6.283185307179586)


# --- Cycles' hash and Perlin noise (util/hash.h, svm/noise.h) ------------------------------------

@wp.func
def rot(x: wp.uint32, k: wp.uint32):
    return (x << k) | (x >> (wp.uint32(32) - k))


@wp.func
def deadbeef():
    """lookup3's 0xdeadbeef, built from halves (a literal past int32 would be one in the C++)."""
    return (wp.uint32(57005) << wp.uint32(16)) | wp.uint32(48879)


@wp.func
def final_mix(a0: wp.uint32, b0: wp.uint32, c0: wp.uint32):
    """lookup3's final(a, b, c): c."""
    a = a0
    b = b0
    c = c0
    c = c ^ b
    c = c - rot(b, wp.uint32(14))
    a = a ^ c
    a = a - rot(c, wp.uint32(11))
    b = b ^ a
    b = b - rot(a, wp.uint32(25))
    c = c ^ b
    c = c - rot(b, wp.uint32(16))
    a = a ^ c
    a = a - rot(c, wp.uint32(4))
    b = b ^ a
    b = b - rot(a, wp.uint32(14))
    c = c ^ b
    c = c - rot(b, wp.uint32(24))
    return c


@wp.func
def hash_uint3(kx: wp.uint32, ky: wp.uint32, kz: wp.uint32):
    """Bob Jenkins' lookup3 of three words (Cycles' hash_uint3)."""
    a = deadbeef() + wp.uint32(25)  # 0xdeadbeef + (3 << 2) + 13
    return final_mix(a + kx, a + ky, a + kz)


@wp.func
def signed_shift16(v: wp.uint32):
    """v ^ (v >> 16) with the shift arithmetic, as on a signed int."""
    shifted = v >> wp.uint32(16)
    if (v >> wp.uint32(31)) != wp.uint32(0):
        shifted = shifted | (wp.uint32(65535) << wp.uint32(16))
    return v ^ shifted


@wp.func
def cell_hash3(ix: int, iy: int, iz: int):
    """Cycles' hash_int3_to_float3 of a Voronoi cell: the PCG 3-D hash on signed ints
    (hash_pcg3d_i), each component's 31 bits over 2^31 - 1."""
    x = wp.uint32(ix) * wp.uint32(1664525) + wp.uint32(1013904223)
    y = wp.uint32(iy) * wp.uint32(1664525) + wp.uint32(1013904223)
    z = wp.uint32(iz) * wp.uint32(1664525) + wp.uint32(1013904223)
    x = x + y * z
    y = y + z * x
    z = z + x * y
    x = signed_shift16(x)
    y = signed_shift16(y)
    z = signed_shift16(z)
    x = x + y * z
    y = y + z * x
    z = z + x * y
    m = wp.uint32(2147483647)
    scale = 1.0 / 2147483647.0
    return wp.vec3(float(x & m) * scale, float(y & m) * scale, float(z & m) * scale)


@wp.func
def voronoi_distance(a: wp.vec3, b: wp.vec3, metric: int, exponent: float):
    d = a - b
    if metric == 0:
        return wp.length(d)
    ad = wp.vec3(wp.abs(d[0]), wp.abs(d[1]), wp.abs(d[2]))
    if metric == 1:
        return ad[0] + ad[1] + ad[2]
    if metric == 2:
        return wp.max(ad[0], wp.max(ad[1], ad[2]))
    return wp.pow(wp.pow(ad[0], exponent) + wp.pow(ad[1], exponent) + wp.pow(ad[2], exponent), 1.0 / exponent)


@wp.func
def voronoi_octave(coord: wp.vec3, f2: int, metric: int, exponent: float, randomness: float):
    """(distance, colour, position) of Cycles' 3-D voronoi_f1 (f2 0) or voronoi_f2 (f2 1)."""
    cell = wp.vec3(wp.floor(coord[0]), wp.floor(coord[1]), wp.floor(coord[2]))
    cx = int(cell[0])
    cy = int(cell[1])
    cz = int(cell[2])
    local = coord - cell
    d1 = float(3.0e38)
    d2 = float(3.0e38)
    o1 = wp.vec3i(0, 0, 0)
    o2 = wp.vec3i(0, 0, 0)
    p1 = wp.vec3(0.0, 0.0, 0.0)
    p2 = wp.vec3(0.0, 0.0, 0.0)
    for k in range(-1, 2):
        for j in range(-1, 2):
            for i in range(-1, 2):
                point = wp.vec3(float(i), float(j), float(k)) + cell_hash3(cx + i, cy + j, cz + k) * randomness
                dist = voronoi_distance(point, local, metric, exponent)
                if dist < d1:
                    d2 = d1
                    o2 = o1
                    p2 = p1
                    d1 = dist
                    o1 = wp.vec3i(i, j, k)
                    p1 = point
                elif dist < d2:
                    d2 = dist
                    o2 = wp.vec3i(i, j, k)
                    p2 = point
    if f2 == 0:
        return d1, cell_hash3(cx + o1[0], cy + o1[1], cz + o1[2]), p1 + cell
    return d2, cell_hash3(cx + o2[0], cy + o2[1], cz + o2[2]), p2 + cell


@wp.func
def voronoi(co: wp.vec3, opt: wp.vec4, extra: wp.vec4, mode: int):
    """Cycles' fractal_voronoi_x_fx in 3-D: opt (scale, detail, roughness, lacunarity), extra
    (exponent, randomness, normalize); mode = 4 metric + feature (F1, F2); out distance, colour,
    position (the output of mode >> 4: 0 distance, 1 colour, 2 position)."""
    feature = mode % 4
    metric = (mode / 4) % 4
    which = mode / 16
    scale0 = opt[0]
    detail = wp.clamp(opt[1], 0.0, 15.0)
    rough = wp.clamp(opt[2], 0.0, 1.0)
    lac = opt[3]
    exponent = extra[0]
    randomness = wp.clamp(extra[1], 0.0, 1.0)
    coord = co * scale0
    amplitude = float(1.0)
    max_amplitude = float(0.0)
    scale = float(1.0)
    dist = float(0.0)
    color = wp.vec3(0.0, 0.0, 0.0)
    position = wp.vec3(0.0, 0.0, 0.0)
    zero_input = detail == 0.0 or rough == 0.0 or lac == 0.0
    for i in range(int(wp.ceil(detail)) + 1):
        od, oc, op = voronoi_octave(coord * scale, feature, metric, exponent, randomness)
        if zero_input:
            max_amplitude = 1.0
            dist = od
            color = oc
            position = op
            break
        if float(i) <= detail:
            max_amplitude += amplitude
            dist += od * amplitude
            color += oc * amplitude
            position = wp.lerp(position, op / scale, amplitude)
            scale *= lac
            amplitude *= rough
        else:
            rmd = detail - wp.floor(detail)
            if rmd != 0.0:
                max_amplitude = wp.lerp(max_amplitude, max_amplitude + amplitude, rmd)
                dist = wp.lerp(dist, dist + od * amplitude, rmd)
                color = wp.lerp(color, color + oc * amplitude, rmd)
                position = wp.lerp(position, wp.lerp(position, op / scale, amplitude), rmd)
    if extra[2] > 0.0:
        half = 0.5 + 0.5 * randomness
        max_distance = voronoi_distance(wp.vec3(0.0, 0.0, 0.0), wp.vec3(half, half, half), metric, exponent)
        if feature == 1:
            max_distance = max_distance * 2.0
        dist = dist / (max_amplitude * max_distance)
        color = color / max_amplitude
    if scale0 != 0.0:
        position = position / scale0
    else:
        position = wp.vec3(0.0, 0.0, 0.0)
    if which == 0:
        return wp.vec3(dist, dist, dist)
    if which == 1:
        return color
    return position


@wp.func
def fade(t: float):
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


@wp.func
def grad3(hash: wp.uint32, x: float, y: float, z: float):
    h = int(hash & wp.uint32(15))
    u = wp.where(h < 8, x, y)
    vt = wp.where(h == 12 or h == 14, x, z)
    v = wp.where(h < 4, y, vt)
    return wp.where((h & 1) != 0, -u, u) + wp.where((h & 2) != 0, -v, v)


@wp.func
def corner(ix: int, iy: int, iz: int, x: float, y: float, z: float):
    return grad3(hash_uint3(wp.uint32(ix), wp.uint32(iy), wp.uint32(iz)), x, y, z)


@wp.func
def perlin_3d(x: float, y: float, z: float):
    fx0 = wp.floor(x)
    fy0 = wp.floor(y)
    fz0 = wp.floor(z)
    X = int(fx0)
    Y = int(fy0)
    Z = int(fz0)
    fx = x - fx0
    fy = y - fy0
    fz = z - fz0
    u = fade(fx)
    v = fade(fy)
    w = fade(fz)
    x1 = 1.0 - u
    y1 = 1.0 - v
    z1 = 1.0 - w
    v0 = corner(X, Y, Z, fx, fy, fz)
    v1 = corner(X + 1, Y, Z, fx - 1.0, fy, fz)
    v2 = corner(X, Y + 1, Z, fx, fy - 1.0, fz)
    v3 = corner(X + 1, Y + 1, Z, fx - 1.0, fy - 1.0, fz)
    v4 = corner(X, Y, Z + 1, fx, fy, fz - 1.0)
    v5 = corner(X + 1, Y, Z + 1, fx - 1.0, fy, fz - 1.0)
    v6 = corner(X, Y + 1, Z + 1, fx, fy - 1.0, fz - 1.0)
    v7 = corner(X + 1, Y + 1, Z + 1, fx - 1.0, fy - 1.0, fz - 1.0)
    return (z1 * (y1 * (v0 * x1 + v1 * u) + v * (v2 * x1 + v3 * u))
            + w * (y1 * (v4 * x1 + v5 * u) + v * (v6 * x1 + v7 * u)))


@wp.func
def snoise_3d(p: wp.vec3):
    """Signed Perlin noise, repeated every 100 000 (Cycles' snoise_3d)."""
    q = wp.vec3(wp.mod(p[0], 100000.0), wp.mod(p[1], 100000.0), wp.mod(p[2], 100000.0))
    return 0.982 * perlin_3d(q[0], q[1], q[2])


@wp.func
def noise_fbm(p: wp.vec3, detail: float, roughness: float, lacunarity: float, normalize: int):
    fscale = float(1.0)
    amp = float(1.0)
    maxamp = float(0.0)
    total = float(0.0)
    for _ in range(int(detail) + 1):
        t = snoise_3d(p * fscale)
        total += t * amp
        maxamp += amp
        amp *= roughness
        fscale *= lacunarity
    rmd = detail - wp.floor(detail)
    if rmd != 0.0:
        t = snoise_3d(p * fscale)
        total2 = total + t * amp
        if normalize != 0:
            return wp.lerp(0.5 * total / maxamp + 0.5, 0.5 * total2 / (maxamp + amp) + 0.5, rmd)
        return wp.lerp(total, total2, rmd)
    if normalize != 0:
        return 0.5 * total / maxamp + 0.5
    return total


@wp.func
def noise_texture(co: wp.vec4, opt: wp.vec4, extra: wp.vec4, color: int):
    """Cycles' Noise Texture, 3-D fBm: opt (scale, detail, roughness, lacunarity), extra
    (distortion, normalize); the value (color 0) or the colour."""
    p = wp.vec3(co[0], co[1], co[2]) * opt[0]
    detail = wp.clamp(opt[1], 0.0, 15.0)
    rough = wp.max(opt[2], 0.0)
    distortion = extra[0]
    normalize = int(extra[1])
    if distortion != 0.0:
        p = p + wp.vec3(snoise_3d(p + NOISE_OFFSET_0) * distortion, snoise_3d(p + NOISE_OFFSET_1) * distortion,
                        snoise_3d(p + NOISE_OFFSET_2) * distortion)
    value = noise_fbm(p, detail, rough, opt[3], normalize)
    if color == 0:
        return wp.vec3(value, value, value)
    return wp.vec3(value, noise_fbm(p + NOISE_OFFSET_3, detail, rough, opt[3], normalize),
                   noise_fbm(p + NOISE_OFFSET_4, detail, rough, opt[3], normalize))


# --- the other nodes ---------------------------------------------------------------------------------

@wp.func
def euler_matrix(e: wp.vec3):
    """Cycles' euler_to_transform (XYZ Euler angles), as a 3x3 matrix."""
    cx = wp.cos(e[0])
    cy = wp.cos(e[1])
    cz = wp.cos(e[2])
    sx = wp.sin(e[0])
    sy = wp.sin(e[1])
    sz = wp.sin(e[2])
    return wp.mat33(cy * cz, sy * sx * cz - cx * sz, sy * cx * cz + sx * sz,
                    cy * sz, sy * sx * sz + cx * cz, sy * cx * sz - sx * cz,
                    -sy, cy * sx, cy * cx)


@wp.func
def safe_div3(a: wp.vec3, b: wp.vec3):
    return wp.vec3(wp.where(b[0] != 0.0, a[0] / b[0], 0.0), wp.where(b[1] != 0.0, a[1] / b[1], 0.0),
                   wp.where(b[2] != 0.0, a[2] / b[2], 0.0))


@wp.func
def mapping(v: wp.vec3, loc: wp.vec3, rot_e: wp.vec3, scale: wp.vec3, kind: int):
    m = euler_matrix(rot_e)
    if kind == 0:  # point
        return m * wp.cw_mul(v, scale) + loc
    if kind == 1:  # texture
        return safe_div3(wp.transpose(m) * (v - loc), scale)
    if kind == 2:  # vector
        return m * wp.cw_mul(v, scale)
    n = m * safe_div3(v, scale)  # normal
    ln = wp.length(n)
    return wp.where(ln > 0.0, n / ln, wp.vec3(0.0, 0.0, 0.0))


@wp.func
def checker(p: wp.vec3):
    x = (p[0] + 0.000001) * 0.999999
    y = (p[1] + 0.000001) * 0.999999
    z = (p[2] + 0.000001) * 0.999999
    xi = wp.abs(int(wp.floor(x))) % 2
    yi = wp.abs(int(wp.floor(y))) % 2
    zi = wp.abs(int(wp.floor(z))) % 2
    return wp.where((xi == yi) == (zi == 1), 1.0, 0.0)


@wp.func
def gradient(p: wp.vec3, kind: int):
    x = p[0]
    y = p[1]
    f = float(0.0)
    if kind == 0:
        f = x
    elif kind == 1:
        r = wp.max(x, 0.0)
        f = r * r
    elif kind == 2:
        r = wp.min(wp.max(x, 0.0), 1.0)
        t = r * r
        f = 3.0 * t - 2.0 * t * r
    elif kind == 3:
        f = (x + y) * 0.5
    elif kind == 4:
        f = wp.atan2(y, x) / TWO_PI + 0.5
    else:
        r = wp.max(0.999999 - wp.length(p), 0.0)
        f = wp.where(kind == 5, r * r, r)
    return wp.clamp(f, 0.0, 1.0)


@wp.func
def math_op(op: int, a: float, b: float, c: float):
    """Cycles' svm_math, MATH_OPS[op]."""
    r = float(0.0)
    if op == 0:
        r = a + b
    elif op == 1:
        r = a - b
    elif op == 2:
        r = a * b
    elif op == 3:
        r = wp.where(b != 0.0, a / b, 0.0)
    elif op == 4:
        if a < 0.0 and b != wp.floor(b):
            r = 0.0
        elif a == 0.0:
            r = wp.where(b > 0.0, 0.0, wp.where(b == 0.0, 1.0, 0.0))
        elif a < 0.0:
            r = wp.pow(-a, b) * wp.where(int(b) % 2 == 0, 1.0, -1.0)
        else:
            r = wp.pow(a, b)
    elif op == 5:
        r = wp.where(a > 0.0 and b > 0.0, wp.log(wp.max(a, 1.0e-30)) / wp.log(wp.max(b, 1.0e-30)), 0.0)
    elif op == 6:
        r = wp.sqrt(wp.max(a, 0.0))
    elif op == 7:
        r = wp.where(a > 0.0, 1.0 / wp.sqrt(wp.max(a, 1.0e-30)), 0.0)
    elif op == 8:
        r = wp.abs(a)
    elif op == 9:
        r = wp.exp(a)
    elif op == 10:
        r = wp.min(a, b)
    elif op == 11:
        r = wp.max(a, b)
    elif op == 12:
        r = wp.where(a < b, 1.0, 0.0)
    elif op == 13:
        r = wp.where(a > b, 1.0, 0.0)
    elif op == 14:
        r = wp.where(a == 0.0, 0.0, wp.where(a > 0.0, 1.0, -1.0))
    elif op == 15:
        r = wp.floor(a + 0.5)
    elif op == 16:
        r = wp.floor(a)
    elif op == 17:
        r = wp.ceil(a)
    elif op == 18:
        r = wp.where(a >= 0.0, wp.floor(a), wp.ceil(a))
    elif op == 19:
        r = a - wp.floor(a)
    elif op == 20:
        r = wp.where(b != 0.0, wp.mod(a, wp.where(b != 0.0, b, 1.0)), 0.0)
    elif op == 21:
        bb = wp.where(b != 0.0, b, 1.0)
        r = wp.where(b != 0.0, a - wp.floor(a / bb) * bb, 0.0)
    elif op == 22:  # wrap(a, max b, min c)
        span = b - c
        r = wp.where(span != 0.0, a - span * wp.floor((a - c) / wp.where(span != 0.0, span, 1.0)), c)
    elif op == 23:
        r = wp.where(b != 0.0, wp.floor(a / wp.where(b != 0.0, b, 1.0)) * b, 0.0)
    elif op == 24:
        bb = wp.where(b != 0.0, b, 1.0)
        q = (a - bb) / (bb * 2.0)
        r = wp.where(b != 0.0, wp.abs((q - wp.floor(q)) * bb * 2.0 - bb), 0.0)
    elif op == 25:
        r = wp.sin(a)
    elif op == 26:
        r = wp.cos(a)
    elif op == 27:
        r = wp.tan(a)
    elif op == 28:
        r = wp.asin(wp.clamp(a, -1.0, 1.0))
    elif op == 29:
        r = wp.acos(wp.clamp(a, -1.0, 1.0))
    elif op == 30:
        r = wp.atan(a)
    elif op == 31:
        r = wp.atan2(a, b)
    elif op == 32:
        r = wp.sinh(a)
    elif op == 33:
        r = wp.cosh(a)
    elif op == 34:
        r = wp.tanh(a)
    elif op == 35:
        r = a * 0.017453292519943295
    elif op == 36:
        r = a * 57.29577951308232
    elif op == 37:
        r = a * b + c
    else:
        r = wp.where(wp.abs(a - b) <= wp.max(c, 1.0e-5), 1.0, 0.0)
    return r


@wp.func
def blend(mode: int, t: float, c1: wp.vec3, c2: wp.vec3):
    """Cycles' svm_mix, MIX_BLENDS[mode], of c1 and c2 by t."""
    one = wp.vec3(1.0, 1.0, 1.0)
    tm = 1.0 - t
    r = c1
    if mode == 0:
        r = c1 * tm + c2 * t
    elif mode == 1:
        r = c1 + c2 * t
    elif mode == 2:
        r = c1 * tm + wp.cw_mul(c1, c2) * t
    elif mode == 3:
        r = c1 - c2 * t
    elif mode == 4:
        r = one - wp.cw_mul(one * tm + (one - c2) * t, one - c1)
    elif mode == 5:
        r = wp.vec3(wp.where(c2[0] != 0.0, tm * c1[0] + t * c1[0] / wp.where(c2[0] != 0.0, c2[0], 1.0), c1[0]),
                    wp.where(c2[1] != 0.0, tm * c1[1] + t * c1[1] / wp.where(c2[1] != 0.0, c2[1], 1.0), c1[1]),
                    wp.where(c2[2] != 0.0, tm * c1[2] + t * c1[2] / wp.where(c2[2] != 0.0, c2[2], 1.0), c1[2]))
    elif mode == 6:
        d = c1 - c2
        r = c1 * tm + wp.vec3(wp.abs(d[0]), wp.abs(d[1]), wp.abs(d[2])) * t
    elif mode == 7:
        r = c1 * tm + wp.vec3(wp.min(c1[0], c2[0]), wp.min(c1[1], c2[1]), wp.min(c1[2], c2[2])) * t
    elif mode == 8:
        r = c1 * tm + wp.vec3(wp.max(c1[0], c2[0]), wp.max(c1[1], c2[1]), wp.max(c1[2], c2[2])) * t
    elif mode == 9:
        r = wp.vec3(0.0, 0.0, 0.0)
        for k in range(3):
            if c1[k] < 0.5:
                r[k] = c1[k] * (tm + 2.0 * t * c2[k])
            else:
                r[k] = 1.0 - (tm + 2.0 * t * (1.0 - c2[k])) * (1.0 - c1[k])
    elif mode == 10:
        e = c1 * tm + (c1 + c2 - 2.0 * wp.cw_mul(c1, c2)) * t
        r = wp.vec3(wp.max(e[0], 0.0), wp.max(e[1], 0.0), wp.max(e[2], 0.0))
    elif mode == 11:
        scr = one - wp.cw_mul(one - c2, one - c1)
        r = c1 * tm + (wp.cw_mul(wp.cw_mul(one - c1, c2), c1) + wp.cw_mul(c1, scr)) * t
    else:
        r = c1 + (c2 * 2.0 - one) * t
    return r


@wp.func
def rgb_to_hsv(rgb: wp.vec3):
    cmax = wp.max(rgb[0], wp.max(rgb[1], rgb[2]))
    cmin = wp.min(rgb[0], wp.min(rgb[1], rgb[2]))
    cdelta = cmax - cmin
    v = cmax
    h = float(0.0)
    s = float(0.0)
    if cmax != 0.0:
        s = cdelta / cmax
    if s != 0.0:
        c = (wp.vec3(cmax, cmax, cmax) - rgb) / cdelta
        if rgb[0] == cmax:
            h = c[2] - c[1]
        elif rgb[1] == cmax:
            h = 2.0 + c[0] - c[2]
        else:
            h = 4.0 + c[1] - c[0]
        h = h / 6.0
        if h < 0.0:
            h = h + 1.0
    return wp.vec3(h, s, v)


@wp.func
def hsv_to_rgb(hsv: wp.vec3):
    h = hsv[0]
    s = hsv[1]
    v = hsv[2]
    if s == 0.0:
        return wp.vec3(v, v, v)
    if h == 1.0:
        h = 0.0
    h = h * 6.0
    i = wp.floor(h)
    f = h - i
    p = v * (1.0 - s)
    q = v * (1.0 - s * f)
    t = v * (1.0 - s * (1.0 - f))
    k = int(i)
    if k == 0:
        return wp.vec3(v, t, p)
    if k == 1:
        return wp.vec3(q, v, p)
    if k == 2:
        return wp.vec3(p, v, t)
    if k == 3:
        return wp.vec3(p, q, v)
    if k == 4:
        return wp.vec3(t, p, v)
    return wp.vec3(v, p, q)


@wp.func
def vmath(op: int, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """Cycles' svm_vector_math, VMATH_OPS[op] (a value result in every component)."""
    if op == 0:
        return a + b
    if op == 1:
        return a - b
    if op == 2:
        return wp.cw_mul(a, b)
    if op == 3:
        return safe_div3(a, b)
    if op == 4:
        return a * c[0]
    if op == 5:
        v = wp.length(a)
        return wp.vec3(v, v, v)
    if op == 6:
        v = wp.length(a - b)
        return wp.vec3(v, v, v)
    if op == 7:
        v = wp.dot(a, b)
        return wp.vec3(v, v, v)
    if op == 8:
        return wp.cross(a, b)
    if op == 9:
        ln = wp.length(a)
        return wp.where(ln > 0.0, a / ln, wp.vec3(0.0, 0.0, 0.0))
    if op == 10:
        return wp.vec3(wp.abs(a[0]), wp.abs(a[1]), wp.abs(a[2]))
    if op == 11:
        return wp.vec3(wp.min(a[0], b[0]), wp.min(a[1], b[1]), wp.min(a[2], b[2]))
    if op == 12:
        return wp.vec3(wp.max(a[0], b[0]), wp.max(a[1], b[1]), wp.max(a[2], b[2]))
    if op == 13:
        return wp.vec3(wp.floor(a[0]), wp.floor(a[1]), wp.floor(a[2]))
    if op == 14:
        return wp.vec3(wp.ceil(a[0]), wp.ceil(a[1]), wp.ceil(a[2]))
    if op == 15:
        return a - wp.vec3(wp.floor(a[0]), wp.floor(a[1]), wp.floor(a[2]))
    if op == 16:
        return wp.cw_mul(a, b) + c
    return -a


@wp.func
def wave(p: wp.vec3, mode: int, opt: wp.vec4, extra: wp.vec4):
    """Cycles' svm_wave of p (already scaled): opt (scale, distortion, detail, detail scale),
    extra (detail roughness, phase); mode as shaders.OPS' WAVE."""
    q = (p + wp.vec3(0.000001, 0.000001, 0.000001)) * 0.999999
    kind = mode / 16
    direction = (mode / 4) % 4
    profile = mode % 4
    n = float(0.0)
    if kind == 0:
        if direction == 0:
            n = q[0] * 20.0
        elif direction == 1:
            n = q[1] * 20.0
        elif direction == 2:
            n = q[2] * 20.0
        else:
            n = (q[0] + q[1] + q[2]) * 10.0
    else:
        rp = q
        if direction == 0:
            rp = wp.vec3(0.0, q[1], q[2])
        elif direction == 1:
            rp = wp.vec3(q[0], 0.0, q[2])
        elif direction == 2:
            rp = wp.vec3(q[0], q[1], 0.0)
        n = wp.length(rp) * 20.0
    n = n + extra[1]
    if opt[1] != 0.0:
        n = n + opt[1] * (noise_fbm(q * opt[3], wp.clamp(opt[2], 0.0, 15.0), wp.max(extra[0], 0.0), 2.0, 1) * 2.0
                          - 1.0)
    if profile == 0:
        return 0.5 + 0.5 * wp.sin(n - 1.5707963267948966)
    n = n / TWO_PI
    if profile == 1:
        return n - wp.floor(n)
    return wp.abs(n - wp.floor(n + 0.5)) * 2.0


@wp.func
def magic(p: wp.vec3, scale: float, depth: int, distortion: float):
    """Cycles' svm_magic."""
    px = wp.mod(p[0], TWO_PI)
    py = wp.mod(p[1], TWO_PI)
    pz = wp.mod(p[2], TWO_PI)
    x = wp.sin((px + py + pz) * 5.0 * scale)
    y = wp.cos((-px + py - pz) * 5.0 * scale)
    z = -wp.cos((-px - py + pz) * 5.0 * scale)
    d = distortion
    if depth > 0:
        x *= d
        y *= d
        z *= d
        y = -wp.cos(x - y + z) * d
        if depth > 1:
            x = wp.cos(x - y - z) * d
            if depth > 2:
                z = wp.sin(-x - y - z) * d
                if depth > 3:
                    x = -wp.cos(-x + y - z) * d
                    if depth > 4:
                        y = -wp.sin(-x + y + z) * d
                        if depth > 5:
                            y = -wp.cos(-x + y + z) * d
                            if depth > 6:
                                x = wp.cos(x + y + z) * d
                                if depth > 7:
                                    z = wp.sin(x + y - z) * d
                                    if depth > 8:
                                        x = -wp.cos(-x - y + z) * d
                                        if depth > 9:
                                            y = -wp.sin(x - y + z) * d
    if d != 0.0:
        x = x / (2.0 * d)
        y = y / (2.0 * d)
        z = z / (2.0 * d)
    return wp.vec3(0.5 - x, 0.5 - y, 0.5 - z)


@wp.func
def brick_noise(n0: int):
    """Cycles' brick_noise: a fast integer noise of [0, 1)."""
    m = wp.uint32(2147483647)
    n = (wp.uint32(n0) + wp.uint32(1013)) & m
    n = (n >> wp.uint32(13)) ^ n
    nn = (n * (n * n * wp.uint32(60493) + wp.uint32(19990303)) + wp.uint32(1376312589)) & m
    return 0.5 * (float(nn) / 1073741824.0)


@wp.func
def brick(co: wp.vec3, opt: wp.vec4, size: wp.vec4, mode: int):
    """(tint, mortar) of Cycles' svm_brick at co times the scale: opt (scale, mortar size, mortar
    smooth, bias), size (brick width, row height, offset amount, squash amount)."""
    p = co * opt[0]
    width = size[0]
    height = size[1]
    offset_frequency = mode % 256
    squash_frequency = mode / 256
    row = int(wp.floor(p[1] / height))
    offset = float(0.0)
    if offset_frequency != 0 and squash_frequency != 0:
        if row % squash_frequency == 0:
            width = width * size[3]
        if row % offset_frequency == 0:
            offset = width * size[2]
    num = int(wp.floor((p[0] + offset) / width))
    x = (p[0] + offset) - width * float(num)
    y = p[1] - height * float(row)
    tint = wp.clamp(brick_noise((row << 16) + (num & 65535)) + opt[3], 0.0, 1.0)
    min_dist = wp.min(wp.min(x, y), wp.min(width - x, height - y))
    mortar = float(0.0)
    if min_dist < opt[1]:
        if opt[2] == 0.0:
            mortar = 1.0
        else:
            f = (1.0 - min_dist / opt[1]) / opt[2]
            if f >= 1.0:
                mortar = 1.0
            elif f > 0.0:
                mortar = 3.0 * f * f - 2.0 * f * f * f
    return wp.vec3(tint, mortar, 0.0)


@wp.func
def wrap_index(i: int, n: int):
    return ((i % n) + n) % n


@wp.func
def texel(sh: ShadeData, desc: wp.vec4i, ix: int, iy: int, ext: int):
    """Texel (ix, iy) of an image (desc: first texel, width, height) under its extension: repeat,
    extend, clip (0 outside) or mirror, as Cycles reads it."""
    w = desc[1]
    h = desc[2]
    x = ix
    y = iy
    if ext == 0:
        x = wrap_index(ix, w)
        y = wrap_index(iy, h)
    elif ext == 1:
        x = wp.clamp(ix, 0, w - 1)
        y = wp.clamp(iy, 0, h - 1)
    elif ext == 2:
        if ix < 0 or iy < 0 or ix >= w or iy >= h:
            return wp.vec4(0.0, 0.0, 0.0, 0.0)
    else:
        mx = wrap_index(ix, 2 * w)
        my = wrap_index(iy, 2 * h)
        x = wp.where(mx < w, mx, 2 * w - 1 - mx)
        y = wp.where(my < h, my, 2 * h - 1 - my)
    return sh.img_data[desc[0] + y * w + x]


@wp.func
def image_lookup(sh: ShadeData, index: int, x: float, y: float, mode: int):
    """Cycles' image lookup at (x, y) (0-1 over the image, from its bottom left): closest or
    bilinear between texel centres, with the extension of mode (shaders.OPS' IMAGE)."""
    desc = sh.img_desc[index]
    ext = (mode >> 1) & 3
    if ext == 2 and (x < 0.0 or y < 0.0 or x > 1.0 or y > 1.0):
        return wp.vec4(0.0, 0.0, 0.0, 0.0)
    w = float(desc[1])
    h = float(desc[2])
    if (mode & 1) != 0:
        return texel(sh, desc, int(wp.floor(x * w)), int(wp.floor(y * h)), ext)
    fx = x * w - 0.5
    fy = y * h - 0.5
    x0 = wp.floor(fx)
    y0 = wp.floor(fy)
    tx = fx - x0
    ty = fy - y0
    ix = int(x0)
    iy = int(y0)
    return ((texel(sh, desc, ix, iy, ext) * (1.0 - tx) + texel(sh, desc, ix + 1, iy, ext) * tx) * (1.0 - ty)
            + (texel(sh, desc, ix, iy + 1, ext) * (1.0 - tx) + texel(sh, desc, ix + 1, iy + 1, ext) * tx) * ty)


@wp.func
def v3(r: Registers, k: int):
    return wp.vec3(r[k, 0], r[k, 1], r[k, 2])


@wp.struct
class Hit:
    """A camera ray's hit as a material program reads it (docs/math.md 15): where, facing which
    way, and its texture coordinates; dx and dy are the pixel's footprint on the surface (zero
    unless the program has a Bump node), along which its Bump heights are offset."""

    p: wp.vec3  # the world point
    n: wp.vec3  # the world shading normal, facing the ray
    wi: wp.vec3  # the unit direction back to the viewer
    obj: wp.vec3  # the point in the object's space (its Object coordinates)
    to_obj: wp.mat33  # world vectors -> object space
    tex_lo: wp.vec3  # the texture space: Generated = (Object - tex_lo) * tex_inv
    tex_inv: wp.vec3
    nrm: wp.vec3  # the normal in object space
    uv: wp.vec3
    uv_dx: wp.vec3  # the UV at p + dx and p + dy (in between: linear)
    uv_dy: wp.vec3
    dx: wp.vec3
    dy: wp.vec3
    window: wp.vec3  # the sample's place in the image (Window), for a panoramic camera


@wp.func
def texcoord(hit: Hit, cam: CameraData, mode: int, offset: int, width: float):
    """Texture coordinate `mode` (shaders.TEXCOORDS) at the hit, or with offset 1 or 2 at p +
    width dx or p + width dy (a Bump node's neighbours, `width` its filter width), as Cycles'
    svm_node_tex_coord (and _bump_dx, _dy)."""
    dp = wp.vec3(0.0, 0.0, 0.0)
    if offset == 1:
        dp = hit.dx * width
    elif offset == 2:
        dp = hit.dy * width
    res = hit.n
    if mode == 0:
        res = wp.cw_mul(hit.obj + hit.to_obj * dp - hit.tex_lo, hit.tex_inv)
    elif mode == 1:
        res = hit.obj + hit.to_obj * dp
    elif mode == 2:
        res = hit.nrm
    elif mode == 3:
        res = hit.uv
        if offset == 1:
            res = hit.uv + (hit.uv_dx - hit.uv) * width
        elif offset == 2:
            res = hit.uv + (hit.uv_dy - hit.uv) * width
    elif mode == 4:  # Cycles' camera space: Blender's view space with its Z turned forward
        c = wp.transform_point(cam.view, hit.p + dp)
        res = wp.vec3(c[0], c[1], -c[2])
    elif mode == 5:  # the image's [0, 1]^2, from its bottom left
        res = hit.window
        if cam.pano < 0:
            q = cam.proj * (cam.view * wp.vec4(hit.p[0] + dp[0], hit.p[1] + dp[1], hit.p[2] + dp[2], 1.0))
            if q[3] != 0.0:
                res = wp.vec3(0.5 + 0.5 * q[0] / q[3], 0.5 + 0.5 * q[1] / q[3], 0.0)
    elif mode == 6:  # the view reflected about the normal, in the world
        res = hit.n * (2.0 * wp.dot(hit.n, hit.wi)) - hit.wi
    elif mode == 7:
        res = hit.p + dp
    elif mode == 9:
        res = hit.wi
    return res


@wp.func
def bump(hit: Hit, heights: wp.vec4, opt: wp.vec4, normal_in: wp.vec3, invert: int):
    """Cycles' svm_node_set_bump: the normal perturbed by the surface gradient of the heights
    (centre, at p + filter width dx, at p + filter width dy); opt (strength, distance, filter
    width)."""
    rx = wp.cross(hit.dy, normal_in)
    ry = wp.cross(normal_in, hit.dx)
    det = wp.dot(hit.dx, rx)
    surfgrad = rx * (heights[1] - heights[0]) + ry * (heights[2] - heights[0])
    scale = opt[1]
    if invert != 0:
        scale = -scale
    strength = wp.max(opt[0], 0.0)
    sign = float(1.0)
    if det < 0.0:
        sign = -1.0
    elif det == 0.0:
        sign = 0.0
    out = normal_in * (opt[2] * wp.abs(det)) - surfgrad * (scale * sign)
    if wp.length(out) == 0.0:
        return normal_in
    return wp.normalize(wp.normalize(out) * strength + normal_in * (1.0 - strength))


@wp.func
def run_program(sh: ShadeData, cam: CameraData, prog: int, base: wp.vec3, surface: wp.vec3, hit: Hit):
    """(base colour, (roughness, metallic, reflectance), emission, shading normal, weight,
    transparency) of material program `prog` at the hit; base and surface are the outputs' values
    before the program (the material's own), the normal the hit's unless the program sets it
    (NORMAL). The shading counts `weight` times (the closures' opacity), and the light from behind
    passes `transparency` of itself (OUT_ALPHA's x and y; 1 and 0 unless the program sets them)."""
    r = Registers()
    r[0] = wp.vec4(base[0], base[1], base[2], 0.0)
    r[1] = wp.vec4(surface[0], surface[1], surface[2], 0.0)
    r[3] = wp.vec4(1.0, 0.0, 0.0, 0.0)  # opaque: the closures' weight 1, nothing let through
    shading_normal = hit.n
    rng = sh.prog_range[prog]
    for i in range(rng[0], rng[0] + rng[1]):
        ca = sh.prog_code_a[i]
        cb = sh.prog_code_b[i]
        par = sh.prog_par[i]
        op = ca[0]
        out = ca[1]
        ia = wp.max(ca[2], 0)
        ib = wp.max(ca[3], 0)
        ic = wp.max(cb[0], 0)
        idd = wp.max(cb[1], 0)
        mode = cb[2]
        res = wp.vec3(0.0, 0.0, 0.0)
        whole = wp.vec4(0.0, 0.0, 0.0, 0.0)
        four = int(0)  # 1: the op wrote all four floats (whole)
        if op == 0:
            whole = par
            four = 1
        elif op == 17:
            whole = wp.vec4(r[ia, 0], r[ib, 0], r[ic, 0], r[idd, 0])
            four = 1
        elif op == 18:
            whole = r[ia]
            four = 1
        elif op == 1:
            res = texcoord(hit, cam, mode, int(par[0]), par[1])
        elif op == 2:
            res = mapping(v3(r, ia), v3(r, ib), v3(r, ic), v3(r, idd), mode)
        elif op == 3:
            f = checker(v3(r, ia) * r[idd, 0])
            if mode == 0:
                res = wp.where(f == 1.0, v3(r, ib), v3(r, ic))
            else:
                res = wp.vec3(f, f, f)
        elif op == 4:
            f = gradient(v3(r, ia), mode)
            res = wp.vec3(f, f, f)
        elif op == 5:
            res = noise_texture(r[ia], r[ib], r[ic], mode)
        elif op == 6:
            f = math_op(mode, r[ia, 0], r[ib, 0], r[ic, 0])
            if par[0] > 0.0:
                f = wp.clamp(f, 0.0, 1.0)
            res = wp.vec3(f, f, f)
        elif op == 7:
            t = r[ia, 0]
            if par[0] > 0.0:
                t = wp.clamp(t, 0.0, 1.0)
            res = blend(mode, t, v3(r, ib), v3(r, ic))
            if par[1] > 0.0:
                res = wp.vec3(wp.clamp(res[0], 0.0, 1.0), wp.clamp(res[1], 0.0, 1.0), wp.clamp(res[2], 0.0, 1.0))
        elif op == 8:  # Cycles' rgb_ramp_lookup over the baked table, not extrapolated
            rows = int(par[1])
            f = wp.clamp(r[ia, 0], 0.0, 1.0) * float(rows - 1)
            k = wp.clamp(int(f), 0, rows - 1)
            t = f - float(k)
            row = sh.prog_table[int(par[0]) + k]
            if par[2] > 0.0 and t > 0.0:
                row = row * (1.0 - t) + sh.prog_table[int(par[0]) + wp.min(k + 1, rows - 1)] * t
            res = wp.vec3(row[0], row[1], row[2])
        elif op == 9:
            col = v3(r, ib)
            res = col * (1.0 - r[ia, 0]) + (wp.vec3(1.0, 1.0, 1.0) - col) * r[ia, 0]
        elif op == 10:
            f = r[ia, wp.clamp(mode, 0, 2)]
            res = wp.vec3(f, f, f)
        elif op == 11:
            res = wp.vec3(r[ia, 0], r[ib, 0], r[ic, 0])
        elif op == 12:
            res = vmath(mode, v3(r, ia), v3(r, ib), v3(r, ic))
        elif op == 13:
            f = 0.2126 * r[ia, 0] + 0.7152 * r[ia, 1] + 0.0722 * r[ia, 2]
            res = wp.vec3(f, f, f)
        elif op == 14:
            f = (r[ia, 0] + r[ia, 1] + r[ia, 2]) / 3.0
            res = wp.vec3(f, f, f)
        elif op == 15:
            gain = 1.0 + r[ic, 0]
            lift = r[ib, 0] - r[ic, 0] * 0.5
            bc = v3(r, ia) * gain + wp.vec3(lift, lift, lift)
            res = wp.vec3(wp.max(bc[0], 0.0), wp.max(bc[1], 0.0), wp.max(bc[2], 0.0))
        elif op == 19:
            tex = image_lookup(sh, int(par[0]), r[ia, 0], r[ia, 1], mode)
            if (mode & 8) != 0:
                res = wp.vec3(tex[3], tex[3], tex[3])
            else:
                res = wp.vec3(tex[0], tex[1], tex[2])
        elif op == 20:
            f = wave(v3(r, ia) * r[ib, 0], mode, r[ib], r[ic])
            res = wp.vec3(f, f, f)
        elif op == 21:
            res = magic(v3(r, ia), r[ib, 0], mode, r[ic, 0])
        elif op == 22:
            res = voronoi(v3(r, ia), r[ib], r[ic], mode)
        elif op == 23:
            res = brick(v3(r, ia), r[ib], r[ic], mode)
        elif op == 16:
            src = v3(r, ia)
            hsv = rgb_to_hsv(src)
            h = hsv[0] + r[ib, 0] + 0.5
            hsv = wp.vec3(h - wp.floor(h), wp.clamp(hsv[1] * r[ib, 1], 0.0, 1.0), hsv[2] * r[ib, 2])
            mixed = hsv_to_rgb(hsv) * r[ic, 0] + src * (1.0 - r[ic, 0])
            res = wp.vec3(wp.max(mixed[0], 0.0), wp.max(mixed[1], 0.0), wp.max(mixed[2], 0.0))
        elif op == 24:
            nin = hit.n
            if cb[0] >= 0:
                nin = wp.normalize(v3(r, ic))
            res = bump(hit, r[ia], r[ib], nin, mode)
        elif op == 25:
            res = v3(r, ia)
            if wp.length(res) > 0.0:
                res = wp.normalize(res)
                shading_normal = res
        if four == 0:
            whole = wp.vec4(res[0], res[1], res[2], 0.0)
        r[out] = whole
    # a base colour below zero is black, as Cycles' Principled BSDF clamps it
    return (wp.max(v3(r, 0), wp.vec3(0.0, 0.0, 0.0)), v3(r, 1), v3(r, 2), shading_normal, wp.max(r[3, 0], 0.0),
            wp.clamp(r[3, 1], 0.0, 1.0))


@wp.func
def blob_uv(sd: SceneData, sh: ShadeData, owner: int, obj: wp.vec3):
    """A blob's parametric UV at object-space point obj: a point blob's longitude and latitude
    (0 at the south pole, 1 at the north) around its centre; a line blob's arc length along its
    skeleton (as a fraction) and its angle around the nearest segment, in the blob's own space."""
    m = sh.obj_to_local[owner]
    span = sd.obj_seg[owner]
    best = float(3.0e38)
    u = float(0.0)
    foot = wp.vec3(0.0, 0.0, 0.0)
    axis = wp.vec3(0.0, 0.0, 1.0)
    for k in range(span[0], span[0] + span[1]):
        a = wp.transform_point(m, sd.seg_a[k])
        dd = sd.seg_d[k]
        e = wp.transform_vector(m, wp.vec3(dd[0], dd[1], dd[2]))
        len2 = wp.dot(e, e)
        t = float(0.0)
        if len2 > 0.0:
            t = wp.clamp(wp.dot(obj - a, e) / len2, 0.0, 1.0)
        q = a + e * t
        dist = wp.length(obj - q)
        if dist < best:
            best = dist
            arc = sh.seg_arc[k]
            u = arc[0] + arc[1] * t
            foot = q
            if len2 > 0.0:
                axis = e / wp.sqrt(len2)
    rel = obj - foot
    if span[1] == 1 and wp.length(sd.seg_d[span[0]]) == 0.0:  # a point: longitude and latitude
        r = wp.length(rel)
        lat = float(0.5)
        if r > 0.0:
            lat = 1.0 - wp.acos(wp.clamp(rel[2] / r, -1.0, 1.0)) / 3.141592653589793
        return wp.vec3(wp.atan2(rel[1], rel[0]) / TWO_PI + 0.5, lat, 0.0)
    ref = wp.vec3(0.0, 0.0, 1.0)
    if wp.abs(axis[2]) > 0.9:
        ref = wp.vec3(1.0, 0.0, 0.0)
    e1 = wp.normalize(wp.cross(axis, ref))
    e2 = wp.cross(axis, e1)
    return wp.vec3(u, wp.atan2(wp.dot(rel, e2), wp.dot(rel, e1)) / TWO_PI + 0.5, 0.0)


@wp.func
def make_orthonormals(n: wp.vec3):
    """Two unit tangents a, b with (a, b, n) right-handed, as Cycles' make_orthonormals."""
    a = wp.vec3(n[2] - n[1], n[0] - n[2], n[1] - n[0])
    if n[0] == n[1] and n[0] == n[2]:
        a = wp.vec3(n[2] - n[1], n[0] + n[2], -n[1] - n[0])
    a = wp.normalize(a)
    return a, wp.cross(n, a)


@wp.func
def view_point(cam: CameraData, x: float, y: float):
    """Image point (x, y) on the camera's view plane at distance 1 (view space), through the
    inverse projection (a perspective or orthographic camera)."""
    q = cam.inv_proj * wp.vec4(2.0 * x / float(cam.image_width) - 1.0, 1.0 - 2.0 * y / float(cam.image_height),
                               -1.0, 1.0)
    return wp.vec3(q[0], q[1], q[2]) / q[3]


@wp.func
def pixel_footprint(cam: CameraData, px: int, py: int, t: float):
    """The size of one pixel on a surface t along pixel (px, py)'s ray: the spread of the rays to
    the neighbouring pixels (Cycles' compact ray differential, transferred to the hit). Kept
    small: it is inlined into the frame kernel (a panorama's: its angle over the image width)."""
    if cam.pano >= 0:
        angle = float(6.283185307179586)
        if cam.pano_fov > 0.0:
            angle = cam.pano_fov
        elif cam.pano_range[0] != 0.0:
            angle = wp.abs(cam.pano_range[0])
        return t * angle / float(cam.image_width)
    x = float(px) + 0.5
    y = float(py) + 0.5
    c = view_point(cam, x, y)
    cx = view_point(cam, x + 1.0, y)
    cy = view_point(cam, x, y + 1.0)
    if cam.is_ortho != 0:
        return 0.5 * (wp.length(cx - c) + wp.length(cy - c))
    d = wp.normalize(c)
    return 0.5 * t * (wp.length(wp.normalize(cx) - d) + wp.length(wp.normalize(cy) - d))


@wp.func
def blob_program(sh: ShadeData, owner: int):
    """Blob owner's material program, -1 for none (nothing more is read)."""
    prog = int(-1)
    if sh.textured != 0:
        prog = sh.obj_prog[owner]
    return prog


@wp.func
def mesh_program(sh: ShadeData, ms: MeshData, look: int):
    """A mesh look's material program, -1 for none."""
    prog = int(-1)
    if sh.textured != 0:
        prog = ms.look_prog[look]
    return prog


@wp.func
def program_footprint(sh: ShadeData, cam: CameraData, prog: int, px: int, py: int, t: float):
    """The pixel's footprint where program prog offsets its Bump heights by it, else 0."""
    fp = float(0.0)
    if (sh.prog_flags[prog] & BUMP_FLAG) != 0:
        fp = pixel_footprint(cam, px, py, t)
    return fp


@wp.func
def surface_hit(p: wp.vec3, n: wp.vec3, ng: wp.vec3, wi: wp.vec3, to_local: wp.mat44, nrm: wp.mat33,
                tex_lo: wp.vec3, tex_inv: wp.vec3, fp: float, window: wp.vec3):
    """The Hit of a surface at p (shading normal n, geometric ng) of an object whose space
    to_local maps to, the footprint fp along ng's tangents (Cycles' differential_from_compact)."""
    hit = Hit()
    hit.p = p
    hit.n = n
    hit.wi = wi
    hit.obj = wp.transform_point(to_local, p)
    hit.to_obj = wp.mat33(to_local[0, 0], to_local[0, 1], to_local[0, 2], to_local[1, 0], to_local[1, 1],
                          to_local[1, 2], to_local[2, 0], to_local[2, 1], to_local[2, 2])
    hit.tex_lo = tex_lo
    hit.tex_inv = tex_inv
    hit.nrm = wp.normalize(nrm * n)
    hit.window = window
    tx, ty = make_orthonormals(ng)
    hit.dx = tx * fp
    hit.dy = ty * fp
    return hit


@wp.func
def blob_hit(sd: SceneData, sh: ShadeData, owner: int, p: wp.vec3, n: wp.vec3, wi: wp.vec3, fp: float,
             window: wp.vec3):
    """The Hit of blob owner's surface at p (normal n): its Object coordinates its own space (the
    texture moves with it), its UV parametric (blob_uv), also at the footprint's neighbours."""
    hit = surface_hit(p, n, n, wi, sh.obj_to_local[owner], sh.obj_nrm[owner], sh.obj_tex_lo[owner],
                      sh.obj_tex_inv[owner], fp, window)
    hit.uv = blob_uv(sd, sh, owner, hit.obj)
    hit.uv_dx = hit.uv
    hit.uv_dy = hit.uv
    if fp > 0.0:
        hit.uv_dx = blob_uv(sd, sh, owner, hit.obj + hit.to_obj * hit.dx)
        hit.uv_dy = blob_uv(sd, sh, owner, hit.obj + hit.to_obj * hit.dy)
    return hit


@wp.func
def corner_uv(ms: MeshData, inst: int, face: int, u: float, v: float):
    """Instance inst's triangle face's corner UVs interpolated at Warp's barycentrics (u, v): the
    point u a + v b + (1 - u - v) c."""
    k = 3 * (ms.inst_tri[inst] + face)
    uv2 = ms.corner_uv[k] * u + ms.corner_uv[k + 1] * v + ms.corner_uv[k + 2] * (1.0 - u - v)
    return wp.vec3(uv2[0], uv2[1], 0.0)


@wp.func
def triangle_uv(ms: MeshData, inst: int, face: int, q: wp.vec3):
    """The UV of instance inst's triangle face at the mesh-space point q (projected onto its
    plane): the corners' UVs at q's barycentrics."""
    mesh = ms.inst_mesh[inst]
    a = wp.mesh_eval_position(mesh, face, 1.0, 0.0)
    b = wp.mesh_eval_position(mesh, face, 0.0, 1.0)
    c = wp.mesh_eval_position(mesh, face, 0.0, 0.0)
    e1 = a - c
    e2 = b - c
    w = q - c
    d11 = wp.dot(e1, e1)
    d12 = wp.dot(e1, e2)
    d22 = wp.dot(e2, e2)
    det = d11 * d22 - d12 * d12
    u = float(0.0)
    v = float(0.0)
    if det != 0.0:
        u = (d22 * wp.dot(w, e1) - d12 * wp.dot(w, e2)) / det
        v = (d11 * wp.dot(w, e2) - d12 * wp.dot(w, e1)) / det
    return corner_uv(ms, inst, face, u, v)


@wp.func
def mesh_hit_coordinates(ms: MeshData, inst: int, face: int, u: float, v: float, p: wp.vec3, n: wp.vec3,
                         ng: wp.vec3, wi: wp.vec3, fp: float, window: wp.vec3):
    """The Hit of a mesh (instance inst, triangle face at barycentrics u, v): Object and
    Generated in the mesh's space, the corners' UVs interpolated (and at the footprint's
    neighbours)."""
    hit = surface_hit(p, n, ng, wi, ms.inst_to_local[inst], ms.inst_nrm[inst], ms.inst_tex_lo[inst],
                      ms.inst_tex_inv[inst], fp, window)
    hit.uv = corner_uv(ms, inst, face, u, v)
    hit.uv_dx = hit.uv
    hit.uv_dy = hit.uv
    if fp > 0.0:
        hit.uv_dx = triangle_uv(ms, inst, face, hit.obj + hit.to_obj * hit.dx)
        hit.uv_dy = triangle_uv(ms, inst, face, hit.obj + hit.to_obj * hit.dy)
    return hit


@wp.func
def run_blob_program(sd: SceneData, sh: ShadeData, cam: CameraData, prog: int, owner: int, p: wp.vec3, n: wp.vec3,
                     wi: wp.vec3, fp: float, window: wp.vec3, base: wp.vec3, surface: wp.vec3):
    """run_program at blob owner's hit (blob_hit). The Hit lives in here, so that a frame
    without textures carries none of it."""
    return run_program(sh, cam, prog, base, surface, blob_hit(sd, sh, owner, p, n, wi, fp, window))


@wp.func
def run_mesh_program(ms: MeshData, sh: ShadeData, cam: CameraData, prog: int, inst: int, face: int, u: float,
                     v: float, p: wp.vec3, n: wp.vec3, ng: wp.vec3, wi: wp.vec3, fp: float, window: wp.vec3,
                     base: wp.vec3, surface: wp.vec3):
    """run_program at a mesh hit (mesh_hit_coordinates)."""
    return run_program(sh, cam, prog, base, surface, mesh_hit_coordinates(ms, inst, face, u, v, p, n, ng, wi, fp,
                                                                           window))
