"""The simulation's Warp kernels (docs/math.md section 13): skeleton points in the world, contact
forces between blobs and with the ground, and semi-implicit Euler steps of the bodies."""

import warp as wp

wp.set_module_options({"enable_backward": False})

ACTIVE = wp.constant(2)  # bodies.BODY_KINDS' index of ACTIVE
PASSIVE = wp.constant(1)
SEG_FOLLOWS = wp.constant(1)  # seg_flags: the segment's first point is its predecessor's last (a joint)


@wp.struct
class Bodies:
    x: wp.array(dtype=wp.vec3)  # centre of mass
    q: wp.array(dtype=wp.quat)  # rotation from the first frame's pose
    v: wp.array(dtype=wp.vec3)
    w: wp.array(dtype=wp.vec3)  # angular velocity (world)
    inv_mass: wp.array(dtype=float)  # 0 for passive bodies
    mass: wp.array(dtype=float)
    inertia: wp.array(dtype=wp.mat33)  # about the centre, in the first frame's axes
    kind: wp.array(dtype=int)
    restitution: wp.array(dtype=float)
    friction: wp.array(dtype=float)
    slope: wp.array(dtype=float)  # |f'(rho)|: the field's slope at the surface (the model's stiffness)
    rho: wp.array(dtype=float)
    jiggle: wp.array(dtype=wp.vec2)  # angular frequency (rad/s, 0: none) and damping ratio
    target_x: wp.array(dtype=wp.vec3)  # passive and jiggling bodies: the keyed pose and its velocity
    target_q: wp.array(dtype=wp.quat)
    target_v: wp.array(dtype=wp.vec3)
    target_w: wp.array(dtype=wp.vec3)
    force: wp.array(dtype=wp.vec3)
    torque: wp.array(dtype=wp.vec3)


@wp.struct
class Contact:
    young: float  # the scene's contact stiffness E (N per square unit)
    ground: int  # 1: a ground plane
    ground_z: float
    ground_restitution: float
    ground_friction: float
    gravity: wp.vec3
    linear_damping: float  # the share of the speed lost per second
    angular_damping: float


@wp.kernel
def world_points_kernel(b: Bodies, owner: wp.array(dtype=int), local: wp.array(dtype=wp.vec3),
                        out: wp.array(dtype=wp.vec3)):
    k = wp.tid()
    i = owner[k]
    out[k] = b.x[i] + wp.quat_rotate(b.q[i], local[k])


@wp.func
def segment_closest(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3):
    """(s, t): the parameters of the closest points of segments p1 q1 and p2 q2 (Ericson 5.1.9,
    zero-length segments included)."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    eps = float(1.0e-12)
    s = float(0.0)
    t = float(0.0)
    if a <= eps and e <= eps:
        return s, t
    if a <= eps:
        t = wp.clamp(f / e, 0.0, 1.0)
        return s, t
    c = wp.dot(d1, r)
    if e <= eps:
        s = wp.clamp(-c / a, 0.0, 1.0)
        return s, t
    bb = wp.dot(d1, d2)
    den = a * e - bb * bb
    if den > eps * a * e:
        s = wp.clamp((bb * f - c * e) / den, 0.0, 1.0)
    t = (bb * s + f) / e
    if t < 0.0:
        t = 0.0
        s = wp.clamp(-c / a, 0.0, 1.0)
    elif t > 1.0:
        t = 1.0
        s = wp.clamp((bb - c) / a, 0.0, 1.0)
    return s, t


@wp.func
def damping_ratio(restitution: float):
    """The spring-dashpot's damping ratio whose coefficient of restitution is `restitution`."""
    e = wp.clamp(restitution, 1.0e-6, 1.0)
    ln = wp.log(e)
    return -ln / wp.sqrt(3.14159265 * 3.14159265 + ln * ln)


@wp.func
def contact_force(n: wp.vec3, pen: float, stiffness: float, m_eff: float, restitution: float, friction: float,
                  v_rel: wp.vec3):
    """The force on the second body of a contact of depth pen along n (from the first to the
    second): the spring K pen, a dashpot for the restitution, and Coulomb friction against the
    sliding velocity (viscous below sliding)."""
    vn = wp.dot(v_rel, n)
    crit = 2.0 * wp.sqrt(stiffness * m_eff)
    fn = stiffness * pen - damping_ratio(restitution) * crit * vn
    vt = v_rel - n * vn
    speed = wp.length(vt)
    ft = wp.vec3(0.0, 0.0, 0.0)
    if speed > 1.0e-9 and fn > 0.0:
        ft = vt * (-wp.min(friction * fn, crit * speed) / speed)
    return n * fn + ft


@wp.func
def point_velocity(b: Bodies, i: int, c: wp.vec3):
    return b.v[i] + wp.cross(b.w[i], c - b.x[i])


@wp.kernel
def pair_contacts_kernel(b: Bodies, cs: Contact, pts: wp.array(dtype=wp.vec3), radius: wp.array(dtype=float),
                         seg: wp.array(dtype=wp.vec2i), seg_owner: wp.array(dtype=int),
                         seg_flags: wp.array(dtype=int), pairs: wp.array(dtype=wp.vec2i)):
    """One candidate segment pair: the contact of the two undeformed surfaces (a joint of two
    segments is counted once, by the segment it ends)."""
    pr = pairs[wp.tid()]
    sa = pr[0]
    sb = pr[1]
    ea = seg[sa]
    eb = seg[sb]
    s, t = segment_closest(pts[ea[0]], pts[ea[1]], pts[eb[0]], pts[eb[1]])
    if s == 0.0 and (seg_flags[sa] & SEG_FOLLOWS) != 0:
        return
    if t == 0.0 and (seg_flags[sb] & SEG_FOLLOWS) != 0:
        return
    pa = pts[ea[0]] + (pts[ea[1]] - pts[ea[0]]) * s
    pb = pts[eb[0]] + (pts[eb[1]] - pts[eb[0]]) * t
    ra = radius[ea[0]] + (radius[ea[1]] - radius[ea[0]]) * s
    rb = radius[eb[0]] + (radius[eb[1]] - radius[eb[0]]) * t
    i = seg_owner[sa]
    j = seg_owner[sb]
    d = pb - pa
    dist = wp.length(d)
    pen = ra + rb - dist
    if pen <= 0.0:
        return
    n = wp.vec3(0.0, 0.0, 1.0)
    if dist > 1.0e-9:
        n = d / dist
    elif wp.length(b.x[j] - b.x[i]) > 1.0e-9:
        n = wp.normalize(b.x[j] - b.x[i])
    c = pa + n * (ra - 0.5 * pen)  # the middle of the overlap
    si = b.slope[i]
    sj = b.slope[j]
    k_eff = si * sj / (si + sj)
    r_eff = b.rho[i] * b.rho[j] / (b.rho[i] + b.rho[j])
    stiffness = cs.young * k_eff * r_eff * r_eff
    m_eff = 1.0 / (b.inv_mass[i] + b.inv_mass[j])
    restitution = wp.sqrt(b.restitution[i] * b.restitution[j])
    friction = wp.sqrt(b.friction[i] * b.friction[j])
    v_rel = point_velocity(b, j, c) - point_velocity(b, i, c)
    f = contact_force(n, pen, stiffness, m_eff, restitution, friction, v_rel)
    wp.atomic_add(b.force, j, f)
    wp.atomic_add(b.force, i, -f)
    wp.atomic_add(b.torque, j, wp.cross(c - b.x[j], f))
    wp.atomic_add(b.torque, i, wp.cross(c - b.x[i], -f))


@wp.func
def rotation_vector(q: wp.quat):
    """The axis times the angle of a rotation (the shorter way round)."""
    if q[3] < 0.0:
        q = wp.quat(-q[0], -q[1], -q[2], -q[3])
    s = wp.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    if s < 1.0e-9:
        return wp.vec3(2.0 * q[0], 2.0 * q[1], 2.0 * q[2])
    angle = 2.0 * wp.atan2(s, q[3])
    return wp.vec3(q[0], q[1], q[2]) * (angle / s)


@wp.func
def ground_force(b: Bodies, cs: Contact, i: int, p: wp.vec3, r: float):
    """(force, torque) of the ground plane z = ground_z (a passive collider) on body i at one of
    its skeleton points p of radius r: the lowest point of a ball or a chain of capsules is at one
    of its skeleton's points."""
    pen = cs.ground_z + r - p[2]
    if pen <= 0.0:
        return wp.vec3(0.0, 0.0, 0.0), wp.vec3(0.0, 0.0, 0.0)
    n = wp.vec3(0.0, 0.0, 1.0)
    c = p - n * (r - 0.5 * pen)
    stiffness = cs.young * b.slope[i] * b.rho[i] * b.rho[i]
    restitution = wp.sqrt(b.restitution[i] * cs.ground_restitution)
    friction = wp.sqrt(b.friction[i] * cs.ground_friction)
    f = contact_force(n, pen, stiffness, b.mass[i], restitution, friction, point_velocity(b, i, c))
    return f, wp.cross(c - b.x[i], f)


@wp.struct
class Keyed:
    """The keyed poses of this frame (a) and the next (b), for passive and jiggling bodies."""

    on: int
    fps: float
    xa: wp.array(dtype=wp.vec3)
    qa: wp.array(dtype=wp.quat)
    xb: wp.array(dtype=wp.vec3)
    qb: wp.array(dtype=wp.quat)


@wp.kernel
def step_kernel(b: Bodies, cs: Contact, key: Keyed, alpha: float, dt: float, point_first: wp.array(dtype=int),
                point_count: wp.array(dtype=int), local: wp.array(dtype=wp.vec3), radius: wp.array(dtype=float),
                pts: wp.array(dtype=wp.vec3)):
    """One body's step: its keyed pose at the step's end, the ground's forces on its points, then
    semi-implicit Euler (velocities from the forces, then positions from the new velocities) or,
    for a passive body, its keyed pose; and its skeleton points in the world for the next step's
    contacts. Clears the forces."""
    i = wp.tid()
    if key.on != 0:
        a = key.qa[i]
        c = key.qb[i]
        if wp.dot(a, c) < 0.0:
            c = wp.quat(-c[0], -c[1], -c[2], -c[3])
        al = alpha  # where in the frame the step ends
        b.target_x[i] = key.xa[i] + (key.xb[i] - key.xa[i]) * al
        b.target_q[i] = wp.normalize(wp.quat(a[0] + (c[0] - a[0]) * al, a[1] + (c[1] - a[1]) * al,
                                             a[2] + (c[2] - a[2]) * al, a[3] + (c[3] - a[3]) * al))
        b.target_v[i] = (key.xb[i] - key.xa[i]) * key.fps
        b.target_w[i] = rotation_vector(c * wp.quat_inverse(a)) * key.fps
    f = b.force[i]
    tau = b.torque[i]
    b.force[i] = wp.vec3(0.0, 0.0, 0.0)
    b.torque[i] = wp.vec3(0.0, 0.0, 0.0)
    first = point_first[i]
    count = point_count[i]
    if b.kind[i] == ACTIVE:
        if cs.ground != 0:
            for k in range(first, first + count):
                gf, gt = ground_force(b, cs, i, pts[k], radius[k])
                f += gf
                tau += gt
        m = b.mass[i]
        rot = wp.quat_to_matrix(b.q[i])
        inertia = rot * b.inertia[i] * wp.transpose(rot)
        jig = b.jiggle[i]
        if jig[0] > 0.0:  # a spring-damper to the keyed pose, instead of gravity
            omega = jig[0]
            zeta = jig[1]
            f += m * (omega * omega * (b.target_x[i] - b.x[i]) - 2.0 * zeta * omega * (b.v[i] - b.target_v[i]))
            err = rotation_vector(b.target_q[i] * wp.quat_inverse(b.q[i]))
            tau += inertia * (omega * omega * err - 2.0 * zeta * omega * (b.w[i] - b.target_w[i]))
        else:
            f += cs.gravity * m
        v = (b.v[i] + f * (dt / m)) * wp.pow(1.0 - cs.linear_damping, dt)
        w = b.w[i]
        w = (w + wp.inverse(inertia) * (tau - wp.cross(w, inertia * w)) * dt) * wp.pow(1.0 - cs.angular_damping, dt)
        b.v[i] = v
        b.w[i] = w
        b.x[i] = b.x[i] + v * dt
        q = b.q[i]
        dq = wp.quat(w[0], w[1], w[2], 0.0) * q
        b.q[i] = wp.normalize(wp.quat(q[0] + 0.5 * dt * dq[0], q[1] + 0.5 * dt * dq[1], q[2] + 0.5 * dt * dq[2],
                                      q[3] + 0.5 * dt * dq[3]))
    elif b.kind[i] == PASSIVE:
        b.x[i] = b.target_x[i]
        b.q[i] = b.target_q[i]
        b.v[i] = b.target_v[i]
        b.w[i] = b.target_w[i]
    x = b.x[i]
    q = b.q[i]
    for k in range(first, first + count):
        pts[k] = x + wp.quat_rotate(q, local[k])
