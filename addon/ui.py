"""Panels: Object and Scene properties, a "Blobs" tab in the 3D viewport sidebar, a header toggle,
the render engine's Film and pass panels, and Blender's own panels that the engine honours."""

import bpy

from .engine import ENGINE
from .operators import SKELETON_BLOBS_OT_turntable, SKELETON_BLOBS_OT_update_image

# Blender's own panels whose settings the engine honours, as external engines list themselves in
# their COMPAT_ENGINES: cameras, lights, materials and the world. Names missing from a Blender
# version are skipped; each panel of a (Cycles panel, EEVEE panel) pair of FALLBACK_PANELS is
# taken from Cycles when the Cycles add-on is enabled, else from EEVEE.
COMPAT_PANELS = (
    "RENDER_PT_format", "RENDER_PT_format_presets", "RENDER_PT_frame_range", "RENDER_PT_time_stretching",
    "RENDER_PT_output", "RENDER_PT_output_color_management", "RENDER_PT_encoding", "RENDER_PT_encoding_video",
    "RENDER_PT_encoding_audio", "RENDER_PT_post_processing", "RENDER_PT_stamp", "RENDER_PT_stamp_note",
    "RENDER_PT_stamp_burn", "RENDER_PT_color_management", "RENDER_PT_color_management_curves",
    "RENDER_PT_color_management_display_settings", "RENDER_PT_color_management_working_space",
    "RENDER_PT_color_management_advanced", "RENDER_PT_color_management_white_balance",
    "VIEWLAYER_PT_layer", "VIEWLAYER_PT_layer_passes",
    "DATA_PT_context_camera", "DATA_PT_lens", "DATA_PT_camera", "DATA_PT_camera_dof", "DATA_PT_camera_dof_aperture",
    "DATA_PT_camera_display", "DATA_PT_camera_safe_areas", "DATA_PT_camera_background_image",
    "DATA_PT_context_light", "DATA_PT_light", "DATA_PT_spot", "EEVEE_MATERIAL_PT_context_material",
    "WORLD_PT_context_world",
)
FALLBACK_PANELS = (
    (("CYCLES_LIGHT_PT_light", "CYCLES_LIGHT_PT_beam_shape", "CYCLES_LIGHT_PT_settings"), ("DATA_PT_EEVEE_light",)),
    (("CYCLES_MATERIAL_PT_surface",), ("EEVEE_MATERIAL_PT_surface",)),
    (("CYCLES_WORLD_PT_surface",), ("EEVEE_WORLD_PT_surface",)),
)
_MISSING = object()
_added = []  # (panel, the COMPAT_ENGINES it had as its own, or _MISSING): what unregister restores


def honoured_panels() -> list:
    """The names of Blender's panels the engine is listed in (COMPAT_PANELS, and from each pair of
    FALLBACK_PANELS the Cycles panels when Cycles is there, else EEVEE's)."""
    names = [n for n in COMPAT_PANELS if hasattr(bpy.types, n)]
    for cycles, eevee in FALLBACK_PANELS:
        present = [n for n in cycles if hasattr(bpy.types, n)]
        names += present or [n for n in eevee if hasattr(bpy.types, n)]
    return names


def add_to_compat_panels():
    """List the engine in each honoured panel's COMPAT_ENGINES, a set of that panel's own: Cycles
    shares one set among all its panels, so adding to it would show Sampling, Light Paths and the
    rest of Cycles' interface, none of which the engine reads."""
    for name in honoured_panels():
        panel = getattr(bpy.types, name)
        engines = getattr(panel, "COMPAT_ENGINES", None)
        if not isinstance(engines, set) or ENGINE in engines:
            continue
        _added.append((panel, panel.__dict__.get("COMPAT_ENGINES", _MISSING)))
        panel.COMPAT_ENGINES = set(engines) | {ENGINE}


def remove_from_compat_panels():
    while _added:
        panel, own = _added.pop()
        if own is _MISSING:
            if "COMPAT_ENGINES" in panel.__dict__:
                delattr(panel, "COMPAT_ENGINES")
        else:
            panel.COMPAT_ENGINES = own



def _wrap(text, width):
    import textwrap

    return textwrap.wrap(text, width) or [""]


def draw_object_settings(layout, ob, scene):
    s = ob.skeleton_blob
    layout.use_property_split = True
    layout.use_property_decorate = True  # keyframe dots
    col = layout.column()
    col.active = s.enabled
    col.prop(s, "radius")
    col.prop(s, "color")
    if ob.type == "EMPTY" or not ob.material_slots:
        col.prop(s, "material")
    if scene.skeleton_blobs.model == "DUAL_LAYER":
        col.prop(s, "stiffness")
        col.prop(s, "influence")
    layout.prop(ob, "pass_index", text="Pass Index")


def draw_scene_settings(layout, scene):
    s = scene.skeleton_blobs
    layout.use_property_split = True
    layout.use_property_decorate = True
    layout.prop(s, "model")
    col = layout.column(align=True)
    if s.model == "DUAL_LAYER":
        col.prop(s, "a")
        col.prop(s, "w_ratio")
    else:
        col.prop(s, "c")
        col.prop(s, "m")
        col.prop(s, "h")
        col.prop(s, "iso")
        if s.model == "SINGLE_LAYER_SCALED":
            col.prop(s, "kappa")
    layout.prop(s, "preserve_volume")
    layout.prop(s, "lighting")
    row = layout.row()
    row.active = s.lighting != "STUDIO"
    row.prop(s, "world_occlusion")
    layout.prop(s, "use_scene_meshes")


def draw_quality(layout, scene):
    s = scene.skeleton_blobs
    layout.use_property_split = True
    layout.use_property_decorate = False
    layout.prop(s, "device")
    col = layout.column(align=True)
    col.prop(s, "samples")
    col.prop(s, "viewport_samples")
    layout.prop(s, "marching")
    row = layout.row()
    row.active = s.marching == "PAPER"  # exact marching does not depend on the step
    row.prop(s, "step_scale")


def draw_output(layout, scene):
    s = scene.skeleton_blobs
    layout.use_property_split = True
    layout.use_property_decorate = False
    layout.prop(s, "show_overlay")
    col = layout.column(align=True)
    col.active = s.show_overlay
    col.prop(s, "overlay_scale")
    col.prop(s, "moving_scale")
    col.prop(s, "overlay_opacity")
    layout.prop(s, "update_image")
    row = layout.row()
    row.active = s.update_image
    row.prop(s, "image_width")
    layout.operator(SKELETON_BLOBS_OT_update_image.bl_idname, icon="IMAGE_DATA")
    layout.operator(SKELETON_BLOBS_OT_turntable.bl_idname, icon="FILE_MOVIE")


class EnginePanel:
    """A Properties panel shown only with this render engine."""

    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    COMPAT_ENGINES = {ENGINE}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES


class SKELETON_BLOBS_PT_film(EnginePanel, bpy.types.Panel):
    bl_label = "Film"
    bl_context = "render"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(context.scene.render, "film_transparent", text="Transparent")
        if not context.scene.render.film_transparent:
            layout.label(text="The world's colour is seen behind the blobs", icon="WORLD")


class SKELETON_BLOBS_PT_motion_blur(EnginePanel, bpy.types.Panel):
    """Render Properties > Motion Blur, as the engine reads it: the shutter, its position and its
    curve (each time sample is its own collision)."""

    bl_label = "Motion Blur"
    bl_context = "render"
    bl_options = {"DEFAULT_CLOSED"}

    def draw_header(self, context):
        self.layout.prop(context.scene.render, "use_motion_blur", text="")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        rd = context.scene.render
        layout.active = rd.use_motion_blur
        layout.prop(rd, "motion_blur_position", text="Position")
        layout.prop(rd, "motion_blur_shutter")
        layout.label(text="Time samples: one per render sample, up to 64", icon="INFO")


class SKELETON_BLOBS_PT_motion_blur_curve(EnginePanel, bpy.types.Panel):
    bl_label = "Shutter Curve"
    bl_context = "render"
    bl_parent_id = "SKELETON_BLOBS_PT_motion_blur"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        rd = context.scene.render
        self.layout.active = rd.use_motion_blur
        self.layout.template_curve_mapping(rd, "motion_blur_shutter_curve")


class SKELETON_BLOBS_PT_layer_passes(EnginePanel, bpy.types.Panel):
    bl_label = "Data"
    bl_context = "view_layer"
    bl_parent_id = "VIEWLAYER_PT_layer_passes"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        vl = context.view_layer
        col = layout.column(heading="Include", align=True)
        col.label(text="Combined (always)")
        col.prop(vl, "use_pass_z")
        col.prop(vl, "use_pass_normal")
        col.prop(vl, "use_pass_object_index")
        col.prop(vl.skeleton_blobs, "use_pass_blob_id")


class SKELETON_BLOBS_PT_object(bpy.types.Panel):
    bl_label = "Skeleton Blob"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type in {"EMPTY", "CURVE"}

    def draw_header(self, context):
        self.layout.prop(context.object.skeleton_blob, "enabled", text="")

    def draw(self, context):
        draw_object_settings(self.layout, context.object, context.scene)


class SKELETON_BLOBS_PT_object_dynamics(bpy.types.Panel):
    bl_label = "Dynamics"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"
    bl_parent_id = "SKELETON_BLOBS_PT_object"

    def draw(self, context):
        s = context.object.skeleton_blob
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.active = s.enabled
        layout.prop(s, "body")
        col = layout.column()
        col.active = s.body != "NONE"
        col.prop(s, "restitution")
        col.prop(s, "friction")
        sub = col.column()
        sub.active = s.body == "ACTIVE"
        sub.prop(s, "mass")
        sub.prop(s, "initial_velocity")
        sub.prop(s, "jiggle")
        row = sub.row()
        row.active = s.jiggle > 0.0
        row.prop(s, "jiggle_damping")
        row = layout.row(align=True)
        row.operator("skeleton_blobs.bake_dynamics")
        row.operator("skeleton_blobs.clear_dynamics")


class SKELETON_BLOBS_PT_scene_dynamics(bpy.types.Panel):
    bl_label = "Dynamics"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "scene"
    bl_parent_id = "SKELETON_BLOBS_PT_scene"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.skeleton_blobs
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(s, "dynamics_substeps")
        layout.prop(s, "contact_stiffness")
        col = layout.column(align=True)
        col.prop(s, "linear_damping")
        col.prop(s, "angular_damping")
        layout.prop(s, "use_ground")
        col = layout.column()
        col.active = s.use_ground
        col.prop(s, "ground_height")
        col.prop(s, "ground_restitution")
        col.prop(s, "ground_friction")
        layout.operator("skeleton_blobs.bake_dynamics")


class SKELETON_BLOBS_PT_scene(bpy.types.Panel):
    bl_label = "Skeleton Blobs"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "scene"

    def draw(self, context):
        draw_scene_settings(self.layout, context.scene)


class SKELETON_BLOBS_PT_scene_quality(bpy.types.Panel):
    bl_label = "Quality"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "scene"
    bl_parent_id = "SKELETON_BLOBS_PT_scene"

    def draw(self, context):
        draw_quality(self.layout, context.scene)


class SKELETON_BLOBS_PT_scene_output(bpy.types.Panel):
    bl_label = "Viewport and Image"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "scene"
    bl_parent_id = "SKELETON_BLOBS_PT_scene"

    def draw(self, context):
        draw_output(self.layout, context.scene)


class SKELETON_BLOBS_PT_sidebar(bpy.types.Panel):
    bl_label = "Skeleton Blobs"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Blobs"

    def draw(self, context):
        layout = self.layout
        from .live import overlay

        error = overlay.last_error()
        if error:
            box = layout.box()
            box.alert = True
            for i, line in enumerate(_wrap(error, 48)):
                box.label(text=line, icon="ERROR" if i == 0 else "BLANK1")
        ob = context.object
        if ob is not None and ob.type in {"EMPTY", "CURVE"}:
            box = layout.box()
            box.prop(ob.skeleton_blob, "enabled", text=f"{ob.name} is a blob")
            draw_object_settings(box, ob, context.scene)
        else:
            row = layout.row(align=True)
            row.operator("skeleton_blobs.add_point_blob", icon="MESH_UVSPHERE")
            row.operator("skeleton_blobs.add_line_blob", icon="CURVE_PATH")
        draw_scene_settings(layout, context.scene)


class SidebarSubpanel:
    """A closed-by-default subpanel of the sidebar's Blobs panel."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Blobs"
    bl_parent_id = "SKELETON_BLOBS_PT_sidebar"
    bl_options = {"DEFAULT_CLOSED"}


class SKELETON_BLOBS_PT_sidebar_output(SidebarSubpanel, bpy.types.Panel):
    bl_label = "Viewport and Image"

    def draw(self, context):
        draw_quality(self.layout, context.scene)
        draw_output(self.layout, context.scene)


class SKELETON_BLOBS_PT_sidebar_mesh(SidebarSubpanel, bpy.types.Panel):
    bl_label = "Mesh"

    def draw(self, context):
        layout = self.layout
        col = layout.column(align=True)
        col.operator("skeleton_blobs.convert_to_mesh", icon="MESH_DATA")
        col.operator("skeleton_blobs.add_live_mesh", icon="MOD_REMESH")
        col.operator("skeleton_blobs.bake_mesh", icon="EXPORT")
        ob = context.object
        if ob is not None and ob.type == "MESH" and ob.skeleton_blobs_mesh.live:
            box = layout.box()
            box.label(text=ob.name, icon="MOD_REMESH")
            settings = ob.skeleton_blobs_mesh
            box.prop(settings, "live")
            box.prop(settings, "voxel")
            box.prop(settings, "separate")
            box.prop(settings, "velocity")


def header_toggle(self, context):
    s = getattr(context.scene, "skeleton_blobs", None)
    if s is not None:
        self.layout.prop(s, "show_overlay", text="", icon="META_BALL")


CLASSES = (SKELETON_BLOBS_PT_film, SKELETON_BLOBS_PT_motion_blur, SKELETON_BLOBS_PT_motion_blur_curve,
           SKELETON_BLOBS_PT_layer_passes, SKELETON_BLOBS_PT_object, SKELETON_BLOBS_PT_object_dynamics,
           SKELETON_BLOBS_PT_scene, SKELETON_BLOBS_PT_scene_quality, SKELETON_BLOBS_PT_scene_dynamics,
           SKELETON_BLOBS_PT_scene_output, SKELETON_BLOBS_PT_sidebar, SKELETON_BLOBS_PT_sidebar_output,
           SKELETON_BLOBS_PT_sidebar_mesh)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_HT_header.append(header_toggle)
    add_to_compat_panels()


def unregister():
    remove_from_compat_panels()
    bpy.types.VIEW3D_HT_header.remove(header_toggle)
    for cls in reversed(CLASSES):
        if cls.is_registered:  # Blender's own shutdown may have gone first
            bpy.utils.unregister_class(cls)
