"""The scene's meshes in the frame kernel (docs/math.md 14): the nearest triangle along a ray
through the instances' BVH and each mesh's own, any triangle for shadow rays, and a hit's
shading normal as Blender has it."""

import warp as wp

from .data import MESH_NO_SHADOW, MODULE_OPTIONS, MeshData

wp.set_module_options(MODULE_OPTIONS)


@wp.func
def trace_meshes(ms: MeshData, o: wp.vec3, d: wp.vec3, t0: float, t1: float, skip: int):
    """(t, instance, face, u, v) of the nearest triangle along o + t d with t0 < t < t1 of the
    instances whose flags have none of `skip`'s bits; instance -1 (and t = t1) where none is."""
    best = t1
    inst = int(-1)
    face = int(0)
    bu = float(0.0)
    bv = float(0.0)
    if ms.count == 0 or t1 <= t0:
        return best, inst, face, bu, bv
    start = o + d * t0  # each mesh is asked from the ray's start: nothing before it counts
    span = t1 - t0
    query = wp.bvh_query_ray(ms.tlas, start, d)
    i = int(0)
    while wp.bvh_query_next(query, i, span):
        if (ms.inst_flags[i] & skip) != 0:
            continue
        m = ms.inst_to_local[i]
        # an affine map keeps the ray's parameter: start + t d in the world is m start + t m d
        hit = wp.mesh_query_ray(ms.inst_mesh[i], wp.transform_point(m, start), wp.transform_vector(m, d), span)
        if hit.result and hit.t > 0.0:
            span = hit.t
            inst = i
            face = hit.face
            bu = hit.u
            bv = hit.v
    if inst >= 0:
        best = t0 + span
    return best, inst, face, bu, bv


@wp.func
def meshes_occlude(ms: MeshData, o: wp.vec3, d: wp.vec3, t1: float):
    """Whether a triangle of a shadow-casting instance lies along o + t d, 0 < t < t1."""
    if ms.count == 0:
        return False
    query = wp.bvh_query_ray(ms.tlas, o, d)
    i = int(0)
    while wp.bvh_query_next(query, i, t1):
        if (ms.inst_flags[i] & MESH_NO_SHADOW) != 0:
            continue
        m = ms.inst_to_local[i]
        if wp.mesh_query_ray_anyhit(ms.inst_mesh[i], wp.transform_point(m, o), wp.transform_vector(m, d), t1):
            return True
    return False


@wp.func
def mesh_hit(ms: MeshData, inst: int, face: int, u: float, v: float, d: wp.vec3):
    """(shading normal, geometric normal) at a hit of instance inst's triangle face, both unit
    and in the world, turned towards the ray's side as Cycles turns a back face's: the corner
    normals interpolated where the triangle is smooth, the triangle's own where it is flat."""
    mesh = ms.inst_mesh[inst]
    a = wp.mesh_eval_position(mesh, face, 1.0, 0.0)
    b = wp.mesh_eval_position(mesh, face, 0.0, 1.0)
    c = wp.mesh_eval_position(mesh, face, 0.0, 0.0)
    nm = ms.inst_normal[inst]
    ng = wp.normalize(nm * wp.cross(b - a, c - a))
    n = ng
    k = ms.inst_tri[inst] + face
    if ms.tri_smooth[k] != 0:
        # Warp's barycentrics: the point is u a + v b + (1 - u - v) c
        s = (ms.corner_normal[3 * k] * u + ms.corner_normal[3 * k + 1] * v
             + ms.corner_normal[3 * k + 2] * (1.0 - u - v))
        s = nm * s
        if wp.length(s) > 1.0e-20:
            n = wp.normalize(s)
    if wp.dot(ng, d) > 0.0:  # the back of the triangle: both normals face the ray, as Cycles' do
        ng = -ng
        n = -n
    return n, ng


@wp.func
def mesh_look(ms: MeshData, inst: int, face: int):
    """The look (a row of look_color and look_mat) of instance inst's triangle face: its
    material slot's, the last slot's past the instance's slots."""
    k = ms.inst_tri[inst] + face
    looks = ms.inst_look[inst]
    return looks[0] + wp.min(ms.tri_slot[k], looks[1] - 1)
