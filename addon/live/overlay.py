"""The viewport overlay: every 3D viewport rendered from its own view matrices on the worker
thread, at a lower resolution while the view or the scene changes and at full once they settle;
the draw callback only ever draws the newest finished texture, converted to display space on
the GPU."""

import math
import time

import bpy
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...backend.camera import Camera
from ...backend.checks import SceneError
from .. import gather
from . import display
from .state import LIT_VIEWPORT_SAMPLES, LIVE, ViewState
from .worker import submit


def clip_from_projection(p: np.ndarray):
    """Near and far view depths of an OpenGL projection matrix (a viewport's window_matrix)."""
    if abs(p[3, 2]) > 1e-9:  # perspective
        return p[2, 3] / (p[2, 2] - 1.0), p[2, 3] / (p[2, 2] + 1.0)
    return (p[2, 3] + 1.0) / p[2, 2], (p[2, 3] - 1.0) / p[2, 2]


def last_error():
    """Why the overlay could not render the current settings (None when it can)."""
    return LIVE.error


def local_view_filter(space):
    """For a 3D viewport in local view, the test of which objects it shows; None otherwise."""
    if space is None or not getattr(space, "local_view", None):
        return None
    return lambda ob: bool(ob.local_view_get(space))


def view_scene(depsgraph, view_matrix, projection_matrix, width, height, samples=1, include=None, camera=None,
               with_meshes: bool = False):
    """Backend snapshot of the evaluated scene seen through a viewport's matrices (not yet
    validated), or through `camera` (camera_view); include: a test of the objects shown
    (local_view_filter); with_meshes: the scene's meshes too (Rendered shading)."""
    cam = camera if camera is not None else matrix_camera(view_matrix, projection_matrix)
    return gather.build_scene(depsgraph, cam, width, height, samples, include=include, with_meshes=with_meshes,
                              mesh_cache=gather.VIEWPORT_MESHES)


def matrix_camera(view_matrix, projection_matrix) -> Camera:
    v = np.array(view_matrix, np.float64)
    p = np.array(projection_matrix, np.float64)
    near, far = clip_from_projection(p)
    return Camera(type="MATRIX", view_matrix=v, projection_matrix=p, clip_start=float(near), clip_end=float(far))


def camera_view(depsgraph, view_matrix, projection_matrix, region_size, frame):
    """Rendered shading through the scene's camera (a viewport in camera view) sees the camera's
    optics as F12 does: a panoramic camera over the part of its frame the region shows (frame:
    the camera's frame in region pixels, x0, y0, x1, y1 from the bottom left), as Cycles' viewport
    maps it; a lens's depth of field on the viewport's own matrices. None: nothing more than
    the viewport's matrices."""
    scene = depsgraph.scene
    if scene.camera is None or frame is None:
        return None
    cam = gather.camera_from_object(scene.camera.evaluated_get(depsgraph))
    x0, y0, x1, y1 = frame
    if cam.type == "PANO" and x1 > x0 and y1 > y0:
        w, h = region_size
        cam.view_window = (-x0 / (x1 - x0), (w - x0) / (x1 - x0), -y0 / (y1 - y0), (h - y0) / (y1 - y0))
        return cam
    if cam.dof is None:
        return None
    view = matrix_camera(view_matrix, projection_matrix)
    view.lens, view.dof = cam.lens, cam.dof
    return view


def camera_frame(context):
    """The scene camera's frame in the region's pixels (x0, y0, x1, y1 from the bottom left)
    when the viewport looks through it, else None."""
    from bpy_extras.view3d_utils import location_3d_to_region_2d

    rv3d, region, scene = context.region_data, context.region, context.scene
    if rv3d is None or region is None or rv3d.view_perspective != "CAMERA" or scene.camera is None:
        return None
    cam_ob = scene.camera
    if cam_ob.type != "CAMERA":
        return None
    corners = [location_3d_to_region_2d(region, rv3d, cam_ob.matrix_world @ v)
               for v in cam_ob.data.view_frame(scene=scene)]
    if any(c is None for c in corners):
        return None
    xs, ys = [c.x for c in corners], [c.y for c in corners]
    return min(xs), min(ys), max(xs), max(ys)


_VERTEX = """
void main()
{
  uv = texCoord;
  gl_Position = ModelViewProjectionMatrix * vec4(pos, 0.0, 1.0);
}
"""

_FRAGMENT = display.GLSL + """
void main()
{
  vec4 c = texture(image, uv);
  vec3 s = c.a > 1e-6 ? c.rgb / c.a : vec3(0.0);
  FragColor = vec4(display_transform(s) * c.a, c.a) * opacity;
#ifdef WRITES_DEPTH
  if (use_depth > 0.5) {
    /* the Depth pass (distance along the view axis) through the viewport's projection */
    float z = -texture(depth, uv).r;
    gl_FragDepth = clamp((p22 * z + p23) / (p32 * z + p33) * 0.5 + 0.5, 0.0, 1.0);
  }
  else {
    gl_FragDepth = gl_FragCoord.z;
  }
#endif
}
"""

_shader = {}
# the overlay is depth tested where shaders may declare their depth writes (Blender 4.4 on; an
# older Blender draws it over everything, as before)
DEPTH_TESTED = hasattr(gpu.types.GPUShaderCreateInfo, "depth_write")


def overlay_shader():
    """Draws a scene-linear premultiplied texture in display space: through the scene's display
    transform (display.py's table), on the GPU."""
    if "overlay" not in _shader:
        info = gpu.types.GPUShaderCreateInfo()
        info.push_constant("MAT4", "ModelViewProjectionMatrix")
        info.push_constant("FLOAT", "opacity")
        for name in ("use_depth", "p22", "p23", "p32", "p33"):
            info.push_constant("FLOAT", name)
        for name in display.shader_constants():
            info.push_constant("FLOAT", name)
        info.sampler(0, "FLOAT_2D", "image")
        info.sampler(1, "FLOAT_3D", "lut")
        info.sampler(2, "FLOAT_2D", "depth")
        if DEPTH_TESTED:
            info.depth_write("ANY")
            info.define("WRITES_DEPTH")
        info.vertex_in(0, "VEC2", "pos")
        info.vertex_in(1, "VEC2", "texCoord")
        iface = gpu.types.GPUStageInterfaceInfo("skeleton_blobs_overlay")
        iface.smooth("VEC2", "uv")
        info.vertex_out(iface)
        info.fragment_out(0, "VEC4", "FragColor")
        info.vertex_source(_VERTEX)
        info.fragment_source(_FRAGMENT)
        _shader["overlay"] = gpu.shader.create_from_info(info)
    return _shader["overlay"]


def upload_texture(rgba_bottom_up: np.ndarray):
    """Scene-linear RGBA, rows bottom-up (GPU texture order) -> GPUTexture, no conversion."""
    th, tw = rgba_bottom_up.shape[:2]
    data = np.ascontiguousarray(rgba_bottom_up, np.float32).ravel()
    return gpu.types.GPUTexture((tw, th), format="RGBA32F", data=gpu.types.Buffer("FLOAT", data.size, data))


def upload_depth(depth_bottom_up: np.ndarray):
    """The Depth pass, rows bottom-up -> a one-channel GPUTexture."""
    th, tw = depth_bottom_up.shape[:2]
    data = np.ascontiguousarray(depth_bottom_up, np.float32).ravel()
    return gpu.types.GPUTexture((tw, th), format="R32F", data=gpu.types.Buffer("FLOAT", data.size, data))


_NO_DEPTH = {}


def _no_depth_texture():
    if "t" not in _NO_DEPTH:
        _NO_DEPTH["t"] = upload_depth(np.zeros((1, 1), np.float32))
    return _NO_DEPTH["t"]


def display_lut(scene):
    """The scene's display table as a GPU texture, made again when its display settings change."""
    lut = display.lut_for(scene, LIVE.display)
    if LIVE.display.get("texture_of") is not lut:
        LIVE.display["texture"] = display.upload(lut)
        LIVE.display["texture_of"] = lut
    return LIVE.display["texture"]


def draw_texture(texture, width: int, height: int, opacity: float = 1.0, scene=None, depth=None,
                 projection=None):
    """Draw an uploaded result over the whole current region or framebuffer (premultiplied),
    through the display transform of `scene` (the context's by default). With `depth` (its Depth
    pass, upload_depth) and the view's `projection` (the region's window matrix), each pixel is
    depth tested against what the viewport drew there: a wall in front hides the blobs."""
    lut = display_lut(scene or bpy.context.scene)
    shader = overlay_shader()
    batch = batch_for_shader(shader, "TRI_STRIP", {"pos": ((0, 0), (width, 0), (0, height), (width, height)),
                                                   "texCoord": ((0, 0), (1, 0), (0, 1), (1, 1))})
    tested = DEPTH_TESTED and depth is not None and projection is not None
    gpu.state.blend_set("ALPHA_PREMULT")
    if tested:
        gpu.state.depth_test_set("LESS_EQUAL")
        gpu.state.depth_mask_set(False)
    shader.bind()
    shader.uniform_float("opacity", opacity)
    for name, value in display.shader_constants().items():
        shader.uniform_float(name, value)
    p = np.asarray(projection, np.float64) if tested else np.eye(4)
    shader.uniform_float("use_depth", 1.0 if tested else 0.0)
    for name, (i, j) in (("p22", (2, 2)), ("p23", (2, 3)), ("p32", (3, 2)), ("p33", (3, 3))):
        shader.uniform_float(name, float(p[i, j]))
    shader.uniform_sampler("image", texture)
    shader.uniform_sampler("lut", lut)
    shader.uniform_sampler("depth", depth if tested else _no_depth_texture())
    batch.draw(shader)
    gpu.state.blend_set("NONE")
    if tested:
        gpu.state.depth_test_set("NONE")
        gpu.state.depth_mask_set(True)


def rendered_by_engine(context) -> bool:
    """The viewport is in Rendered shading with this engine: its view_draw draws the blobs."""
    space = context.space_data
    shading = getattr(space, "shading", None)
    return shading is not None and shading.type == "RENDERED" and context.engine == "SKELETON_BLOBS"


def draw_overlay():
    """SpaceView3D draw handler (POST_PIXEL): the blobs over whatever the viewport shows (not in
    Rendered shading with this engine, where the engine's view_draw shows them)."""
    context = bpy.context
    settings = getattr(context.scene, "skeleton_blobs", None)
    if settings is None or not settings.show_overlay or rendered_by_engine(context):
        return
    draw_view(context, factor(settings.overlay_opacity, 0.0))


def draw_view(context, opacity: float = 1.0, background=(0.0, 0.0, 0.0, 0.0), rendered: bool = False):
    """Draw the blobs as this viewport region sees them: the newest finished render, and a new
    one asked for when the view or the scene changed (lower resolution while they change).
    rendered: Rendered shading (the engine's view_draw), which looks through the camera's
    optics in camera view (camera_view)."""
    settings = context.scene.skeleton_blobs
    region, rv3d = context.region, context.region_data
    if region is None or rv3d is None:
        return
    view = LIVE.views.setdefault(region.as_pointer(), ViewState())
    view_m = np.array(rv3d.view_matrix, np.float64)
    proj_m = np.array(rv3d.window_matrix, np.float64)
    local = bool(getattr(context.space_data, "local_view", None))
    frame = camera_frame(context) if rendered else None
    key = (region.width, region.height, view_m.round(6).tobytes(), proj_m.round(6).tobytes(), LIVE.version, local,
           factor(settings.overlay_scale), settings.viewport_samples, tuple(background), frame, rendered)
    now = time.perf_counter()
    if key != view.key:
        view.key, view.changed_at = key, now
    view.scale_full, view.scale_moving = factor(settings.overlay_scale), factor(settings.moving_scale, 0.35)
    scale = view.wanted_scale(now, view.scale_full, view.scale_moving)
    refine = view.wanted_refinement(now, view.scale_full) if scale is None else None
    if scale is not None:
        _request(view, context, key, scale, view_m, proj_m, settings, background, frame, rendered=rendered)
    elif refine is not None:
        _request(view, context, key, view.scale_full, view_m, proj_m, settings, background, frame, refine,
                 rendered=rendered)
    elif view.pending:
        from .timer import ensure_timer

        ensure_timer()
    if view.shown is not None and view.shown[2] is not None:
        if view.texture is None or view.texture[0] is not view.shown:
            depth = view.shown[3] if len(view.shown) > 3 and view.shown[3] is not None else None
            view.texture = (view.shown, upload_texture(view.shown[2]),
                            None if depth is None else upload_depth(depth))
        # in camera view through a panorama or a lens the picture is not the viewport's projection
        tested = frame is None
        draw_texture(view.texture[1], region.width, region.height, opacity,
                     depth=view.texture[2] if tested else None, projection=proj_m if tested else None)


def factor(value, default: float = 1.0) -> float:
    """A 0-1 factor setting as the overlay uses it, whatever it holds (a Python script can store
    NaN in one; the draw callback must not fail on every redraw)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        return default
    return min(float(value), 1.0)


def scaled_size(width: int, height: int, scale: float):
    """The overlay's render size for a region at `scale`."""
    scale = factor(scale)
    return max(1, int(width * scale)), max(1, int(height * scale))


def _request(view, context, key, scale, view_m, proj_m, settings, background, frame=None, refine=None,
             rendered: bool = False):
    """Ask the worker for this view's picture at `scale`, or with refine (first sample, samples)
    for more samples of the shown one; rendered: Rendered shading's, with the scene's meshes."""
    w, h = scaled_size(context.region.width, context.region.height, scale)
    first, samples = refine if refine is not None else (0, settings.viewport_samples)
    try:
        depsgraph = context.evaluated_depsgraph_get()
        camera = camera_view(depsgraph, view_m, proj_m, (context.region.width, context.region.height), frame)
        snap = view_scene(depsgraph, view_m, proj_m, w, h, samples, include=local_view_filter(context.space_data),
                          camera=camera, with_meshes=rendered).validate()
    except (SceneError, ValueError) as exc:
        LIVE.error = str(exc)  # shown in the Blobs sidebar panel
        view.shown = (key, scale, None, None)  # nothing to draw for this key; do not ask again until it changes
        return
    LIVE.error = None
    if refine is None:  # a lit picture is noisy at a sample or two: it is refined once settled
        view.samples_target = max(LIT_VIEWPORT_SAMPLES, samples) if snap.lit else samples
    submit(view, key, scale, snap, settings.device, background, first)
