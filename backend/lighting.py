"""The scene's lights, world and materials as the lit frame kernel reads them
(kernels.data.ShadeData; docs/math.md 12): Blender's light units turned into what each light
sends, host side, once a frame."""

from __future__ import annotations

import math

import numpy as np

from .scene import LIGHT_TYPES, Light, ValidScene

SHADOW_EPS_TOL = 4.0  # a shadow ray starts this many bisection tolerances off the surface ...
SHADOW_EPS_EXTENT = 4e-6  # ... plus this much of the scene's extent (float32's spacing there)


def light_rows(light: Light) -> dict:
    """One light's row of ShadeData: kind, flags, position, axis, half extents, power, parameters."""
    m = np.asarray(light.matrix_world, np.float64)
    pos = m[:3, 3]
    z = m[:3, 2]
    nz = np.linalg.norm(z)
    axis = -z / nz if nz > 0 else np.array([0.0, 0.0, -1.0])
    color = np.asarray(light.color, np.float64) * light.energy
    u = np.zeros(3)
    v = np.zeros(3)
    par = np.zeros(4)
    if light.type in ("POINT", "SPOT"):
        power = color / (4.0 * math.pi)
        par[0] = light.radius
        par[1] = 1.0 if light.soft_falloff else 0.0
        if light.type == "SPOT":
            cos_half = math.cos(0.5 * light.spot_size)
            par[2] = cos_half
            par[3] = 1.0 / ((1.0 - cos_half) * light.spot_blend) if light.spot_blend > 0 and cos_half < 1 else 0.0
    elif light.type == "SUN":
        power = color
        par[0] = math.cos(0.5 * light.angle)
    else:
        round_shape = light.shape in ("DISK", "ELLIPSE")
        size_y = light.size_y if light.shape in ("RECTANGLE", "ELLIPSE") else light.size
        u = m[:3, 0] * (0.5 * light.size)
        v = m[:3, 1] * (0.5 * size_y)
        area = float(np.linalg.norm(np.cross(u, v))) * (math.pi if round_shape else 4.0)
        par[0] = 1.0 if round_shape else 0.0
        # radiance times area: power / pi (normalized: the power spread over the area), or
        # power / pi per square metre
        power = color / math.pi * (1.0 if light.normalize else area) if area > 0 else np.zeros(3)
    flags = (1 if light.cast_shadow else 0) | (2 if light.diffuse else 0) | (4 if light.specular else 0)
    return {"kind": LIGHT_TYPES.index(light.type), "flags": flags, "pos": pos, "axis": axis, "u": u, "v": v,
            "power": power, "par": par}


def reflectance(ior, specular):
    """The dielectric layer's reflectance at normal incidence: the IOR's ((n - 1) / (n + 1))^2
    scaled by 2 x Specular IOR Level, as the Principled BSDF scales it (at most 1)."""
    ior = np.asarray(ior, np.float64)
    return np.minimum(((ior - 1.0) / (ior + 1.0)) ** 2 * 2.0 * np.asarray(specular, np.float64), 1.0)


_brdf_table = None


def specular_albedo_table(samples: int = 48) -> np.ndarray:
    """(kernels.data.BRDF_TABLE^2, 2) float32: the directional albedo of the GGX layer (Smith's
    height-correlated masking-shadowing, alpha = roughness^2) as f0 scale + bias, with
    Schlick's Fresnel, at n.v and roughness each on BRDF_TABLE points of [0, 1] (n.v 0 taken
    at 0.001): the split-sum terms, integrated over samples^2 stratified half-vectors drawn from
    the GGX distribution. Computed once (some 20 ms)."""
    from .kernels.data import BRDF_TABLE

    global _brdf_table
    if _brdf_table is not None and samples == 48:
        return _brdf_table
    n = int(BRDF_TABLE)
    mu = np.linspace(0.0, 1.0, n)
    mu[0] = 1e-3
    g = (np.arange(samples) + 0.5) / samples
    u1, u2 = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    out = np.zeros((n, n, 2))
    for j, rough in enumerate(np.linspace(0.0, 1.0, n)):
        a2 = max(rough * rough, 1e-3) ** 2
        cos_h = 1.0 / np.sqrt(1.0 + a2 * u1 / (1.0 - u1))
        sin_h = np.sqrt(1.0 - cos_h * cos_h)
        h = np.stack([sin_h * np.cos(2 * np.pi * u2), sin_h * np.sin(2 * np.pi * u2), cos_h], axis=1)

        def smith(c, a2=a2):
            c2 = np.maximum(c * c, 1e-12)
            return 0.5 * (np.sqrt(1.0 + a2 * (1.0 - c2) / c2) - 1.0)

        for i, nv in enumerate(mu):
            v = np.array([math.sqrt(1.0 - nv * nv), 0.0, nv])
            vh = h @ v
            nl = 2.0 * vh * h[:, 2] - nv
            ok = (nl > 0) & (vh > 0)
            weight = np.where(ok, vh / (nv * cos_h) / (1.0 + smith(nv) + smith(np.clip(nl, 1e-6, 1.0))), 0.0)
            fresnel = (1.0 - np.clip(vh, 0.0, 1.0)) ** 5
            out[i, j] = (np.mean(weight * (1.0 - fresnel)), np.mean(weight * fresnel))
    table = out.reshape(n * n, 2).astype(np.float32)
    if samples == 48:
        _brdf_table = table
    return table


def shadow_eps(scene: ValidScene, tol: float) -> float:
    extent = float(np.abs(scene.points).max()) if len(scene.points) else 1.0
    return SHADOW_EPS_TOL * tol + SHADOW_EPS_EXTENT * extent


def shade_data(wp, device: str, scene: ValidScene | None, tol: float = 0.0):
    """ShadeData of a scene's lights, world and materials on `device`; None (or a studio scene):
    no lights (the studio kernel reads only the textured materials, `programs`)."""
    from .kernels import ShadeData

    sh = ShadeData()
    lit = scene is not None and scene.lit
    lights = [light_rows(li) for li in scene.lights] if lit else []
    n = max(len(lights), 1)

    def column(key, width, dtype):
        a = np.zeros((n, width) if width else n, dtype)
        for i, row in enumerate(lights):
            a[i] = row[key]
        return a

    sh.count = len(lights)
    sh.light_kind = wp.array(column("kind", 0, np.int32), dtype=int, device=device)
    sh.light_flags = wp.array(column("flags", 0, np.int32), dtype=int, device=device)
    for key, width, attr in (("pos", 3, "light_pos"), ("axis", 3, "light_axis"), ("u", 3, "light_u"),
                             ("v", 3, "light_v"), ("power", 3, "light_power"), ("par", 4, "light_par")):
        setattr(sh, attr, wp.array(column(key, width, np.float32), dtype=wp.vec4 if width == 4 else wp.vec3,
                                   device=device))
    sh.world = wp.vec3(*(scene.world.color if lit else (0.0, 0.0, 0.0)))
    sh.world_occlusion = int(bool(lit and scene.world.occlusion))
    sh.shadow_eps = float(shadow_eps(scene, tol)) if lit else 0.0
    mat = np.zeros((1, 3))
    if lit and scene.material is not None and len(scene.material):
        m = scene.material
        mat = np.column_stack([m[:, 0], m[:, 1], reflectance(m[:, 2], m[:, 3])])
    sh.obj_mat = wp.array(np.ascontiguousarray(mat, np.float32), dtype=wp.vec3, device=device)
    sh.brdf = wp.array(specular_albedo_table() if lit else np.zeros((1, 2), np.float32), dtype=wp.vec2, device=device)
    sh.lit = int(lit)
    programs(wp, device, sh, scene)
    return sh


def segment_arcs(scene: ValidScene) -> np.ndarray:
    """(S, 2) float32: each segment's start and length as fractions of its polyline's length,
    in the segments' order (the preparation's: object after object, a closed line's closing
    segment last, one per point blob), for a line blob's UV."""
    out = []
    for pts, cyclic in zip(scene.object_points(), scene.cyclic):
        if len(pts) == 1:
            out.append([[0.0, 0.0]])
            continue
        ends = np.vstack([pts, pts[:1]]) if cyclic and len(pts) >= 3 else pts
        lengths = np.linalg.norm(np.diff(ends, axis=0), axis=1)
        total = lengths.sum() or 1.0
        out.append(np.column_stack([np.cumsum(lengths) - lengths, lengths]) / total)
    return np.concatenate(out).astype(np.float32) if out else np.zeros((1, 2), np.float32)


_uploaded = {}  # device -> (the image arrays, their descriptors and texels on it): unchanged images go up once


def _images(wp, device: str, images: tuple):
    """(descriptors, texels) of a scene's images on the device; the last upload again when the
    images are the very arrays of last time (the add-on keeps an unchanged image's array)."""
    key = tuple(id(img) for img in images)
    last = _uploaded.get(device)
    if last is not None and last[0] == key:
        return last[2], last[3]
    desc = np.zeros((max(len(images), 1), 4), np.int32)
    first = 0
    for k, img in enumerate(images):
        desc[k] = first, img.shape[1], img.shape[0], 0
        first += img.shape[0] * img.shape[1]
    data = (np.concatenate([img.reshape(-1, 4) for img in images]) if images else np.zeros((1, 4), np.float32))
    arrays = (wp.array(desc, dtype=wp.vec4i, device=device), wp.array(data, dtype=wp.vec4, device=device))
    _uploaded[device] = (key, images, *arrays)  # (the images kept: their ids stay theirs)
    return arrays


def programs(wp, device: str, sh, scene: ValidScene | None) -> None:
    """ShadeData's textured materials (backend/shaders.py): the scene's programs and each blob's
    program, object space and texture space; empty (textured 0) without programs."""
    progs = None if scene is None else scene.programs
    n = 1 if scene is None else max(scene.num_objects, 1)  # (obj_prog is read for every blob hit)
    sh.textured = int(progs is not None)
    f32, i32 = np.float32, np.int32
    if progs is None:
        ranges, code, par, table = np.zeros((1, 2), i32), np.zeros((1, 8), i32), np.zeros((1, 4), f32), np.zeros((1, 4))
        flags = np.zeros(1, i32)
    else:
        ranges, code, par, table, flags = progs.ranges, progs.code, progs.params, progs.table, progs.flags
    sh.prog_range = wp.array(ranges, dtype=wp.vec2i, device=device)
    sh.prog_flags = wp.array(flags, dtype=int, device=device)
    sh.prog_code_a = wp.array(np.ascontiguousarray(code[:, :4]), dtype=wp.vec4i, device=device)
    sh.prog_code_b = wp.array(np.ascontiguousarray(code[:, 4:]), dtype=wp.vec4i, device=device)
    sh.prog_par = wp.array(par.astype(f32), dtype=wp.vec4, device=device)
    sh.prog_table = wp.array(table.astype(f32), dtype=wp.vec4, device=device)
    sh.img_desc, sh.img_data = _images(wp, device, () if progs is None else progs.images)
    has = scene is not None and scene.program is not None
    sh.obj_prog = wp.array(scene.program if has else np.full(n, -1, i32), dtype=int, device=device)
    to_local = scene.to_local if has else np.tile(np.eye(4), (n, 1, 1))
    sh.obj_to_local = wp.array(to_local.astype(f32), dtype=wp.mat44, device=device)
    # a normal to object space: the transpose of the object's matrix (the inverse of to_local's)
    nrm = np.transpose(np.linalg.inv(to_local[:, :3, :3]), (0, 2, 1)) if has else np.tile(np.eye(3), (n, 1, 1))
    sh.obj_nrm = wp.array(np.ascontiguousarray(nrm).astype(f32), dtype=wp.mat33, device=device)
    sh.seg_arc = wp.array(segment_arcs(scene) if has else np.zeros((1, 2), f32), dtype=wp.vec2, device=device)
    tex = scene.texspace if has else np.tile([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], (n, 1, 1))
    sh.obj_tex_lo = wp.array(tex[:, 0].astype(f32), dtype=wp.vec3, device=device)
    sh.obj_tex_inv = wp.array((1.0 / tex[:, 1]).astype(f32), dtype=wp.vec3, device=device)


__all__ = ["light_rows", "programs", "reflectance", "shade_data", "shadow_eps", "specular_albedo_table"]
