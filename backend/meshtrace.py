"""The scene's meshes on the render device (docs/math.md 14): a `wp.Mesh` (a BVH over its
triangles) per mesh, built once and refitted when only its vertices move, the instances
placing them, a BVH over the instances' world boxes, and the frame kernel's MeshData."""

from __future__ import annotations

import itertools

import numpy as np

from .lighting import reflectance
from .scenemeshes import SceneMesh, ValidMeshes

BOX_PAD = 1e-6  # an instance's world box grows by this fraction of its size (float32 rounding)


class _Built:
    """One mesh on the device: its BVH and what its triangles carry."""

    __slots__ = ("triangles", "vertices", "mesh", "points", "lo", "hi", "source", "version")


def _tri_arrays(m: SceneMesh):
    """(slots, smooth, corner normals, corner UVs) of a mesh's triangles, as MeshData holds them."""
    t = len(m.triangles)
    slots = m.slots if m.slots is not None else np.zeros(t, np.int32)
    if m.normals is None:
        smooth = np.zeros(t, np.int32)
        normals = np.zeros((t * 3, 3), np.float32)
    else:
        smooth = (m.smooth if m.smooth is not None else np.ones(t, bool)).astype(np.int32)
        normals = np.asarray(m.normals, np.float32).reshape(-1, 3)
    uvs = np.zeros((t * 3, 2), np.float32) if m.uvs is None else np.asarray(m.uvs, np.float32).reshape(-1, 2)
    return slots.astype(np.int32), smooth, normals, uvs


def _same(a, b) -> bool:
    return a is b or (a is not None and b is not None and np.array_equal(a, b))


class MeshTracer:
    """The meshes of the frames a renderer draws, on its device: `data(meshes)` is the frame
    kernel's MeshData. A mesh's BVH stays from frame to frame under its key: refitted when its
    vertices moved (builds and refits count them), rebuilt when its triangles changed, dropped
    when a frame no longer has it."""

    def __init__(self, wp, device: str):
        self.wp = wp
        self.device = device
        self._built: dict = {}  # key -> _Built
        self._empty = None
        self._frame = None  # (the ValidMeshes last drawn, its MeshData): a frame drawn again reuses it
        self._tris = None  # (signature, the triangles' device arrays) of the last frame (_triangle_data)
        self._serial = itertools.count()  # each built or changed mesh's version
        self.builds = 0  # BVHs built (a new mesh or new triangles)
        self.refits = 0  # BVHs refitted (the same triangles, moved vertices)

    def empty(self):
        """MeshData of no meshes (the frame kernel reads only its count)."""
        if self._empty is None:
            from .kernels.data import MeshData

            wp, dev = self.wp, self.device
            ms = MeshData()
            ms.count = 0
            ms.tlas = wp.uint64(0)
            ms.inst_mesh = wp.zeros(1, dtype=wp.uint64, device=dev)
            ms.inst_to_local = wp.zeros(1, dtype=wp.mat44, device=dev)
            ms.inst_normal = wp.zeros(1, dtype=wp.mat33, device=dev)
            for name in ("inst_flags", "inst_index", "inst_tri", "tri_slot", "tri_smooth"):
                setattr(ms, name, wp.zeros(1, dtype=int, device=dev))
            ms.inst_look = wp.zeros(1, dtype=wp.vec2i, device=dev)
            for name in ("corner_normal", "look_color", "look_mat", "inst_tex_lo", "inst_tex_inv"):
                setattr(ms, name, wp.zeros(1, dtype=wp.vec3, device=dev))
            ms.look_prog = wp.full(1, -1, dtype=int, device=dev)
            ms.inst_nrm = wp.zeros(1, dtype=wp.mat33, device=dev)
            ms.corner_uv = wp.zeros(1, dtype=wp.vec2, device=dev)
            self._empty = (ms,)
        return self._empty[0]

    def _mesh(self, key: str, m: SceneMesh) -> _Built:
        """The BVH of mesh m under key: kept (the very arrays of last time, or equal ones),
        refitted (the same triangles, other vertices) or built."""
        wp, dev = self.wp, self.device
        b = self._built.get(key)
        if b is not None and b.source is m:  # a validated mesh's arrays are read-only: unchanged
            return b
        if b is not None and np.array_equal(b.triangles, m.triangles):
            if not np.array_equal(b.vertices, m.vertices):
                b.vertices = m.vertices
                b.points.assign(wp.array(m.vertices.astype(np.float32), dtype=wp.vec3, device=dev))
                b.mesh.refit()
                b.lo, b.hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
                self.refits += 1
                b.version = next(self._serial)
            elif not (_same(b.source.normals, m.normals) and _same(b.source.slots, m.slots)
                      and _same(b.source.smooth, m.smooth) and _same(b.source.uvs, m.uvs)):
                b.version = next(self._serial)  # the same shape, other normals, slots or UVs
        else:
            b = _Built()
            b.triangles = m.triangles
            b.vertices = m.vertices
            b.points = wp.array(m.vertices.astype(np.float32), dtype=wp.vec3, device=dev)
            b.mesh = wp.Mesh(points=b.points, indices=wp.array(m.triangles.ravel(), dtype=wp.int32, device=dev))
            b.lo, b.hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
            b.version = next(self._serial)
            self.builds += 1
        b.source = m
        self._built[key] = b
        return b

    def _triangle_data(self, meshes: list, built: list):
        """The device arrays of every mesh's triangles (slots, smooth flags, corner normals and
        UVs), mesh after mesh: uploaded again only when a mesh changed."""
        sig = tuple(b.version for b in built)  # (a serial number per state of a BVH)
        if self._tris is None or self._tris[0] != sig:
            wp, dev = self.wp, self.device
            parts = [_tri_arrays(m) for m in meshes]
            self._tris = (sig, wp.array(np.concatenate([p[0] for p in parts]), dtype=int, device=dev),
                          wp.array(np.concatenate([p[1] for p in parts]), dtype=int, device=dev),
                          wp.array(np.concatenate([p[2] for p in parts]), dtype=wp.vec3, device=dev),
                          wp.array(np.concatenate([p[3] for p in parts]), dtype=wp.vec2, device=dev))
        return self._tris[1:]

    def data(self, vm: ValidMeshes | None):
        """The frame kernel's MeshData of these meshes (None or no triangles: empty())."""
        if vm is None:
            return self.empty()
        if self._frame is not None and self._frame[0] is vm:
            return self._frame[1]
        wp, dev = self.wp, self.device
        from .kernels.data import MeshData

        used = sorted({int(k) for k in vm.mesh.tolist() if len(vm.meshes[k].triangles)})
        keys, built = {}, {}
        for k in used:
            key = vm.meshes[k].key
            if key in keys.values():  # two meshes under one key: each keeps its own BVH
                key = f"{key}\x00{k}"
            keys[k] = key
            built[k] = self._mesh(key, vm.meshes[k])
        for key in set(self._built) - set(keys.values()):
            del self._built[key]
        live = [i for i in range(vm.count) if vm.mesh[i] in built]
        if not live:
            self._frame = (vm, self.empty())
            return self._frame[1]
        first_tri, total = {}, 0
        for k in used:
            first_tri[k] = total
            total += len(vm.meshes[k].triangles)
        ms = MeshData()
        ms.count = len(live)
        idx = np.array(live, np.int64)
        m = vm.matrix[idx]
        to_local = np.linalg.inv(m)
        normal = np.transpose(np.linalg.inv(m[:, :3, :3]), (0, 2, 1))
        lo = np.empty((len(live), 3))
        hi = np.empty((len(live), 3))
        for j, i in enumerate(live):  # each instance's box: its mesh's box's corners in the world
            b = built[int(vm.mesh[i])]
            corners = np.array([[x, y, z] for x in (b.lo[0], b.hi[0]) for y in (b.lo[1], b.hi[1])
                                for z in (b.lo[2], b.hi[2])])
            w = corners @ m[j, :3, :3].T + m[j, :3, 3]
            pad = BOX_PAD * (np.abs(w).max() + 1e-30)
            lo[j], hi[j] = w.min(axis=0) - pad, w.max(axis=0) + pad
        ms.inst_mesh = wp.array(np.array([built[int(vm.mesh[i])].mesh.id for i in live], np.uint64), dtype=wp.uint64,
                                device=dev)
        ms.inst_to_local = wp.array(to_local.astype(np.float32), dtype=wp.mat44, device=dev)
        ms.inst_normal = wp.array(normal.astype(np.float32), dtype=wp.mat33, device=dev)
        ms.inst_flags = wp.array(vm.flags[idx].astype(np.int32), dtype=int, device=dev)
        ms.inst_index = wp.array(idx.astype(np.int32), dtype=int, device=dev)
        ms.inst_tri = wp.array(np.array([first_tri[int(vm.mesh[i])] for i in live], np.int32), dtype=int, device=dev)
        ms.inst_look = wp.array(np.column_stack([vm.look_start[idx], vm.look_count[idx]]).astype(np.int32),
                                dtype=wp.vec2i, device=dev)
        ms.tri_slot, ms.tri_smooth, ms.corner_normal, ms.corner_uv = self._triangle_data(
            [vm.meshes[k] for k in used], [built[k] for k in used])
        ms.look_prog = wp.array(vm.program, dtype=int, device=dev)
        ms.inst_nrm = wp.array(np.ascontiguousarray(np.transpose(m[:, :3, :3], (0, 2, 1))).astype(np.float32),
                               dtype=wp.mat33, device=dev)
        tex_lo = np.array([built[int(vm.mesh[i])].lo for i in live])
        tex_size = np.array([built[int(vm.mesh[i])].hi for i in live]) - tex_lo
        ms.inst_tex_lo = wp.array(tex_lo.astype(np.float32), dtype=wp.vec3, device=dev)
        ms.inst_tex_inv = wp.array((1.0 / np.where(tex_size > 1e-12, tex_size, 1.0)).astype(np.float32),
                                   dtype=wp.vec3, device=dev)
        ms.look_color = wp.array(vm.color.astype(np.float32), dtype=wp.vec3, device=dev)
        mat = vm.material
        ms.look_mat = wp.array(np.column_stack([mat[:, 0], mat[:, 1], reflectance(mat[:, 2], mat[:, 3])])
                               .astype(np.float32), dtype=wp.vec3, device=dev)
        tlas = wp.Bvh(wp.array(lo.astype(np.float32), dtype=wp.vec3, device=dev),
                      wp.array(hi.astype(np.float32), dtype=wp.vec3, device=dev))
        ms.tlas = tlas.id
        self._frame = (vm, ms, tlas, [built[k] for k in used])  # the BVHs live as long as the frame's data
        return ms
