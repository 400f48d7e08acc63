"""Mesh files: PLY (binary), OBJ (with an object per blob) and glTF binary (.glb, a mesh per blob).

Every format keeps positions, normals, vertex colours and the blob: PLY as the vertex property
`blob` (0-based object index), OBJ as one `o` group per blob named after it, glTF as one mesh
node per blob named after it, with the blob's colour as its material's base colour. Positions are
in the scene's units, Z up (Blender's axes); glTF is Y up, so the glb carries the usual rotation
on its root node. Written through files.write_all: all or nothing.
"""

from __future__ import annotations

import json
import os
import struct

import numpy as np

from .checks import SceneError
from .files import write_all

FORMATS = (".ply", ".obj", ".glb")


def mesh_format(path: str) -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext not in FORMATS:
        raise SceneError(f"mesh output: expected a .ply, .obj or .glb file, got {path!r}")
    return ext


def write_ply(mesh, path: str):
    v = np.ascontiguousarray(mesh.vertices, "<f4")
    n = np.ascontiguousarray(mesh.normals, "<f4")
    c = np.clip(np.round(_srgb(mesh.vertex_colors) * 255.0), 0, 255).astype(np.uint8)
    rec = np.zeros(len(v), dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3), ("blob", "<i4")])
    rec["p"], rec["n"], rec["c"], rec["blob"] = v, n, c, mesh.vertex_blob
    faces = np.zeros(len(mesh.triangles), dtype=[("k", "u1"), ("i", "<i4", 3)])
    faces["k"], faces["i"] = 3, mesh.triangles
    header = ("ply\nformat binary_little_endian 1.0\ncomment skeleton_blobs mesh, voxel "
              f"{mesh.voxel:.6g}\nelement vertex {len(v)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty int blob\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
        f.write(faces.tobytes())


def _srgb(c):
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def _obj_name(name: str) -> str:
    return "".join(ch if ch.isprintable() and not ch.isspace() else "_" for ch in str(name)) or "blob"


def write_obj(mesh, path: str):
    """Vertices with their colour (the common `v x y z r g b` extension), normals, and faces in
    one `o` group per blob."""
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(f"# skeleton_blobs mesh, voxel {mesh.voxel:.6g}\n")
        col = _srgb(mesh.vertex_colors)  # sRGB, as viewers read these colours
        np.savetxt(f, np.hstack([mesh.vertices, col]), fmt="v %.7g %.7g %.7g %.4f %.4f %.4f")
        np.savetxt(f, mesh.normals, fmt="vn %.6f %.6f %.6f")
        for b in mesh.blobs():
            f.write(f"o {_obj_name(mesh.names[b])}\n")
            t = mesh.triangles[mesh.triangle_blob == b] + 1
            np.savetxt(f, np.repeat(t, 2, axis=1), fmt="f %d//%d %d//%d %d//%d")


def write_glb(mesh, path: str):
    """glTF 2.0 binary: one node and mesh per blob (its own vertices), POSITION, NORMAL and
    COLOR_0, under a root node turning Blender's Z up into glTF's Y up."""
    chunks, views, accessors, meshes, nodes, materials = [], [], [], [], [], []
    offset = 0

    def add(data: np.ndarray, target: int, kind: str, component: int, minmax=False):
        nonlocal offset
        raw = np.ascontiguousarray(data).tobytes()
        pad = (-len(raw)) % 4
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(raw), "target": target})
        chunks.append(raw + b"\0" * pad)
        offset += len(raw) + pad
        acc = {"bufferView": len(views) - 1, "componentType": component, "count": int(len(data)), "type": kind}
        if minmax:
            acc["min"] = [float(x) for x in data.min(axis=0)]
            acc["max"] = [float(x) for x in data.max(axis=0)]
        accessors.append(acc)
        return len(accessors) - 1

    for b in mesh.blobs():
        part = mesh.part(b)
        pos = add(part.vertices.astype("<f4"), 34962, "VEC3", 5126, minmax=True)
        nrm = add(part.normals.astype("<f4"), 34962, "VEC3", 5126)
        col = add(part.vertex_colors.astype("<f4"), 34962, "VEC3", 5126)
        idx = add(part.triangles.astype("<u4").ravel(), 34963, "SCALAR", 5125)
        rgb = [float(x) for x in np.asarray(mesh.colors[b], np.float64)]
        materials.append({"name": str(mesh.names[b]), "pbrMetallicRoughness": {
            "baseColorFactor": rgb + [1.0], "metallicFactor": 0.0, "roughnessFactor": 0.5}})
        meshes.append({"name": str(mesh.names[b]), "primitives": [{
            "attributes": {"POSITION": pos, "NORMAL": nrm, "COLOR_0": col}, "indices": idx,
            "material": len(materials) - 1}]})
        nodes.append({"name": str(mesh.names[b]), "mesh": len(meshes) - 1})
    root = {"name": "skeleton_blobs", "rotation": [-0.7071067811865476, 0.0, 0.0, 0.7071067811865476],
            "children": list(range(len(nodes)))}
    nodes.append(root)
    doc = {"asset": {"version": "2.0", "generator": "skeleton_blobs"}, "scene": 0,
           "scenes": [{"nodes": [len(nodes) - 1]}], "nodes": nodes, "meshes": meshes, "materials": materials,
           "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": offset}]}
    if not meshes:
        del doc["meshes"], doc["materials"], doc["accessors"], doc["bufferViews"], doc["buffers"]
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    binary = b"".join(chunks)
    total = 12 + 8 + len(js) + (8 + len(binary) if binary else 0)
    with open(path, "wb") as f:
        f.write(struct.pack("<4sII", b"glTF", 2, total))
        f.write(struct.pack("<I4s", len(js), b"JSON") + js)
        if binary:
            f.write(struct.pack("<I4s", len(binary), b"BIN\0") + binary)


WRITERS = {".ply": write_ply, ".obj": write_obj, ".glb": write_glb}


def write_mesh(mesh, path: str) -> None:
    """The mesh to `path` (.ply, .obj or .glb), all or nothing."""
    writer = WRITERS[mesh_format(path)]
    write_all([(path, lambda tmp: writer(mesh, tmp))])


def read_ply(path: str):
    """(vertices, normals, colours uint8, blob, triangles) of a PLY that write_ply wrote."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    nv = int(next(line.split()[2] for line in header if line.startswith("element vertex")))
    nf = int(next(line.split()[2] for line in header if line.startswith("element face")))
    vt = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3), ("blob", "<i4")])
    ft = np.dtype([("k", "u1"), ("i", "<i4", 3)])
    rec = np.frombuffer(data, vt, nv, end)
    faces = np.frombuffer(data, ft, nf, end + nv * vt.itemsize)
    return rec["p"], rec["n"], rec["c"], rec["blob"], faces["i"]
