"""Live results: the "Skeleton Blobs" Image and the viewport overlay.

The Image follows frame changes and edits (debounced through a timer). The overlay renders
every 3D viewport from its own view matrices on a worker thread, so the UI never waits: while
the view or the scene changes it renders at a lower resolution, and once they settle at full.
The draw callback only ever draws the newest finished texture.
"""

import queue
import threading
import time

import bpy
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ..backend.output import linear_to_srgb, unpremultiply
from ..backend.scene import Camera, SceneError
from . import gather, runtime

IMAGE_NAME = "Skeleton Blobs"
SETTLE_SECONDS = 0.25

_state = {"version": 0, "timer": False, "handle": None, "image_dirty": True, "error": None}
_views = {}  # region pointer -> ViewState
_jobs: "queue.Queue" = queue.Queue()
_worker = {"thread": None}


# --- requests ---------------------------------------------------------------------------------

def request_update(*_args):
    """The scene changed: re-render the Image (debounced) and every overlay."""
    _state["version"] += 1
    _state["image_dirty"] = True
    if not _state["timer"] and not bpy.app.background:
        _state["timer"] = True
        bpy.app.timers.register(_tick, first_interval=0.05)
    _tag_viewports()


def _tag_viewports():
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return
    for win in wm.windows:
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def _tick():
    """Main-thread timer: update the Image, collect overlay results, schedule settled renders."""
    try:
        scene = bpy.context.scene
        if _state["image_dirty"] and scene is not None and scene.skeleton_blobs.update_image:
            _state["image_dirty"] = False
            _request_image(bpy.context.evaluated_depsgraph_get())
        if _image_view.collect() and _image_view.shown[2] is not None:
            store_image(_image_view.shown[2])
        busy = _image_view.pending
        now = time.perf_counter()
        for view in list(_views.values()):
            if view.collect():
                _tag_viewports()
            if view.wanted_scale(now, view.scale_full, view.scale_moving) is not None:
                _tag_viewports()  # the draw callback asks for it (it has the region and matrices)
            recent = now - view.changed_at < 10.0  # a closed viewport stops asking after that
            busy |= view.pending or (recent and (view.shown is None or view.shown[0] != view.key or (
                view.shown[1] < view.scale_full and view.shown[2] is not None)))
        if busy or _state["image_dirty"]:
            return 0.03
    except ReferenceError:
        pass
    _state["timer"] = False
    return None


def _ensure_timer():
    if not _state["timer"] and not bpy.app.background:
        _state["timer"] = True
        bpy.app.timers.register(_tick, first_interval=0.03)


# --- the Image --------------------------------------------------------------------------------

def image_size(scene):
    w, h = gather.render_size(scene)
    iw = scene.skeleton_blobs.image_width
    return iw, max(1, round(iw * h / w))


def store_image(rgba_bottom_up: np.ndarray, name: str = IMAGE_NAME):
    """Float RGBA, rows bottom-up (Blender's order: render with bottom_up=True) -> the Image, fast."""
    h, w = rgba_bottom_up.shape[:2]
    img = bpy.data.images.get(name)
    if img is not None and (not img.is_float or tuple(img.size) != (w, h)):
        if tuple(img.size) != (w, h):
            img.scale(w, h)
        if not img.is_float:
            bpy.data.images.remove(img)
            img = None
    if img is None:
        img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
        img.alpha_mode = "PREMUL"
    img.pixels.foreach_set(np.ascontiguousarray(rgba_bottom_up, dtype=np.float32).ravel())
    img.update()
    return img


def image_scene(depsgraph, report=None):
    """The snapshot the Image renders: the scene camera at the Image's size."""
    scene = depsgraph.scene
    w, h = image_size(scene)
    cam = gather.camera_from_object(scene.camera.evaluated_get(depsgraph))
    return gather.build_scene(depsgraph, cam, w, h, scene.skeleton_blobs.viewport_samples, report=report)


def _request_image(depsgraph):
    """Render the Image on the worker thread; the timer stores it when it lands."""
    if depsgraph.scene.camera is None:
        return
    try:
        snap = image_scene(depsgraph).validate()
    except (SceneError, ValueError):
        return
    _submit(_image_view, _state["version"], 1.0, snap, depsgraph.scene.skeleton_blobs.device)


def update_image(depsgraph, quiet=False, report=None):
    """Render the scene camera into the "Skeleton Blobs" image now. Returns the image or None."""
    scene = depsgraph.scene
    settings = scene.skeleton_blobs
    if scene.camera is None:
        if report:
            report({"WARNING"}, "Skeleton Blobs: the scene has no camera; the image was not updated")
        return None
    try:
        snap = image_scene(depsgraph, report=report)
        renderer = runtime.get_renderer(settings.device)
        _sync_buffers[0] = renderer.host_buffers(snap.render.width, snap.render.height, rgba_only=True,
                                                 reuse=_sync_buffers[0])
        result = renderer.render(snap, bottom_up=True, rgba_only=True, into=_sync_buffers[0])
    except (SceneError, ValueError) as exc:
        if report:
            report({"ERROR"}, f"Skeleton Blobs: {exc}")
        elif not quiet:
            print(f"Skeleton Blobs: {exc}")
        return None
    return store_image(result.rgba)


# --- viewport overlay ----------------------------------------------------------------------------

def clip_from_projection(p: np.ndarray):
    """Near and far view depths of an OpenGL projection matrix (a viewport's window_matrix)."""
    if abs(p[3, 2]) > 1e-9:  # perspective
        return p[2, 3] / (p[2, 2] - 1.0), p[2, 3] / (p[2, 2] + 1.0)
    return (p[2, 3] + 1.0) / p[2, 2], (p[2, 3] - 1.0) / p[2, 2]


def last_error():
    """Why the overlay could not render the current settings (None when it can)."""
    return _state["error"]


def view_scene(depsgraph, view_matrix, projection_matrix, width, height, samples=1):
    """Backend snapshot of the evaluated scene seen through a viewport's matrices."""
    v = np.array(view_matrix, np.float64)
    p = np.array(projection_matrix, np.float64)
    near, far = clip_from_projection(p)
    cam = Camera(type="MATRIX", view_matrix=v, projection_matrix=p, clip_start=float(near), clip_end=float(far))
    return gather.build_scene(depsgraph, cam, width, height, samples)


def display_rgba(rgba: np.ndarray, opacity: float = 1.0) -> np.ndarray:
    """Scene-linear premultiplied -> display (sRGB) premultiplied, rows top-down.

    The numpy twin of the overlay's fragment shader (tests compare the two).
    """
    straight, a = unpremultiply(rgba)
    return (np.concatenate([linear_to_srgb(straight) * a, a], axis=-1) * opacity).astype(np.float32)


_VERTEX = """
void main()
{
  uv = texCoord;
  gl_Position = ModelViewProjectionMatrix * vec4(pos, 0.0, 1.0);
}
"""

_FRAGMENT = """
void main()
{
  vec4 c = texture(image, uv);
  vec3 s = c.a > 1e-6 ? clamp(c.rgb / c.a, 0.0, 1.0) : vec3(0.0);
  vec3 lo = s * 12.92;
  vec3 hi = 1.055 * pow(s, vec3(1.0 / 2.4)) - 0.055;
  vec3 srgb = mix(hi, lo, vec3(lessThanEqual(s, vec3(0.0031308))));
  FragColor = vec4(srgb * c.a, c.a) * opacity;
}
"""

_shader = {}


def overlay_shader():
    """Draws a scene-linear premultiplied texture in display space (linear -> sRGB on the GPU)."""
    if "overlay" not in _shader:
        info = gpu.types.GPUShaderCreateInfo()
        info.push_constant("MAT4", "ModelViewProjectionMatrix")
        info.push_constant("FLOAT", "opacity")
        info.sampler(0, "FLOAT_2D", "image")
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


def draw_texture(texture, width: int, height: int, opacity: float = 1.0):
    """Draw an uploaded result over the whole current region or framebuffer (premultiplied)."""
    shader = overlay_shader()
    batch = batch_for_shader(shader, "TRI_STRIP", {"pos": ((0, 0), (width, 0), (0, height), (width, height)),
                                                   "texCoord": ((0, 0), (1, 0), (0, 1), (1, 1))})
    gpu.state.blend_set("ALPHA_PREMULT")
    shader.bind()
    shader.uniform_float("opacity", opacity)
    shader.uniform_sampler("image", texture)
    batch.draw(shader)
    gpu.state.blend_set("NONE")


_sync_buffers = [None]  # update_image's read-back lands here; store_image copies it into the Image at once


class ViewState:
    """One viewport region: what was asked, what is shown, and its worker results."""

    def __init__(self):
        self.key = None
        self.changed_at = 0.0
        self.pending = False
        self.shown = None  # (key, scale, scene-linear rgba)
        self.texture = None  # (the shown tuple it was made from, GPUTexture)
        self.result = None
        self.scale_full = 1.0
        self.scale_moving = 0.35
        self.lock = threading.Lock()
        # the worker's renders land in these two in turn (pinned memory on CUDA, no copy after the
        # device's): the one that the shown result views stays untouched until it is replaced
        self._buffers = [None, None]

    def target_buffers(self, renderer, width: int, height: int):
        """Read-back buffers for the render in flight: not those the shown result views. Called
        by the worker while this view is pending, when `shown` cannot change."""
        shown = self.shown[2] if self.shown is not None else None
        first = self._buffers[0]
        slot = 1 if first is not None and first.holds(shown) else 0
        self._buffers[slot] = renderer.host_buffers(width, height, rgba_only=True, reuse=self._buffers[slot])
        return self._buffers[slot]

    def collect(self) -> bool:
        with self.lock:
            if self.result is None:
                return False
            self.shown, self.result = self.result, None
            return True

    def wanted_scale(self, now: float, full: float, moving: float):
        """The resolution to render next, or None when nothing should be asked now.

        One render per view is in flight at a time. What is shown is stale when it was made
        for another key (the view or the scene changed since); then a low-resolution render
        while things keep changing, full resolution once they settle. A settled view shown at
        low resolution gets its full-resolution render.
        """
        if self.pending or self.key is None:
            return None
        settled = now - self.changed_at >= SETTLE_SECONDS
        if self.shown is None or self.shown[0] != self.key:
            return full if (self.shown is None or settled) else min(moving, full)
        if self.shown[1] < full and settled and self.shown[2] is not None:
            return full
        return None


_image_view = ViewState()  # the Image's renders go through the worker like a viewport's


def _worker_loop():
    while True:
        job = _jobs.get()
        if job is None:
            return
        # keep only the newest request of each view
        latest = {id(job[0]): job}
        while True:
            try:
                j = _jobs.get_nowait()
            except queue.Empty:
                break
            if j is None:
                return
            latest[id(j[0])] = j
        for view, key, scale, snap, device in latest.values():
            try:
                # validated on the main thread before it was submitted
                r = runtime.get_renderer(device, "overlay")
                into = view.target_buffers(r, snap.render.width, snap.render.height)
                res = r.render(snap, bottom_up=True, rgba_only=True, validate=False, into=into)
                out = (key, scale, res.rgba)
            except Exception as exc:  # never let the worker die; show nothing for this key
                print(f"Skeleton Blobs overlay: {exc}")
                out = (key, scale, None)
            with view.lock:
                view.result = out
                view.pending = False


def _submit(view, key, scale, snap, device):
    if _worker["thread"] is None or not _worker["thread"].is_alive():
        _worker["thread"] = threading.Thread(target=_worker_loop, name="skeleton-blobs-overlay", daemon=True)
        _worker["thread"].start()
    view.pending = True
    _jobs.put((view, key, scale, snap, device))
    _ensure_timer()


def draw_overlay():
    """SpaceView3D draw handler (POST_PIXEL)."""
    context = bpy.context
    scene = context.scene
    settings = getattr(scene, "skeleton_blobs", None)
    region, rv3d = context.region, context.region_data
    if settings is None or not settings.show_overlay or region is None or rv3d is None:
        return
    view = _views.setdefault(region.as_pointer(), ViewState())
    view_m = np.array(rv3d.view_matrix, np.float64)
    proj_m = np.array(rv3d.window_matrix, np.float64)
    key = (region.width, region.height, view_m.round(6).tobytes(), proj_m.round(6).tobytes(), _state["version"],
           settings.overlay_scale, settings.viewport_samples)
    now = time.perf_counter()
    if key != view.key:
        view.key, view.changed_at = key, now
    view.scale_full, view.scale_moving = settings.overlay_scale, settings.moving_scale
    scale = view.wanted_scale(now, settings.overlay_scale, settings.moving_scale)
    if scale is not None:
        _request(view, context, key, scale, view_m, proj_m, settings)
    elif view.pending:
        _ensure_timer()
    if view.shown is not None and view.shown[2] is not None:
        if view.texture is None or view.texture[0] is not view.shown:
            view.texture = (view.shown, upload_texture(view.shown[2]))
        draw_texture(view.texture[1], region.width, region.height, settings.overlay_opacity)


def _request(view, context, key, scale, view_m, proj_m, settings):
    w = max(1, int(context.region.width * scale))
    h = max(1, int(context.region.height * scale))
    try:
        snap = view_scene(context.evaluated_depsgraph_get(), view_m, proj_m, w, h, settings.viewport_samples)
        snap.validate()
    except (SceneError, ValueError) as exc:
        _state["error"] = str(exc)  # shown in the Blobs sidebar panel
        view.shown = (key, scale, None)  # nothing to draw for this key; do not ask again until it changes
        return
    _state["error"] = None
    _submit(view, key, scale, snap, settings.device)


def _handler_lists():
    h = bpy.app.handlers
    return ((h.frame_change_post, on_frame_change), (h.depsgraph_update_post, on_change), (h.load_post, on_change),
            (h.undo_post, on_change), (h.redo_post, on_change))


def register():
    _state["handle"] = bpy.types.SpaceView3D.draw_handler_add(draw_overlay, (), "WINDOW", "POST_PIXEL")
    for handlers, fn in _handler_lists():
        if fn not in handlers:
            handlers.append(fn)


@bpy.app.handlers.persistent
def on_frame_change(scene=None, depsgraph=None):
    request_update()
    # Background mode has no timers: keep the Image current for the compositor during a
    # headless animation render, but only when something uses it (a node, a fake user).
    if bpy.app.background and scene is not None and depsgraph is not None:
        img = bpy.data.images.get(IMAGE_NAME)
        if img is not None and (img.users > 0 or img.use_fake_user) and scene.skeleton_blobs.update_image:
            update_image(depsgraph, quiet=True)


_NOT_BLOB_DATA = (bpy.types.Image, bpy.types.NodeTree, bpy.types.Material, bpy.types.Texture, bpy.types.Text)


@bpy.app.handlers.persistent
def on_change(scene=None, depsgraph=None):
    if depsgraph is not None and hasattr(depsgraph, "updates"):
        ids = [u.id for u in depsgraph.updates]
        # Our own Image update (and a compositor tree or material that uses it) cannot change a
        # blob; reacting to it would re-render the Image forever.
        if ids and all(isinstance(i, _NOT_BLOB_DATA) for i in ids):
            return
    if depsgraph is None and not isinstance(scene, bpy.types.Scene):
        _views.clear()  # load_post (a file path) or undo: regions and data are new
    request_update()


def unregister():
    if _state["handle"] is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_state["handle"], "WINDOW")
        _state["handle"] = None
    for handlers, fn in _handler_lists():
        while fn in handlers:
            handlers.remove(fn)
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    _state["timer"] = False
    _views.clear()
    _image_view.pending, _image_view.result, _image_view.shown = False, None, None
    if _worker["thread"] is not None:
        _jobs.put(None)
        _worker["thread"] = None
