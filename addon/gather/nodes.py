"""Blender materials as material programs (backend/shaders.py, docs/math.md 15): a material's
Surface node tree compiled once per frame into register instructions, node groups flattened,
each node as Cycles defines it. What cannot be evaluated is named (`Programs.unread`), and such a
material falls back to its viewport colour (looks.material_look)."""

from __future__ import annotations

import math

import bpy
import numpy as np

from ...backend.checks import MAX_MAGNITUDE, printable
from ...backend.lighting import reflectance
from ...backend.shaders import (
    GRADIENTS,
    IMAGE_EXTENSIONS,
    MAPPINGS,
    MATH_OPS,
    MIX_BLENDS,
    OUT_ALPHA,
    OUT_BASE,
    OUT_EMISSION,
    OUT_SURFACE,
    RAMP_TABLE,
    REGISTERS,
    TEXCOORDS,
    VMATH_OPS,
    Instruction,
    Program,
)

TEXCOORD_OUTPUTS = {name: TEXCOORDS.index(key) for name, key in (
    ("Generated", "GENERATED"), ("Object", "OBJECT"), ("Normal", "NORMAL"), ("UV", "UV"), ("Camera", "CAMERA"),
    ("Window", "WINDOW"), ("Reflection", "REFLECTION"))}
GEOMETRY_OUTPUTS = {"Position": TEXCOORDS.index("POSITION"), "Normal": TEXCOORDS.index("WORLD_NORMAL"),
                    "Incoming": TEXCOORDS.index("INCOMING")}


class Unsupported(Exception):
    """A node or setting the programs cannot evaluate (its message names it)."""


class _Compiler:
    """One material's compilation: registers from 4 (0-3 are the outputs), a memo per socket."""

    def __init__(self, name: str):
        self.name = name
        self.code: list = []
        self.table: list = []
        self.memo: dict = {}
        self.consts: dict = {}
        self.images: list = []
        self.notes: list = []  # what is approximated (the program still runs): named, as unread
        self.next = 4
        self.textured = False  # a texture, a link or an emission: worth a program
        self.offset = 0  # 1 or 2 while a Bump node's height is compiled at the footprint's x or y neighbour
        self.width = 0.0  # that Bump's filter width

    def reg(self) -> int:
        if self.next >= REGISTERS:
            raise Unsupported(f"more nodes than {REGISTERS - 4} values")
        self.next += 1
        return self.next - 1

    def emit(self, op, args=(), mode=0, params=(0.0, 0.0, 0.0, 0.0)) -> int:
        if not all(math.isfinite(p) and abs(p) <= MAX_MAGNITUDE for p in params):  # (a script can store NaN)
            raise Unsupported("a value that is not a finite number")
        out = self.reg()
        self.code.append(Instruction(op, out, tuple(args), int(mode), tuple(float(p) for p in params)))
        return out

    def texcoord(self, mode: int) -> int:
        """The hit's coordinates `mode` (TEXCOORDS' index), at the offset being compiled."""
        self.textured = True
        return self.emit("TEXCOORD", mode=mode, params=(float(self.offset), self.width, 0.0, 0.0))

    def const(self, value) -> int:
        """A constant's register (one per distinct value)."""
        v = [float(c) for c in value] if hasattr(value, "__len__") else [float(value)] * 3
        v = tuple((v + [0.0, 0.0, 0.0, 0.0])[:4] if len(v) >= 3 else [v[0]] * 3 + [0.0])
        if v not in self.consts:
            self.consts[v] = self.emit("CONST", params=v)
        return self.consts[v]

    # --- values ---------------------------------------------------------------------------------
    def value(self, socket, ctx, want: str) -> int:
        """The register of an input socket's value as `want` (FLOAT, VECTOR, RGBA): its link's,
        converted as Cycles converts, or its own default."""
        link = _link(socket)
        if link is None:
            if not hasattr(socket, "default_value"):
                return self.const((0.0, 0.0, 0.0))
            return self.const(tuple(socket.default_value) if hasattr(socket.default_value, "__len__")
                              else socket.default_value)
        from_node, from_socket, ctx = _follow(link, ctx)
        if from_node is None:  # an unlinked group input: the group node's own socket
            return self.value(from_socket, ctx, want)
        self.textured = True
        key = (ctx, from_node.name, from_socket.identifier, self.offset, self.width)
        if key not in self.memo:
            self.memo[key] = self.node(from_node, from_socket, ctx)
        r = self.memo[key]
        got = from_socket.type
        if want == "FLOAT" and got == "RGBA":
            return self.emit("LUMINANCE", (r,))
        if want == "FLOAT" and got == "VECTOR":
            return self.emit("AVERAGE", (r,))
        if got == "SHADER":
            raise Unsupported("a shader linked into a value")
        return r

    def vector_or_generated(self, node, ctx, name="Vector") -> int:
        socket = node.inputs.get(name)
        if socket is None or _link(socket) is None:  # a texture's default: Generated coordinates
            return self.texcoord(TEXCOORDS.index("GENERATED"))
        return self.value(socket, ctx, "VECTOR")

    def node(self, node, socket, ctx) -> int:
        kind = node.bl_idname
        out = socket.name
        inp = node.inputs
        if node.mute:
            raise Unsupported(f"the muted node '{node.name}'")
        if kind == "ShaderNodeTexCoord":
            if out not in TEXCOORD_OUTPUTS:
                raise Unsupported(f"the {out} output of Texture Coordinate")
            if getattr(node, "object", None) is not None and out in ("Generated", "Object", "Normal"):
                raise Unsupported(f"Texture Coordinate '{printable(node.name)}' of another object")
            return self.texcoord(TEXCOORD_OUTPUTS[out])
        if kind == "ShaderNodeNewGeometry":
            if out not in GEOMETRY_OUTPUTS:
                raise Unsupported(f"the {out} output of Geometry")
            return self.texcoord(GEOMETRY_OUTPUTS[out])
        if kind == "ShaderNodeUVMap":
            return self.texcoord(TEXCOORDS.index("UV"))
        if kind == "ShaderNodeBump":
            return self.bump(node, ctx)
        if kind == "ShaderNodeValue":
            return self.const(node.outputs[0].default_value)
        if kind == "ShaderNodeRGB":
            return self.const(tuple(node.outputs[0].default_value))
        if kind == "ShaderNodeMapping":
            vtype = node.vector_type
            args = [self.value(inp["Vector"], ctx, "VECTOR")]
            for name in ("Location", "Rotation", "Scale"):
                s = inp.get(name)
                args.append(self.value(s, ctx, "VECTOR") if s is not None and s.enabled else self.const((0, 0, 0)))
            return self.emit("MAPPING", args, MAPPINGS.index(vtype))
        if kind == "ShaderNodeTexChecker":
            args = (self.vector_or_generated(node, ctx), self.value(inp["Color1"], ctx, "RGBA"),
                    self.value(inp["Color2"], ctx, "RGBA"), self.value(inp["Scale"], ctx, "FLOAT"))
            return self.emit("CHECKER", args, 0 if out == "Color" else 1)
        if kind == "ShaderNodeTexGradient":
            return self.emit("GRADIENT", (self.vector_or_generated(node, ctx),), GRADIENTS.index(node.gradient_type))
        if kind == "ShaderNodeTexNoise":
            if getattr(node, "noise_dimensions", "3D") != "3D":
                raise Unsupported(f"a {node.noise_dimensions} Noise Texture")
            if getattr(node, "noise_type", "FBM") != "FBM":
                raise Unsupported(f"the {node.noise_type} type of a Noise Texture")
            lac = inp.get("Lacunarity")
            opts = self.emit("PACK", (self.value(inp["Scale"], ctx, "FLOAT"), self.value(inp["Detail"], ctx, "FLOAT"),
                                      self.value(inp["Roughness"], ctx, "FLOAT"),
                                      self.value(lac, ctx, "FLOAT") if lac is not None else self.const(2.0)))
            extra = self.emit("PACK", (self.value(inp["Distortion"], ctx, "FLOAT"),
                                       self.const(1.0 if getattr(node, "normalize", True) else 0.0),
                                       self.const(0.0), self.const(0.0)))
            return self.emit("NOISE", (self.vector_or_generated(node, ctx), opts, extra), 0 if out == "Fac" else 1)
        if kind == "ShaderNodeMath":
            if node.operation not in MATH_OPS:
                raise Unsupported(f"the {node.operation} operation of a Math node")
            args = [self.value(s, ctx, "FLOAT") for s in list(inp)[:3]]
            return self.emit("MATH", args, MATH_OPS.index(node.operation), (1.0 if node.use_clamp else 0.0, 0, 0, 0))
        if kind == "ShaderNodeVectorMath":
            if node.operation not in VMATH_OPS:
                raise Unsupported(f"the {node.operation} operation of a Vector Math node")
            vecs = [s for s in inp if s.type == "VECTOR"][:3]
            args = [self.value(s, ctx, "VECTOR") for s in vecs]
            while len(args) < 3:
                args.append(self.const((0, 0, 0)))
            if node.operation == "SCALE":
                args[2] = self.value(inp["Scale"], ctx, "FLOAT")
            return self.emit("VMATH", args, VMATH_OPS.index(node.operation))
        if kind in ("ShaderNodeMix", "ShaderNodeMixRGB"):
            return self.mix(node, ctx)
        if kind == "ShaderNodeValToRGB":
            if out != "Color":
                raise Unsupported("the Alpha output of a Color Ramp")
            ramp = node.color_ramp
            rows = np.array([tuple(ramp.evaluate(i / (RAMP_TABLE - 1))) for i in range(RAMP_TABLE)], np.float64)
            first = sum(len(t) for t in self.table)
            self.table.append(rows)
            interpolate = 0.0 if ramp.interpolation == "CONSTANT" else 1.0
            return self.emit("RAMP", (self.value(inp["Fac"], ctx, "FLOAT"),), 0, (first, RAMP_TABLE, interpolate, 0.0))
        if kind == "ShaderNodeInvert":
            return self.emit("INVERT", (self.value(inp["Fac"], ctx, "FLOAT"), self.value(inp["Color"], ctx, "RGBA")))
        if kind in ("ShaderNodeSeparateXYZ", "ShaderNodeSeparateColor", "ShaderNodeSeparateRGB"):
            if getattr(node, "mode", "RGB") != "RGB":
                raise Unsupported(f"the {node.mode} mode of Separate Color")
            names = ("X", "Y", "Z") if kind == "ShaderNodeSeparateXYZ" else ("Red", "Green", "Blue")
            src = self.value(inp[0], ctx, "VECTOR" if kind == "ShaderNodeSeparateXYZ" else "RGBA")
            return self.emit("SEPARATE", (src,), ("R", "G", "B").index(out[0]) if out[0] in "RGB" else names.index(out))
        if kind in ("ShaderNodeCombineXYZ", "ShaderNodeCombineColor", "ShaderNodeCombineRGB"):
            if getattr(node, "mode", "RGB") != "RGB":
                raise Unsupported(f"the {node.mode} mode of Combine Color")
            return self.emit("COMBINE", [self.value(s, ctx, "FLOAT") for s in list(inp)[:3]])
        if kind == "ShaderNodeBrightContrast":
            return self.emit("BRIGHT", (self.value(inp["Color"], ctx, "RGBA"), self.value(inp["Bright"], ctx, "FLOAT"),
                                        self.value(inp["Contrast"], ctx, "FLOAT")))
        if kind == "ShaderNodeHueSaturation":
            hsv = self.emit("PACK", (self.value(inp["Hue"], ctx, "FLOAT"), self.value(inp["Saturation"], ctx, "FLOAT"),
                                     self.value(inp["Value"], ctx, "FLOAT"), self.const(0.0)))
            return self.emit("HSV", (self.value(inp["Color"], ctx, "RGBA"), hsv, self.value(inp["Fac"], ctx, "FLOAT")))
        if kind == "ShaderNodeRGBToBW":
            return self.emit("LUMINANCE", (self.value(inp["Color"], ctx, "RGBA"),))
        if kind == "ShaderNodeTexImage":
            return self.image(node, out, ctx)
        if kind == "ShaderNodeTexWave":
            kind_index = ("BANDS", "RINGS").index(node.wave_type)
            direction = (("X", "Y", "Z", "DIAGONAL").index(node.bands_direction) if kind_index == 0
                         else ("X", "Y", "Z", "SPHERICAL").index(node.rings_direction))
            mode = 16 * kind_index + 4 * direction + ("SIN", "SAW", "TRI").index(node.wave_profile)
            opt = self.emit("PACK", [self.value(inp[name], ctx, "FLOAT")
                                     for name in ("Scale", "Distortion", "Detail", "Detail Scale")])
            extra = self.emit("PACK", (self.value(inp["Detail Roughness"], ctx, "FLOAT"),
                                       self.value(inp["Phase Offset"], ctx, "FLOAT"), self.const(0.0), self.const(0.0)))
            return self.emit("WAVE", (self.vector_or_generated(node, ctx), opt, extra), mode)
        if kind == "ShaderNodeTexVoronoi":
            if node.voronoi_dimensions != "3D" or node.feature not in ("F1", "F2"):
                raise Unsupported(f"a {node.voronoi_dimensions} {node.feature} Voronoi Texture")
            if out not in ("Distance", "Color", "Position"):
                raise Unsupported(f"the {out} output of a Voronoi Texture")
            metrics = ("EUCLIDEAN", "MANHATTAN", "CHEBYCHEV", "MINKOWSKI")
            mode = (16 * ("Distance", "Color", "Position").index(out) + 4 * metrics.index(node.distance)
                    + ("F1", "F2").index(node.feature))
            get = lambda name, default: (self.value(inp[name], ctx, "FLOAT") if inp.get(name) is not None  # noqa: E731
                                         else self.const(default))
            opt = self.emit("PACK", (get("Scale", 5.0), get("Detail", 0.0), get("Roughness", 0.5),
                                     get("Lacunarity", 2.0)))
            extra = self.emit("PACK", (get("Exponent", 0.5), get("Randomness", 1.0),
                                       self.const(1.0 if getattr(node, "normalize", False) else 0.0), self.const(0.0)))
            return self.emit("VORONOI", (self.vector_or_generated(node, ctx), opt, extra), mode)
        if kind == "ShaderNodeTexBrick":
            opt = self.emit("PACK", [self.value(inp[n], ctx, "FLOAT") for n in ("Scale", "Mortar Size", "Mortar Smooth",
                                                                               "Bias")])
            size = self.emit("PACK", (self.value(inp["Brick Width"], ctx, "FLOAT"),
                                      self.value(inp["Row Height"], ctx, "FLOAT"), self.const(node.offset),
                                      self.const(node.squash)))
            tm = self.emit("BRICK", (self.vector_or_generated(node, ctx), opt, size),
                           int(node.offset_frequency) + 256 * int(node.squash_frequency))
            mortar = self.emit("SEPARATE", (tm,), 1)
            if out == "Fac":
                return mortar
            mix = MIX_BLENDS.index("MIX")
            brick = self.emit("MIX", (self.emit("SEPARATE", (tm,), 0), self.value(inp["Color1"], ctx, "RGBA"),
                                      self.value(inp["Color2"], ctx, "RGBA")), mix)
            return self.emit("MIX", (mortar, brick, self.value(inp["Mortar"], ctx, "RGBA")), mix)
        if kind == "ShaderNodeTexMagic":
            color = self.emit("MAGIC", (self.vector_or_generated(node, ctx), self.value(inp["Scale"], ctx, "FLOAT"),
                                        self.value(inp["Distortion"], ctx, "FLOAT")), node.turbulence_depth)
            return color if out == "Color" else self.emit("AVERAGE", (color,))
        raise Unsupported(f"the {node.bl_label} node")

    def image(self, node, out: str, ctx) -> int:
        if node.projection != "FLAT":
            raise Unsupported(f"the {node.projection} projection of an Image Texture")
        if node.extension not in IMAGE_EXTENSIONS:
            raise Unsupported(f"the {node.extension} extension of an Image Texture")
        mode = 2 * IMAGE_EXTENSIONS.index(node.extension) + (8 if out == "Alpha" else 0)
        if node.interpolation == "Closest":
            mode += 1
        elif node.interpolation != "Linear":
            self.notes.append(f"the {node.interpolation} interpolation of image texture '{printable(node.name)}' "
                              "(linear is used)")
        texels, note = image_texels(node.image)
        if note:
            self.notes.append(note)
        self.images.append(texels)
        socket = node.inputs.get("Vector")
        vector = (self.value(socket, ctx, "VECTOR") if socket is not None and _link(socket) is not None
                  else self.texcoord(TEXCOORDS.index("UV")))  # an image's default: UV
        self.textured = True
        return self.emit("IMAGE", (vector,), mode, (len(self.images) - 1, 0.0, 0.0, 0.0))

    def bump(self, node, ctx) -> int:
        """Cycles' Bump: its height at the hit and, compiled again, at the pixel's footprint's x
        and y neighbours (filter width along them); the world normal it perturbs."""
        inp = node.inputs
        normal = inp.get("Normal")
        normal_in = self.value(normal, ctx, "VECTOR") if _link(normal) is not None else -1
        height = inp["Height"]
        if _link(height) is None:  # a constant height: no slope, the normal unchanged
            return normal_in if normal_in >= 0 else self.texcoord(TEXCOORDS.index("WORLD_NORMAL"))
        if self.offset != 0:
            raise Unsupported(f"the Bump node '{printable(node.name)}' inside another's height")
        socket = inp.get("Filter Width")  # (a constant of the node in Cycles, as here)
        width = float(socket.default_value) if socket is not None else 0.1
        if not (math.isfinite(width) and width > 0.0):
            raise Unsupported(f"the filter width {width} of Bump '{printable(node.name)}'")
        if socket is not None and _link(socket) is not None:
            self.notes.append(f"a linked Filter Width of Bump '{printable(node.name)}' (its own value is used)")
        heights = []
        for offset in (0, 1, 2):
            self.offset, self.width = offset, (width if offset else 0.0)
            try:
                heights.append(self.value(height, ctx, "FLOAT"))
            finally:
                self.offset, self.width = 0, 0.0
        opt = self.emit("PACK", (self.value(inp["Strength"], ctx, "FLOAT"), self.value(inp["Distance"], ctx, "FLOAT"),
                                 self.const(width), self.const(0.0)))
        packed = self.emit("PACK", (*heights, self.const(0.0)))
        return self.emit("BUMP", (packed, opt, normal_in), 1 if node.invert else 0)

    def clamped(self, reg) -> int:
        """A value clamped to [0, 1]."""
        return self.emit("MATH", (reg, self.const(0.0), self.const(0.0)), MATH_OPS.index("ADD"), (1.0, 0.0, 0.0, 0.0))

    def alpha(self, socket, ctx):
        """A Principled BSDF's opacity from its Alpha (None where it is 1: opaque)."""
        if socket is None or (_link(socket) is None and socket.default_value >= 1.0):
            return None
        self.textured = True
        a = self.clamped(self.value(socket, ctx, "FLOAT"))
        return a, self.emit("MATH", (self.const(1.0), a, a), MATH_OPS.index("SUBTRACT"))

    def opacity(self, opacity):
        """(weight, transparency) registers of a closure's opacity (an opaque one's: 1 and 0)."""
        return opacity if opacity is not None else (self.const(1.0), self.const(0.0))

    def normal(self, node, ctx):
        """The register of a closure's Normal input where it is linked, else None (the hit's)."""
        socket = node.inputs.get("Normal")
        return self.value(socket, ctx, "VECTOR") if _link(socket) is not None else None

    def normals(self, a, b, fac=None):
        """Two closures' normals as one (None where both are the hit's): mixed by fac, or summed,
        then normalised by the NORMAL instruction (Cycles shades each closure with its own)."""
        if a is None and b is None:
            return None
        if a != b:
            self.notes.append("a mix of shaders with different normals (their normals are blended)")
        hit = self.texcoord(TEXCOORDS.index("WORLD_NORMAL"))
        a, b = hit if a is None else a, hit if b is None else b
        if fac is None:
            return self.emit("VMATH", (a, b, a), VMATH_OPS.index("ADD"))
        return self.emit("MIX", (fac, a, b), MIX_BLENDS.index("MIX"), (1.0, 0.0, 0.0, 0.0))

    def mix(self, node, ctx) -> int:
        legacy = node.bl_idname == "ShaderNodeMixRGB"
        kind = "RGBA" if legacy else node.data_type
        blend = node.blend_type if (legacy or kind == "RGBA") else "MIX"
        if blend not in MIX_BLENDS:
            raise Unsupported(f"the {blend} blend of a Mix node")
        if not legacy and kind == "VECTOR" and node.factor_mode != "UNIFORM":
            raise Unsupported("a non-uniform factor of a Mix node")
        if kind not in ("FLOAT", "VECTOR", "RGBA"):
            raise Unsupported(f"a {kind} Mix node")
        live = [s for s in node.inputs if s.enabled]
        fac, a, b = live[0], live[1], live[2]
        want = "RGBA" if kind == "RGBA" else ("FLOAT" if kind == "FLOAT" else "VECTOR")
        clamp_factor = True if legacy else bool(node.clamp_factor)
        clamp_result = bool(node.use_clamp) if legacy else bool(getattr(node, "clamp_result", False))
        return self.emit("MIX", (self.value(fac, ctx, "FLOAT"), self.value(a, ctx, want), self.value(b, ctx, want)),
                         MIX_BLENDS.index(blend), (float(clamp_factor), float(clamp_result), 0.0, 0.0))

    # --- closures -------------------------------------------------------------------------------
    def closure(self, socket, ctx):
        """(base, surface, emission, normal, opacity) registers of a shader socket's closure: normal
        None for the hit's; opacity None for an opaque closure, else (weight, transparency): its
        shading counts weight times (base, surface and emission are per unit of it) and it lets
        through that fraction of the light from behind (docs/math.md 15)."""
        link = _link(socket)
        node = None
        if link is not None:
            node, _, ctx = _follow(link, ctx)
        if node is None:  # no closure: it adds nothing, as in Cycles (black)
            return (self.const((0.0, 0.0, 0.0)), self.const((1.0, 0.0, 0.0)), self.const((0.0, 0.0, 0.0)), None,
                    None)
        kind = node.bl_idname
        inp = node.inputs
        if node.mute:
            raise Unsupported(f"the muted node '{node.name}'")
        if kind == "ShaderNodeBsdfPrincipled":
            for name in ("IOR", "Specular IOR Level", "Specular"):
                s = inp.get(name)
                if s is not None and _link(s) is not None:
                    raise Unsupported(f"a linked {name} of the Principled BSDF")
            ior = inp["IOR"].default_value if inp.get("IOR") is not None else 1.5
            level_socket = inp.get("Specular IOR Level") or inp.get("Specular")
            level = level_socket.default_value if level_socket is not None else 0.5
            f0 = self.const(float(reflectance(ior, level)))
            surface = self.emit("PACK", (self.value(inp["Roughness"], ctx, "FLOAT"),
                                         self.value(inp["Metallic"], ctx, "FLOAT"), f0, self.const(0.0)))
            color = inp.get("Emission Color") or inp.get("Emission")
            strength = inp.get("Emission Strength")
            emission = self.emit("VMATH", (self.value(color, ctx, "RGBA"), self.const(0.0),
                                           self.value(strength, ctx, "FLOAT") if strength is not None
                                           else self.const(1.0)), VMATH_OPS.index("SCALE"))
            if _link(color) is not None or (strength is not None and (_link(strength) is not None
                                                                      or strength.default_value != 0.0)):
                self.textured = True
            return (self.value(inp["Base Color"], ctx, "RGBA"), surface, emission, self.normal(node, ctx),
                    self.alpha(inp.get("Alpha"), ctx))
        if kind == "ShaderNodeBsdfDiffuse":
            return (self.value(inp["Color"], ctx, "RGBA"), self.const((1.0, 0.0, 0.0)), self.const((0.0, 0.0, 0.0)),
                    self.normal(node, ctx), None)
        if kind in ("ShaderNodeBsdfGlossy", "ShaderNodeBsdfAnisotropic"):
            self.textured = True  # (the viewport colour would lose the metal)
            surface = self.emit("PACK", (self.value(inp["Roughness"], ctx, "FLOAT"), self.const(1.0),
                                         self.const(0.0), self.const(0.0)))
            return (self.value(inp["Color"], ctx, "RGBA"), surface, self.const((0.0, 0.0, 0.0)), self.normal(node, ctx),
                    None)
        if kind == "ShaderNodeEmission":
            self.textured = True
            emission = self.emit("VMATH", (self.value(inp["Color"], ctx, "RGBA"), self.const(0.0),
                                           self.value(inp["Strength"], ctx, "FLOAT")), VMATH_OPS.index("SCALE"))
            return self.const((0.0, 0.0, 0.0)), self.const((1.0, 0.0, 0.0)), emission, None, None
        if kind == "ShaderNodeBsdfTransparent":
            self.textured = True
            color = inp["Color"]
            if _link(color) is not None or tuple(color.default_value)[:3] != (1.0, 1.0, 1.0):
                self.notes.append(f"the colour of Transparent BSDF '{printable(node.name)}' (its luminance is used)")
            zero = self.const((0.0, 0.0, 0.0))
            return zero, self.const((1.0, 0.0, 0.0)), zero, None, (zero, self.value(color, ctx, "FLOAT"))
        if kind == "ShaderNodeMixShader":
            self.textured = True
            fac = self.value(inp[0], ctx, "FLOAT")
            a, b = self.closure(inp[1], ctx), self.closure(inp[2], ctx)
            mix = MIX_BLENDS.index("MIX")
            opacity = None
            if a[4] is not None or b[4] is not None:  # the parts mixed in proportion to their weights
                (wa, ta), (wb, tb) = self.opacity(a[4]), self.opacity(b[4])
                weight = self.emit("MIX", (fac, wa, wb), mix, (1.0, 0.0, 0.0, 0.0))
                opacity = (weight, self.emit("MIX", (fac, ta, tb), mix, (1.0, 0.0, 0.0, 0.0)))
                fac = self.emit("MATH", (self.emit("MATH", (self.clamped(fac), wb, wb), MATH_OPS.index("MULTIPLY")),
                                         weight, weight), MATH_OPS.index("DIVIDE"))
            return (*(self.emit("MIX", (fac, x, y), mix, (1.0, 0.0, 0.0, 0.0)) for x, y in zip(a[:3], b[:3])),
                    self.normals(a[3], b[3], fac), opacity)
        if kind == "ShaderNodeAddShader":
            self.textured = True
            a, b = self.closure(inp[0], ctx), self.closure(inp[1], ctx)
            add = VMATH_OPS.index("ADD")
            if a[4] is not None or b[4] is not None:  # weights and transparencies add, the parts mix by weight
                (wa, ta), (wb, tb) = self.opacity(a[4]), self.opacity(b[4])
                weight = self.emit("VMATH", (wa, wb, wa), add)
                fac = self.emit("MATH", (wb, weight, weight), MATH_OPS.index("DIVIDE"))
                mix = MIX_BLENDS.index("MIX")
                return (*(self.emit("MIX", (fac, x, y), mix, (1.0, 0.0, 0.0, 0.0)) for x, y in zip(a[:3], b[:3])),
                        self.normals(a[3], b[3], fac), (weight, self.emit("VMATH", (ta, tb, ta), add)))
            return (self.emit("VMATH", (a[0], b[0], a[0]), add), a[1],
                    self.emit("VMATH", (a[2], b[2], a[2]), add), self.normals(a[3], b[3]), None)
        raise Unsupported(f"the {node.bl_label} shader")


_TEXELS = {}  # an image's state -> its texels: an unchanged image keeps its array (the renderer uploads it once)
LINEAR_SPACES = ("Linear Rec.709", "Linear", "Non-Color", "Linear CIE-XYZ E", "Linear Rec.2020", "Raw", "Utility - Raw")
MISSING = np.array([[[1.0, 0.0, 1.0, 1.0]]], np.float32)  # Cycles' colour of a missing image


def image_texels(image):
    """(texels (H, W, 4) float32 in scene linear, rows from the bottom; a phrase naming what is
    approximated, or None) of a Blender image, packed or on disk: sRGB images linearised as
    Cycles reads them; a missing one magenta, as Cycles shows it."""
    if image is None:
        return MISSING, None
    space = image.colorspace_settings.name
    key = (image.name, image.filepath_raw, tuple(image.size), space, image.is_dirty, image.packed_file is not None,
           getattr(image, "generated_type", ""))
    if key in _TEXELS:
        return _TEXELS[key]
    try:
        w, h = image.size
        if w * h == 0:
            raise RuntimeError("no pixels")
        texels = np.empty(w * h * 4, np.float32)
        image.pixels.foreach_get(texels)
        texels = texels.reshape(h, w, 4)
    except (RuntimeError, ValueError):
        result = (MISSING, f"the image '{printable(image.name)}', which cannot be read (magenta, as Cycles)")
        _TEXELS[key] = result
        return result
    note = None
    if space == "sRGB":
        rgb = texels[..., :3]
        texels[..., :3] = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    elif space not in LINEAR_SPACES:
        note = f"the colour space {space} of image '{printable(image.name)}' (read as linear)"
    if len(_TEXELS) > 64:
        _TEXELS.clear()
    _TEXELS[key] = (texels, note)
    return texels, note


def _link(socket):
    """The socket's enabled, unmuted link (through reroutes), or None."""
    if socket is None or not socket.is_linked:
        return None
    link = socket.links[0]
    if not link.is_valid or getattr(link, "is_muted", False):
        return None
    return link


def _follow(link, ctx):
    """(node, output socket, context) a link comes from, through reroutes and into node groups;
    node None (and the group node's input socket) for a group input left unlinked outside."""
    node, socket = link.from_node, link.from_socket
    while True:
        if node.bl_idname == "NodeReroute":
            inner = _link(node.inputs[0])
            if inner is None:
                return None, node.inputs[0], ctx
            node, socket = inner.from_node, inner.from_socket
            continue
        if node.bl_idname == "ShaderNodeGroup" and node.node_tree is not None:
            out = next((n for n in node.node_tree.nodes if n.bl_idname == "NodeGroupOutput" and n.is_active_output),
                       None) or next((n for n in node.node_tree.nodes if n.bl_idname == "NodeGroupOutput"), None)
            if out is None:
                raise Unsupported(f"the node group '{node.node_tree.name}' without an output")
            target = next((s for s in out.inputs if s.identifier == socket.identifier), None)
            inner = _link(target)
            ctx = (ctx, node.name)
            if inner is None:
                return None, target, ctx
            node, socket = inner.from_node, inner.from_socket
            continue
        if node.bl_idname == "NodeGroupInput":
            if ctx is None:
                raise Unsupported("a Group Input outside a node group")
            parent_ctx, group_name = ctx
            outer = _group_node(parent_ctx, group_name)
            target = next((s for s in outer.inputs if s.identifier == socket.identifier), None)
            inner = _link(target)
            if inner is None:
                return None, target, parent_ctx
            node, socket, ctx = inner.from_node, inner.from_socket, parent_ctx
            continue
        return node, socket, ctx


_GROUPS: list = []  # the trees being compiled, outermost first (_group_node finds a group node there)


def _group_node(ctx, name):
    """The group node `name` of the tree at context ctx (the material's tree, or a group's)."""
    tree = _GROUPS[0]
    path = []
    while ctx is not None:
        ctx, node = ctx
        path.append(node)
    for step in reversed(path):
        tree = tree.nodes[step].node_tree
    return tree.nodes[name]


def _output_node(tree):
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.target in ("ALL", "CYCLES")]
    return next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)


def compile_material(mat):
    """(Program or None, phrases of what is not evaluated): None where the material needs no
    program (no links, no emission: material_look reads it exactly) or cannot have one (the
    phrases say why); with a program, what it approximates."""
    tree = getattr(mat, "node_tree", None)
    if tree is None or (bpy.app.version < (5, 0, 0) and not mat.use_nodes):
        return None, []
    out = _output_node(tree)
    if out is None or _link(out.inputs["Surface"]) is None:
        return None, []
    comp = _Compiler(mat.name)
    _GROUPS[:] = [tree]
    try:
        base, surface, emission, normal, opacity = comp.closure(out.inputs["Surface"], None)
        for reg, target in ((base, OUT_BASE), (surface, OUT_SURFACE), (emission, OUT_EMISSION)):
            comp.code.append(Instruction("COPY", target, (reg,)))
        if opacity is not None:
            zero = comp.const(0.0)
            comp.code.append(Instruction("PACK", OUT_ALPHA, (*opacity, zero, zero)))
            comp.notes.append("transparent shadows (partly transparent surfaces cast full shadow)")
        if normal is not None:
            comp.textured = True
            comp.emit("NORMAL", (normal,))
    except Unsupported as exc:
        return None, [f"{exc} in material '{printable(mat.name)}' (its viewport colour is used)"]
    finally:
        _GROUPS.clear()
    if not comp.textured:
        return None, []
    table = np.concatenate(comp.table) if comp.table else None
    return Program(mat.name, comp.code, table, comp.images), [f"{n} in material '{printable(mat.name)}'"
                                                               for n in comp.notes]


class Programs:
    """The materials of one gathering as programs: each compiled once, in first-use order."""

    def __init__(self):
        self.programs: list = []
        self.unread: list = []
        self._index: dict = {}

    def index(self, mat) -> int:
        """The program of material `mat` (-1 for none: a plain look, or one it cannot have)."""
        if mat is None:
            return -1
        key = mat.name
        if key not in self._index:
            program, unread = compile_material(mat)
            self.unread += unread
            self._index[key] = -1 if program is None else len(self.programs)
            if program is not None:
                self.programs.append(program)
        return self._index[key]
