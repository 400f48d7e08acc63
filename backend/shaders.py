"""Textured materials (docs/math.md 15): a material's node tree as a small program of register
instructions, which one fixed kernel function (kernels/shaders.py) runs at each hit point: no
kernel is compiled per material. The add-on compiles Blender's nodes into these (addon/gather/
nodes.py); scripts may write programs themselves.

Registers hold four floats (a colour or vector in x, y, z; a value in x). A program leaves the
surface in four registers: OUT_BASE (base colour), OUT_SURFACE (roughness, metallic, dielectric
reflectance at normal incidence), OUT_EMISSION (emitted radiance) and OUT_ALPHA (the closures'
weight in x, the fraction of the light from behind they let through in y: 1 and 0 when the program
leaves them); a NORMAL instruction sets its shading normal (a Bump node's, say)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .checks import MAX_MAGNITUDE, SceneError

REGISTERS = 64  # per program; the first four are its outputs
OUT_BASE, OUT_SURFACE, OUT_EMISSION, OUT_ALPHA = 0, 1, 2, 3
MAX_INSTRUCTIONS = 512
MAX_TABLE = 65536  # rows of a scene's lookup tables (colour ramps: RAMP_TABLE rows each)
RAMP_TABLE = 256  # a colour ramp's samples, as Cycles bakes it

# opcodes: each instruction's `mode` and `params` are described by its entry
OPS = {
    "CONST": 0,      # out = params (all four)
    "TEXCOORD": 1,   # out = the hit's coordinates, mode TEXCOORDS' index; params[0] 1 or 2: at the pixel's
    #                  footprint's neighbour along x or y times params[1] (a Bump's heights there, its filter width)
    "MAPPING": 2,    # out = a (a vector) mapped with b location, c rotation (XYZ Euler), d scale; mode MAPPINGS' index
    "CHECKER": 3,    # a vector, b colour 1, c colour 2, d scale (x): out the colour (mode 0), (fac, fac, fac) (1)
    "GRADIENT": 4,   # a vector; mode GRADIENTS' index: out (f, f, f)
    "NOISE": 5,      # a vector, b (scale, detail, roughness, lacunarity), c (distortion, normalize, -, -): out
    #                  (fac, fac, fac) (mode 0) or the colour (mode 1); 3-D fBm
    "MATH": 6,       # out = (v, v, v), v = op(a.x, b.x, c.x), op MATH_OPS[mode]; params[0] > 0: clamped to [0, 1]
    "MIX": 7,        # out = blend(a.x, b, c), blend MIX_BLENDS[mode]; params[0] > 0: the factor clamped, params[1] > 0:
    #                  the result
    "RAMP": 8,       # out = the table at a.x: params (first row, rows, interpolate, -)
    "INVERT": 9,     # out = mix(b, 1 - b, a.x)
    "SEPARATE": 10,  # out = (v, v, v), v = a's component `mode`
    "COMBINE": 11,   # out = (a.x, b.x, c.x)
    "VMATH": 12,     # out = op(a, b, c), op VMATH_OPS[mode] (a value result in every component)
    "LUMINANCE": 13,  # out = (y, y, y), y the colour's Rec. 709 luminance (a colour into a value)
    "AVERAGE": 14,   # out = (m, m, m), m = (x + y + z) / 3 (a vector into a value)
    "BRIGHT": 15,    # Bright/Contrast: a colour, b bright (x), c contrast (x)
    "HSV": 16,       # Hue/Saturation/Value: a colour, b (hue, saturation, value), c fac (x)
    "PACK": 17,      # out = (a.x, b.x, c.x, d.x)
    "COPY": 18,      # out = a
    "IMAGE": 19,     # out = image params[0] at a's (x, y): the colour, or with mode & 8 its alpha; mode & 1: closest
    #                  (else linear), (mode >> 1) & 3: extension IMAGE_EXTENSIONS' index
    "WAVE": 20,      # a vector, b (scale, distortion, detail, detail scale), c (detail roughness, phase): out
    #                  (f, f, f); mode = 16 type (bands, rings) + 4 direction (X, Y, Z, diagonal or spherical)
    #                  + profile (sine, saw, triangle)
    "MAGIC": 21,     # a vector, b scale (x), c distortion (x); mode the depth: out the colour
    "BRICK": 23,     # a vector, b (scale, mortar size, mortar smooth, bias), c (brick width, row height, offset
    #                  amount, squash amount); mode = offset frequency + 256 squash frequency: out (tint, mortar, 0)
    "VORONOI": 22,   # 3-D: a vector, b (scale, detail, roughness, lacunarity), c (exponent, randomness, normalize):
    #                  mode = 16 output (distance, colour, position) + 4 metric (Euclidean, Manhattan, Chebychev,
    #                  Minkowski) + feature (F1, F2)
    "BUMP": 24,      # Cycles' bump: a (centre, x, y heights), b (strength, distance, filter width), c the normal
    #                  in (-1: the hit's); mode 1 inverted: out the world normal
    "NORMAL": 25,    # the shading normal = a (world, normalised; a zero vector leaves the hit's): out = it
}
IMAGE_EXTENSIONS = ("REPEAT", "EXTEND", "CLIP", "MIRROR")
MAX_IMAGE_TEXELS = 64 * 1024 * 1024  # a scene's images together (texels)
MATH_OPS = ("ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "POWER", "LOGARITHM", "SQRT", "INVERSE_SQRT", "ABSOLUTE",
            "EXPONENT", "MINIMUM", "MAXIMUM", "LESS_THAN", "GREATER_THAN", "SIGN", "ROUND", "FLOOR", "CEIL",
            "TRUNC", "FRACT", "MODULO", "FLOORED_MODULO", "WRAP", "SNAP", "PINGPONG", "SINE", "COSINE", "TANGENT",
            "ARCSINE", "ARCCOSINE", "ARCTANGENT", "ARCTAN2", "SINH", "COSH", "TANH", "RADIANS", "DEGREES",
            "MULTIPLY_ADD", "COMPARE")
VMATH_OPS = ("ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "SCALE", "LENGTH", "DISTANCE", "DOT_PRODUCT",
             "CROSS_PRODUCT", "NORMALIZE", "ABSOLUTE", "MINIMUM", "MAXIMUM", "FLOOR", "CEIL", "FRACTION",
             "MULTIPLY_ADD", "NEGATE")
MIX_BLENDS = ("MIX", "ADD", "MULTIPLY", "SUBTRACT", "SCREEN", "DIVIDE", "DIFFERENCE", "DARKEN", "LIGHTEN",
              "OVERLAY", "EXCLUSION", "SOFT_LIGHT", "LINEAR_LIGHT")
GRADIENTS = ("LINEAR", "QUADRATIC", "EASING", "DIAGONAL", "RADIAL", "QUADRATIC_SPHERE", "SPHERICAL")
# Texture Coordinate's outputs (generated, object, object-space normal, UV, camera, window,
# reflection), then Geometry's (world position, world normal, incoming)
TEXCOORDS = ("GENERATED", "OBJECT", "NORMAL", "UV", "CAMERA", "WINDOW", "REFLECTION", "POSITION", "WORLD_NORMAL",
             "INCOMING")
PROGRAM_BUMP = 1  # ValidPrograms.flags: the program offsets coordinates to a pixel's neighbours
MAPPINGS = ("POINT", "TEXTURE", "VECTOR", "NORMAL")


@dataclass
class Instruction:
    """One step: `op` (a key of OPS) writes register `out` from registers `args` (up to four;
    -1 where unused), with its `mode` and four `params` (OPS says what they mean)."""

    op: str
    out: int
    args: tuple = ()
    mode: int = 0
    params: tuple = (0.0, 0.0, 0.0, 0.0)


@dataclass
class Program:
    """A material's surface as instructions, run in order; `table` holds its colour ramps'
    rows (RGBA, RAMP_TABLE each), which RAMP instructions address from 0; `images` its image
    textures' texels ((H, W, 4) float32, scene linear, rows from the bottom as Blender's), which
    IMAGE instructions name by index."""

    name: str
    instructions: list = field(default_factory=list)
    table: np.ndarray | None = None
    images: list = field(default_factory=list)

    def validate(self, path: str) -> None:
        if not isinstance(self.instructions, (list, tuple)) or not self.instructions:
            raise SceneError(f"{path}.instructions: expected one instruction or more")
        if len(self.instructions) > MAX_INSTRUCTIONS:
            raise SceneError(f"{path}: at most {MAX_INSTRUCTIONS} instructions, got {len(self.instructions)}")
        rows = 0 if self.table is None else len(self.table)
        if self.table is not None:
            t = np.asarray(self.table, np.float64)
            if t.ndim != 2 or t.shape[1] != 4 or not np.all(np.isfinite(t)):
                raise SceneError(f"{path}.table: expected rows of four finite numbers")
            self.table = t
        for k, ins in enumerate(self.instructions):
            where = f"{path}.instructions[{k}]"
            if not isinstance(ins, Instruction) or ins.op not in OPS:
                raise SceneError(f"{where}: expected an instruction with an op of {', '.join(OPS)}")
            if not (0 <= ins.out < REGISTERS) or len(ins.args) > 4 or any(
                    not (-1 <= a < REGISTERS) for a in ins.args):
                raise SceneError(f"{where}: registers are 0 to {REGISTERS - 1}")
            p = np.asarray(ins.params, np.float64)
            if p.shape != (4,) or not np.all(np.isfinite(p)) or np.abs(p).max() > MAX_MAGNITUDE:
                raise SceneError(f"{where}.params: expected four finite numbers")
            if ins.op == "RAMP" and not (0 <= p[0] and p[0] + p[1] <= rows and p[1] >= 2):
                raise SceneError(f"{where}: its ramp is not in the program's table")
            if ins.op == "TEXCOORD" and not (0 <= ins.mode < len(TEXCOORDS) and p[0] in (0.0, 1.0, 2.0)):
                raise SceneError(f"{where}: expected a mode of 0 to {len(TEXCOORDS) - 1} and an offset of 0, 1 or 2")
            if ins.op == "IMAGE" and not (0 <= p[0] < len(self.images) and p[0] == int(p[0])):
                raise SceneError(f"{where}: its image is not among the program's {len(self.images)}")
        for k, img in enumerate(self.images):
            if not (isinstance(img, np.ndarray) and img.ndim == 3 and img.shape[2] == 4 and img.shape[0] >= 1
                    and img.shape[1] >= 1 and img.dtype == np.float32):
                raise SceneError(f"{path}.images[{k}]: expected (H, W, 4) float32 texels")


@dataclass(frozen=True, eq=False)
class ValidPrograms:
    """Every program of a scene in the kernel's layout: instructions end to end, each program's
    (first, count), and the tables end to end (RAMP rows shifted to them)."""

    names: tuple
    ranges: np.ndarray  # (P, 2) int32
    code: np.ndarray  # (I, 8) int32: op, out, a, b, c, d, mode, -
    params: np.ndarray  # (I, 4) float32
    table: np.ndarray  # (R, 4) float32, at least one row
    images: tuple = ()  # every program's images, in order (IMAGE's params[0] shifted to it)
    flags: np.ndarray | None = None  # (P,) int32: PROGRAM_BUMP where a TEXCOORD is offset

    @property
    def count(self) -> int:
        return len(self.names)


def validate_programs(programs) -> ValidPrograms | None:
    """Scene.programs checked and laid out (None for none)."""
    if not isinstance(programs, (list, tuple)):
        raise SceneError("programs: expected a list")
    if not programs:
        return None
    code, params, ranges, tables, rows, images, flags = [], [], [], [], 0, [], []
    for k, prog in enumerate(programs):
        if not isinstance(prog, Program):
            raise SceneError(f"programs[{k}]: expected a program")
        prog.validate(f"programs[{k}] ({prog.name})")
        ranges.append((len(code), len(prog.instructions)))
        flags.append(PROGRAM_BUMP if any(i.op == "TEXCOORD" and i.params[0] != 0.0 for i in prog.instructions) else 0)
        for ins in prog.instructions:
            args = (list(ins.args) + [-1, -1, -1, -1])[:4]
            code.append([OPS[ins.op], ins.out, *args, int(ins.mode), 0])
            p = list(ins.params)
            if ins.op == "RAMP":
                p[0] += rows
            if ins.op == "IMAGE":
                p[0] += len(images)
            params.append(p)
        images += list(prog.images)
        if prog.table is not None:
            tables.append(prog.table)
            rows += len(prog.table)
    if rows > MAX_TABLE:
        raise SceneError(f"programs: more than {MAX_TABLE} table rows")
    if sum(img.shape[0] * img.shape[1] for img in images) > MAX_IMAGE_TEXELS:
        raise SceneError(f"programs: images of more than {MAX_IMAGE_TEXELS:,} texels together")
    table = np.concatenate(tables) if tables else np.zeros((1, 4))
    return ValidPrograms(names=tuple(p.name for p in programs), ranges=np.array(ranges, np.int32),
                         code=np.array(code, np.int32), params=np.array(params, np.float32),
                         table=table.astype(np.float32), images=tuple(images), flags=np.array(flags, np.int32))


# --- Cycles' hash (util/hash.h), for the noise texture's constant seeds -----------------------------

def _rot(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & 0xFFFFFFFF


def hash_uint2(kx: int, ky: int) -> int:
    """Bob Jenkins' lookup3 final mix of two words, as Cycles' hash_uint2."""
    m = 0xFFFFFFFF
    a = b = c = (0xDEADBEEF + (2 << 2) + 13) & m
    b = (b + ky) & m
    a = (a + kx) & m
    for x, y, k in (("c", "b", 14), ("a", "c", 11), ("b", "a", 25), ("c", "b", 16), ("a", "c", 4), ("b", "a", 14),
                    ("c", "b", 24)):
        v = {"a": a, "b": b, "c": c}
        v[x] ^= v[y]
        v[x] = (v[x] - _rot(v[y], k)) & m
        a, b, c = v["a"], v["b"], v["c"]
    return c


def random_float3_offset(seed: float) -> np.ndarray:
    """Cycles' random_float3_offset: the noise texture's seed offsets, each of [100, 200]."""
    as_uint = lambda f: int(np.float32(f).view(np.uint32))  # noqa: E731
    h = [np.float32(hash_uint2(as_uint(seed), as_uint(k))) * np.float32(1.0 / 0xFFFFFFFF) for k in (0.0, 1.0, 2.0)]
    return np.float32(100.0) + np.array(h, np.float32) * np.float32(100.0)
