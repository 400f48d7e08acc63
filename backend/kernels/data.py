"""The kernels' data: the scene and camera as structs, the model ids and the named constants."""

import platform

import warp as wp

from .. import fields as _reference
from ..parameters import MODEL_ID
from ..scene import HIDDEN_FROM_CAMERA, HIDDEN_FROM_SHADOWS
from ..scenemeshes import HOLDOUT as _MESH_HOLDOUT
from ..scenemeshes import NO_CAMERA as _MESH_NO_CAMERA
from ..scenemeshes import NO_SHADOW as _MESH_NO_SHADOW

# CPU code for the platform's baseline CPU (Warp's tuning flags without -march=native): one object
# runs on every CPU of the platform, so the kernels the extension ships load anywhere (prebuilt.py);
# on the benchmark's CPU cases it is as fast as -march=native (the tracer is scalar code). Spelled
# out rather than derived from wp.config, so that another add-on's global setting cannot change
# our modules' hashes (the flags are part of them).
CPU_FLAGS = ("-mllvm=-inline-threshold=9000 -mllvm=-inline-cold-callsite-threshold=3000 "
             "-mllvm=-slp-recursion-max-depth=4"
             + (" -mllvm=-undef-reg-clearance=4294967295" if platform.machine().lower() in ("x86_64", "amd64") else ""))
# every kernel module's options (frame.build_options adds to them for the frame kernel's builds)
MODULE_OPTIONS = {"enable_backward": False, "cpu_compiler_flags": CPU_FLAGS}

wp.set_module_options(MODULE_OPTIONS)

# model ids, as scene.MODEL_ID numbers them
DUAL_LAYER = wp.constant(MODEL_ID["dual_layer"])
SINGLE_LAYER = wp.constant(MODEL_ID["single_layer"])
SCALED_SINGLE_LAYER = wp.constant(MODEL_ID["single_layer_scaled"])

# panoramic projections, as scene.PANORAMA_TYPES numbers them
PANO_EQUIRECTANGULAR = wp.constant(0)
PANO_CUBEMAP_FACE = wp.constant(1)
PANO_MIRRORBALL = wp.constant(2)
PANO_FISHEYE_EQUIDISTANT = wp.constant(3)
PANO_FISHEYE_EQUISOLID = wp.constant(4)
PANO_FISHEYE_POLYNOMIAL = wp.constant(5)
PANO_CENTRAL_CYLINDRICAL = wp.constant(6)

FAR = wp.constant(1.0e10)  # background depth, as Blender's Depth pass
NO_HIT = wp.constant(-1.0e30)  # G where no object's bound reaches the point
# SceneData.obj_flags' bits (prepare.host.object_flags: holdout | hidden << 1): a holdout; hidden
# from camera rays; casting no shadow
FLAG_HOLDOUT = wp.constant(1)
FLAG_NO_CAMERA = wp.constant(HIDDEN_FROM_CAMERA << 1)
FLAG_NO_SHADOW = wp.constant(HIDDEN_FROM_SHADOWS << 1)
SEAM = wp.constant(_reference.SEAM)  # G, at least, inside an undeformed blob: the contact surface is inside
FAR_DIST2 = wp.constant(1.0e30)  # a squared distance beyond every skeleton
T_NEVER = wp.constant(1.0e30)  # a ray parameter past every scene: empty intervals are [T_NEVER, -T_NEVER]
DIR_EPS = wp.constant(1.0e-20)  # a direction component this small counts as zero (parallel to that axis)
AXIS_EPS2 = wp.constant(1.0e-12)  # a ray whose squared component across a capsule's axis is this small runs along it
ZERO_GRADIENT = wp.constant(1.0e-20)  # a gradient this short has no direction: the normal is 0
ENVELOPE = wp.constant(_reference.ENVELOPE)  # bulges fade out below this fraction of iso in f_i (docs/math.md 4.7)
X_MIN = wp.constant(_reference.X_MIN)  # single layer: x = r / k clamped away from 0 (the field is infinite there)
F_MAX = wp.constant(1.0 / _reference.X_MIN)  # single layer: k / r capped where x = X_MIN
MAX_LATTICE = wp.constant(1.0e9)  # lattice indices stay well inside int32, however small dt
LATTICE_SLACK = wp.constant(1.0e-3)  # of a step: next_lattice's margin for rounding, towards the earlier point
RUN_SLACK_SPAN = wp.constant(1.0e-3)  # cell_runs: slack of a stretch of ray, as a fraction of its length
RUN_SLACK_BOUND = wp.constant(1.0e-4)  # ... and as a fraction of the bound rho+


@wp.struct
class SceneData:
    model: int  # DUAL_LAYER, SINGLE_LAYER or SCALED_SINGLE_LAYER
    iso: float
    c: float
    dt: float
    tol: float
    march_points: int  # lattice points evaluated together while marching (1-3, Renderer.march_points)
    bisect_split: int  # 1: two bisection steps per evaluation (Renderer.bisect_split)
    exact: int  # 1: exact marching (docs/math.md 6.5): windows of the ray proven free by the fields' ray bounds
    min_step: float  # exact marching: the shortest window, EXACT_FEATURE of the thinnest radius
    obj_taper: wp.array(dtype=wp.vec2)  # exact marching with tapered lines: the smallest width factor, the largest
    # |w'| (march.exact_tapers_kernel)
    nbr_taper: wp.array(dtype=wp.vec2)  # exact marching with tapered lines: the neighbour's taper, as obj_taper
    seg_a: wp.array(dtype=wp.vec3)  # a segment's first end
    seg_d: wp.array(dtype=wp.vec4)  # b - a, and 1 / |b - a|^2 (0 for a point): no division per distance
    seg_w: wp.array(dtype=wp.vec2)  # tapered lines: the width factor at a and its change to b
    tapered: int  # 1: distances are divided by the segments' widths (docs/math.md 1.1)
    obj_seg: wp.array(dtype=wp.vec2i)  # first segment, count
    obj_par: wp.array(dtype=wp.vec4)  # k, r0, support radius, rho
    obj_bound: wp.array(dtype=float)  # rho+
    obj_color: wp.array(dtype=wp.vec3)
    obj_flags: wp.array(dtype=int)  # FLAG_* bits: a holdout (hides what is behind it, adds no colour or
    # alpha), hidden from camera rays, casting no shadow
    obj_nbr: wp.array(dtype=wp.vec2i)  # first neighbour entry, count
    nbr_coef: wp.array(dtype=wp.vec4)  # the same terms as coefficients (prepare.term_coefficients)
    nbr_seg: wp.array(dtype=wp.vec2i)  # the neighbour's obj_seg and obj_par, copied per entry: one
    nbr_opar: wp.array(dtype=wp.vec4)  # dependent load less in the deformation loop
    grid_origin: wp.vec3
    inv_cell: float
    cell: float
    grid_dims: wp.vec3i
    grid_hi: wp.vec3
    far_cell: int  # the last "cell": the far list, for every point outside the grid
    scene_lo: wp.vec3  # the box of every bound, far list included
    scene_hi: wp.vec3
    cell_start: wp.array(dtype=int)
    cell_items: wp.array(dtype=wp.vec3i)  # object, first segment, segment count (a run near the cell)


@wp.struct
class CameraData:
    inv_proj: wp.mat44
    inv_view: wp.mat44
    view: wp.mat44  # world -> camera (Blender's view space), for the Camera and Window coordinates
    proj: wp.mat44  # camera -> clip (the identity for a panorama)
    is_ortho: int
    clip_start: float
    clip_end: float
    width: int  # the window rendered (the outputs' size): all of the image, or a border region of it
    height: int
    image_width: int  # the whole image, whose pixels the rays go through
    image_height: int
    x0: int  # the window's first column and row in the image (rows from the top)
    y0: int
    background: wp.vec4  # premultiplied colour and alpha a sample that hits nothing adds (0: transparent film)
    pano: int  # -1, or a panoramic projection (scene.PANORAMA_TYPES' index)
    pano_range: wp.vec4  # equirectangular: Cycles' range; central cylindrical: u and v ranges
    pano_fov: float  # fisheye field of view (radians)
    pano_lens: float  # equisolid fisheye's lens (mm)
    pano_sensor: wp.vec2  # the sensor, fitted to the image (mm)
    pano_poly: wp.vec4  # lens polynomial k1..k4 (k0: pano_poly0)
    pano_poly0: float
    viewplane: wp.vec4  # a panorama's window: left, right, bottom, top
    aperture: float  # the thin lens's radius (0: a pinhole)
    focus: float  # the distance in focus
    blades: float  # the aperture's polygon (0: a disc)
    blade_rotation: float
    inv_aperture_ratio: float
    tile_dx: int  # tile dilation (frame.tile_pixel): a warp's lanes tile_dx x tile_dy pixels apart,
    tile_dy: int  # 1 x 1 for plain 8x4 tiles (Renderer.tile_dilation)


# light types and area shapes, as scene.LIGHT_TYPES and scene.AREA_SHAPES number them
LIGHT_POINT = wp.constant(0)
LIGHT_SPOT = wp.constant(1)
LIGHT_SUN = wp.constant(2)
LIGHT_AREA = wp.constant(3)
BRDF_TABLE = wp.constant(16)  # ShadeData.brdf's samples along n.v and along roughness, each over [0, 1]
# ShadeData.light_flags' bits
LIGHT_SHADOW = wp.constant(1)  # casts shadows
LIGHT_DIFFUSE = wp.constant(2)  # lights the diffuse layer
LIGHT_SPECULAR = wp.constant(4)  # lights the specular layer


@wp.struct
class ShadeData:
    """The scene's lights, world and materials (docs/math.md 12); the studio look reads none of it."""

    count: int  # lights
    light_kind: wp.array(dtype=int)  # LIGHT_POINT .. LIGHT_AREA
    light_flags: wp.array(dtype=int)  # LIGHT_SHADOW | LIGHT_DIFFUSE | LIGHT_SPECULAR
    light_pos: wp.array(dtype=wp.vec3)
    light_axis: wp.array(dtype=wp.vec3)  # the unit direction it shines along (the light's -Z)
    light_u: wp.array(dtype=wp.vec3)  # an area light's half extent along its X and Y (scaled)
    light_v: wp.array(dtype=wp.vec3)
    # point and spot: intensity (W/sr); sun: irradiance (W/m^2); area: radiance times area (W/sr
    # along its normal)
    light_power: wp.array(dtype=wp.vec3)
    # point and spot: radius, 1 for a disc facing the lit point (Soft Falloff), the cosine of half
    # the cone, 1 / ((1 - that cosine) blend) (0: a hard edge); sun: the cosine of half its angle;
    # area: 1 for a disc or an ellipse
    light_par: wp.array(dtype=wp.vec4)
    world: wp.vec3  # the uniform environment's radiance
    world_occlusion: int  # 1: one ambient occlusion ray per sample shadows the world
    shadow_eps: float  # a shadow ray leaves the surface this far along the normal
    obj_mat: wp.array(dtype=wp.vec3)  # per blob: roughness, metallic, dielectric reflectance
    # GGX's directional albedo as f0 scale + bias (lighting.specular_albedo_table), at
    # [n.v index * BRDF_TABLE + roughness index]
    brdf: wp.array(dtype=wp.vec2)
    lit: int  # 1: the lit frame kernel's (the lights and world above); 0: the studio look's (only what follows)
    # textured materials (backend/shaders.py, docs/math.md 15); textured 0: none, nothing below is read
    textured: int
    prog_range: wp.array(dtype=wp.vec2i)  # per program: first instruction, count
    prog_flags: wp.array(dtype=int)  # per program: shaders.PROGRAM_BUMP where it offsets Bump heights
    prog_code_a: wp.array(dtype=wp.vec4i)  # per instruction: op, out, a, b
    prog_code_b: wp.array(dtype=wp.vec4i)  # c, d, mode, -
    prog_par: wp.array(dtype=wp.vec4)
    prog_table: wp.array(dtype=wp.vec4)  # the colour ramps' rows
    img_desc: wp.array(dtype=wp.vec4i)  # per image: first texel in img_data, width, height, -
    img_data: wp.array(dtype=wp.vec4)  # every image's texels, rows from the bottom, image after image
    obj_prog: wp.array(dtype=int)  # per blob: its program, -1 for none
    obj_to_local: wp.array(dtype=wp.mat44)  # world -> the blob's object space (its Object coordinates)
    obj_nrm: wp.array(dtype=wp.mat33)  # world normals -> object space
    obj_tex_lo: wp.array(dtype=wp.vec3)  # its texture space: Generated = (object - lo) * inv
    obj_tex_inv: wp.array(dtype=wp.vec3)
    seg_arc: wp.array(dtype=wp.vec2)  # per segment: its start and its length as fractions of its line's (UV's u)


# MeshData.inst_flags' bits (scenemeshes.ValidMeshes.flags)
MESH_HOLDOUT = wp.constant(_MESH_HOLDOUT)
MESH_NO_CAMERA = wp.constant(_MESH_NO_CAMERA)
MESH_NO_SHADOW = wp.constant(_MESH_NO_SHADOW)


@wp.struct
class MeshData:
    """The scene's meshes (docs/math.md 14): instances of BVH-indexed triangle meshes, found
    through a BVH over the instances' world boxes; count 0 for none (nothing else is read)."""

    count: int  # instances
    tlas: wp.uint64  # wp.Bvh over the instances' world boxes
    inst_mesh: wp.array(dtype=wp.uint64)  # the instance's wp.Mesh (in the mesh's own space)
    inst_to_local: wp.array(dtype=wp.mat44)  # world -> the mesh's space
    inst_normal: wp.array(dtype=wp.mat33)  # the mesh's normals -> world (the inverse transpose)
    inst_flags: wp.array(dtype=int)  # MESH_HOLDOUT | MESH_NO_CAMERA | MESH_NO_SHADOW
    inst_index: wp.array(dtype=int)  # its index among the scene's instances (object_id: -1 - it)
    inst_tri: wp.array(dtype=int)  # the mesh's first triangle in tri_slot and corner_normal
    inst_look: wp.array(dtype=wp.vec2i)  # the instance's first look, looks
    tri_slot: wp.array(dtype=int)  # every mesh's triangles' material slots, mesh after mesh
    tri_smooth: wp.array(dtype=int)  # 1: the triangle's corner normals are interpolated, 0: flat
    corner_normal: wp.array(dtype=wp.vec3)  # three per triangle, in the mesh's space
    look_color: wp.array(dtype=wp.vec3)
    look_mat: wp.array(dtype=wp.vec3)  # roughness, metallic, dielectric reflectance (as ShadeData.obj_mat)
    look_prog: wp.array(dtype=int)  # the look's material program (ShadeData's), -1 for none
    inst_nrm: wp.array(dtype=wp.mat33)  # world normals -> the mesh's space
    inst_tex_lo: wp.array(dtype=wp.vec3)  # the mesh's texture space (its bounds): Generated = (local - lo) * inv
    inst_tex_inv: wp.array(dtype=wp.vec3)
    corner_uv: wp.array(dtype=wp.vec2)  # three per triangle, as corner_normal (zeros for a mesh without UVs)
