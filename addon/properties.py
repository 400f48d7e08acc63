"""Object.skeleton_blob and Scene.skeleton_blobs. Every float is animatable."""

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..backend.parameters import PARAMETERS
from ..backend.scene import MAX_SAMPLES


def _tag_owner(self, context):
    """A blob setting changed: tag its object (or scene), so that the evaluated depsgraph, and
    through depsgraph_update_post the overlay, the Image and the Live Mesh, see the new value. A
    UI edit tags the ID itself; a Python edit (ob.skeleton_blob.radius = 0.3) tags nothing
    without this."""
    owner = self.id_data
    if owner is not None:
        owner.update_tag()


def _update_callbacks_safe() -> bool:
    """bpy 4.x as a Python module (no Blender binary) segfaults at exit once a property with an
    update callback was registered, even after unregistering at exit: there, Python edits reach
    the operators through gather.current_depsgraph (which tags the blobs) and renders through a
    fresh evaluation, and the callbacks are left out."""
    return bpy.app.version >= (5, 0, 0) or bool(bpy.app.binary_path)


# every blob setting can be overridden in a library override (a linked character's blobs) and animated
# there; blob and scene settings tag their owner when set
OVERRIDE = {"override": {"LIBRARY_OVERRIDABLE"}}
TAG = {**OVERRIDE, "update": _tag_owner} if _update_callbacks_safe() else dict(OVERRIDE)


# The Blender enum of the backend's models (scene.MODELS): identifier = the model's name in
# capitals (model_name() turns it back). The numbers are what .blend files store: never renumber.
MODEL_ITEMS = [
    ("SINGLE_LAYER_SCALED", "Scaled Single Layer",
     "The paper's model: Angelidis et al.'s single layer with the bulge scaled by how much the blobs overlap", 0),
    ("SINGLE_LAYER", "Single Layer", "Angelidis, Jepp and Cani: a bulge of fixed height as soon as blobs touch", 1),
    ("DUAL_LAYER", "Dual Layer", "Gascuel: a rigid core inside a deformable layer; stiffness decides who gives way", 2),
]


def model_name(identifier: str) -> str:
    """The backend's model name (scene.MODELS) of a Model enum identifier."""
    return identifier.lower()


def _ranged(key: str) -> dict:
    """FloatProperty arguments of a backend parameter: its default and range (scene.PARAMETERS)."""
    p = PARAMETERS[key]
    out = {"default": p.default, "min": p.minimum, "soft_max": p.soft_max}
    if p.maximum is not None:
        out["max"] = p.maximum
    return out


DEVICE_ITEMS = [
    ("AUTO", "Automatic", "CUDA when an NVIDIA GPU is present, otherwise the CPU"),
    ("CPU", "CPU", "Render on the CPU (all cores)"),
    ("CUDA", "CUDA", "Render on the first CUDA GPU (falls back to the CPU with a warning)"),
]


LIGHTING_ITEMS = [
    ("AUTO", "Automatic", "The scene's lights and world when it has lights, else the studio light"),
    ("SCENE", "Scene", "The scene's lights and world, with shadows"),
    ("STUDIO", "Studio", "A fixed key and fill light that follow the view, whatever the scene's lights"),
]


class SkeletonBlobObjectSettings(bpy.types.PropertyGroup):
    enabled: BoolProperty(name="Skeleton Blob", **TAG, default=False,
                          description="Make this empty (point skeleton) or curve (line skeleton) a skeleton blob")
    radius: FloatProperty(name="Radius", **_ranged("radius"), unit="LENGTH",
                          description="Surface radius around the skeleton in scene units, before object scale "
                                      "(empties use their largest axis scale)", **TAG)
    color: FloatVectorProperty(name="Color", subtype="COLOR", size=3, default=(0.8, 0.3, 0.2), min=0.0, soft_max=1.0,
                               description="Surface colour (scene linear)", **TAG)
    stiffness: FloatProperty(name="Stiffness", **_ranged("stiffness"),
                             description="Dual layer: stiffness of the rigid layer times its radius (k r0). "
                                         "The stiffer blob gives way less; at most 3 / (Influence - 1)", **TAG)
    influence: FloatProperty(name="Influence", **TAG, **_ranged("influence"),
                             description="Dual layer: influence radius as a multiple of the surface radius (R / r0)")
    material: PointerProperty(name="Material", type=bpy.types.Material,
                              description="The blob's material when the object has no material slot of its own "
                                          "(an empty): its Principled BSDF, else its viewport display colour", **TAG)
    # dynamics (docs/math.md section 13; Object > Skeleton Blobs > Bake Dynamics)
    body: EnumProperty(name="Body", default="NONE", items=(
        ("NONE", "None", "Not simulated, and no collider"),
        ("PASSIVE", "Passive", "A collider that follows its own animation and is not pushed"),
        ("ACTIVE", "Active", "Simulated: pushed by contacts, pulled by gravity")), **OVERRIDE)
    mass: FloatProperty(name="Mass", default=0.0, min=0.0, soft_max=1e4, unit="MASS", **OVERRIDE,
                        description="Mass in kg; 0: the blob's volume times 1000 kg per cubic unit")
    restitution: FloatProperty(name="Restitution", default=0.5, min=0.0, max=1.0, subtype="FACTOR", **OVERRIDE,
                               description="Bounciness: the share of the approaching speed a contact gives back "
                                           "(a pair takes the geometric mean of its two)")
    friction: FloatProperty(name="Friction", default=0.5, min=0.0, max=100.0, soft_max=2.0, **OVERRIDE,
                            description="Coulomb friction (a pair takes the geometric mean of its two)")
    initial_velocity: FloatVectorProperty(name="Initial Velocity", size=3, default=(0.0, 0.0, 0.0),
                                          subtype="VELOCITY", unit="VELOCITY", **OVERRIDE,
                                          description="Velocity at the first frame, in units per second")
    jiggle: FloatProperty(name="Jiggle", default=0.0, min=0.0, max=1000.0, soft_max=20.0, unit="NONE", **OVERRIDE,
                          description="Secondary motion: follow the object's own keyframes through a spring of "
                                      "this frequency (Hz), overshooting and settling; 0: off")
    jiggle_damping: FloatProperty(name="Jiggle Damping", default=0.3, min=0.0, max=100.0, soft_max=2.0, **OVERRIDE,
                                  description="The jiggle spring's damping ratio (1: no overshoot)")
    keyed_action: PointerProperty(name="Keyed Action", type=bpy.types.Action, **OVERRIDE,
                                  description="A jiggling blob's own keyframes, kept by Bake Dynamics as the target "
                                              "of its spring; Clear Dynamics puts them back")


class SkeletonBlobMeshSettings(bpy.types.PropertyGroup):
    """A mesh object made of the blobs (addon/mesh.py): converted once, or live."""
    live: BoolProperty(name="Live", **OVERRIDE, default=False,
                       description="Rebuild this mesh from the blobs whenever the frame or a blob changes "
                                   "(renders with Cycles and EEVEE; exporters and Alembic/USD write it per frame)")
    voxel: FloatProperty(name="Voxel Size", default=0.0, min=0.0, soft_max=1.0, unit="LENGTH", precision=4,
                         description="Lattice spacing of the mesh (0: the smallest blob radius / 16)", **OVERRIDE)
    separate: BoolProperty(name="Separate Blobs", default=False,
                           description="Each blob a closed shell of its own, meeting the others on the contact "
                                       "surfaces (else one shell around the union)", **OVERRIDE)
    velocity: BoolProperty(name="Velocity", **OVERRIDE, default=True,
                           description="A 'velocity' attribute from the skeletons' motion since the previous "
                                       "frame, which Cycles' motion blur reads (the topology changes every frame)")


class SkeletonBlobSceneSettings(bpy.types.PropertyGroup):
    model: EnumProperty(name="Model", items=MODEL_ITEMS, default="SINGLE_LAYER_SCALED",
                        description="How colliding blobs deform", **TAG)
    c: FloatProperty(name="Start (c)", **_ranged("c"),
                     description="Single layers: the other blob's field value where the bulge begins; "
                                 "lower is wider", **TAG)
    m: FloatProperty(name="Peak (m)", **TAG, **_ranged("m"),
                     description="Single layers: the other blob's field value at the top of the bulge (c < m < iso)")
    h: FloatProperty(name="Height (h)", **_ranged("h"),
                     description="Single layers: height of the bulge in field units", **TAG)
    iso: FloatProperty(name="Iso Value", **_ranged("iso"),
                       description="Single layers: the field value of the surface (greater than m)", **TAG)
    kappa: FloatProperty(name="Full Compression", **_ranged("kappa"),
                         description="Scaled single layer: compression (fraction of the radius) at which the "
                                     "bulge reaches full size", **TAG)
    a: FloatProperty(name="Bulge Amplitude (a)", **_ranged("a"),
                     description="Dual layer: bulge height as a fraction of the compression", **TAG)
    w_ratio: FloatProperty(name="Bulge Width", **_ranged("w_ratio"),
                           description="Dual layer: bulge width as a multiple of the deformed blob's radius", **TAG)
    preserve_volume: BoolProperty(name="Preserve Volume", default=False,
                                  description="Scale each blob's bulges so that it keeps its volume at rest however "
                                              "hard it is pressed (squash and stretch); costs a few volume integrals "
                                              "per changed frame", **TAG)
    use_scene_meshes: BoolProperty(name="Scene Meshes", default=True,
                                   description="Draw the scene's meshes (and curves, text, instances) beside the "
                                               "blobs, hiding and shadowing them; off: the blobs alone, for "
                                               "compositing over another engine's render", **TAG)
    lighting: EnumProperty(name="Lighting", items=LIGHTING_ITEMS, default="AUTO",
                           description="What lights the blobs", **TAG)
    world_occlusion: BoolProperty(name="World Occlusion", default=True,
                                  description="The blobs shadow the world's light (one ambient occlusion ray per "
                                              "sample); off is faster", **TAG)
    device: EnumProperty(name="Device", items=DEVICE_ITEMS, default="AUTO",
                         description="Where the ray casting runs", **TAG)
    samples: IntProperty(name="Render Samples", default=8, min=1, max=MAX_SAMPLES,
                         description="Antialiasing samples per pixel for F12 and animation renders", **TAG)
    viewport_samples: IntProperty(name="Viewport Samples", **TAG, default=1, min=1, max=16,
                                  description="Antialiasing samples per pixel in the viewport overlay and the Image")
    step_scale: FloatProperty(name="Step Scale", default=1.0, min=0.05, max=4.0,
                              description="Marching step as a multiple of the default (smallest radius / 8); "
                                          "smaller finds thinner features, larger is faster", **TAG)
    marching: EnumProperty(name="Marching", default="PAPER", items=(
        ("PAPER", "Paper", "The paper's fixed step: fast, may miss features thinner than a step"),
        ("EXACT", "Exact", "Passes only stretches of the ray a bound of the fields proves free: no surface "
                           "thicker than a thousandth of the smallest radius is missed, at about the paper "
                           "step's ray casting time")), **TAG)
    dynamics_substeps: IntProperty(name="Substeps", default=8, min=1, max=4096, **OVERRIDE,
                                   description="Simulation steps per frame at least (stiff contacts take more)")
    contact_stiffness: FloatProperty(name="Contact Stiffness", default=1.0e7, min=1.0, soft_max=1.0e9, **OVERRIDE,
                                     description="How hard blobs push back, N per square unit (a Young's modulus: "
                                                 "1e7 is a soft rubber)")
    use_ground: BoolProperty(name="Ground", default=False, **OVERRIDE,
                             description="A ground plane that active blobs rest on")
    ground_height: FloatProperty(name="Ground Height", default=0.0, unit="LENGTH", **OVERRIDE,
                                 description="The ground plane's height (z)")
    ground_restitution: FloatProperty(name="Ground Restitution", default=0.5, min=0.0, max=1.0, subtype="FACTOR",
                                      **OVERRIDE, description="The ground's bounciness")
    ground_friction: FloatProperty(name="Ground Friction", default=0.5, min=0.0, max=100.0, soft_max=2.0,
                                   **OVERRIDE, description="The ground's Coulomb friction")
    linear_damping: FloatProperty(name="Damping Translation", default=0.04, min=0.0, max=1.0, subtype="FACTOR",
                                  **OVERRIDE, description="The share of its speed a blob loses per second")
    angular_damping: FloatProperty(name="Damping Rotation", default=0.1, min=0.0, max=1.0, subtype="FACTOR",
                                   **OVERRIDE, description="The share of its turning speed a blob loses per second "
                                                           "(rolling has no friction of its own)")
    show_overlay: BoolProperty(name="Show Blobs Overlay", default=True,
                               description="Draw the blobs over every 3D viewport", **TAG)
    overlay_scale: FloatProperty(name="Overlay Resolution", default=1.0, min=0.1, max=1.0, subtype="FACTOR",
                                 description="Resolution of the viewport overlay when the view settles", **TAG)
    moving_scale: FloatProperty(name="Moving Resolution", **TAG, default=0.35, min=0.05, max=1.0, subtype="FACTOR",
                                description="Resolution of the viewport overlay while the view or the scene changes")
    overlay_opacity: FloatProperty(name="Overlay Opacity", default=1.0, min=0.0, max=1.0, subtype="FACTOR",
                                   description="Opacity of the viewport overlay", **TAG)
    update_image: BoolProperty(name="Update Image", **TAG, default=True,
                               description="Keep the 'Skeleton Blobs' image up to date on frame changes and edits")
    image_width: IntProperty(name="Image Width", **TAG, default=512, min=8, max=8192,
                             description="Width of the 'Skeleton Blobs' image (the height follows the render aspect)")


class SkeletonBlobsPreferences(bpy.types.AddonPreferences):
    """Edit > Preferences > Add-ons (Get Extensions) > Skeleton Blobs."""

    bl_idname = __package__.rsplit(".", 1)[0]  # the add-on: skeleton_blobs, or bl_ext.<repo>.skeleton_blobs

    device: EnumProperty(name="Default Device", items=DEVICE_ITEMS, default="AUTO",
                         description="Where scenes whose Device is Automatic render: CUDA when present, the CPU, "
                                     "or CUDA always")
    kernel_cache: StringProperty(name="Kernel Cache", subtype="DIR_PATH", default="",
                                 description="Where the compiled kernels are kept (empty: the extension's user "
                                             "folder). Takes effect at the next start of Blender")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "device")
        layout.prop(self, "kernel_cache")


class SkeletonBlobViewLayerSettings(bpy.types.PropertyGroup):
    use_pass_blob_id: BoolProperty(name="Blob ID", **OVERRIDE, default=True,
                                   description="Render the BlobID pass: the 1-based index of the blob seen, 0 for none")


CLASSES = (SkeletonBlobObjectSettings, SkeletonBlobMeshSettings, SkeletonBlobSceneSettings,
           SkeletonBlobViewLayerSettings, SkeletonBlobsPreferences)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.skeleton_blob = PointerProperty(type=SkeletonBlobObjectSettings, **OVERRIDE)
    bpy.types.Object.skeleton_blobs_mesh = PointerProperty(type=SkeletonBlobMeshSettings, **OVERRIDE)
    bpy.types.Scene.skeleton_blobs = PointerProperty(type=SkeletonBlobSceneSettings, **OVERRIDE)
    bpy.types.ViewLayer.skeleton_blobs = PointerProperty(type=SkeletonBlobViewLayerSettings, **OVERRIDE)


def unregister():
    for owner, name in ((bpy.types.ViewLayer, "skeleton_blobs"), (bpy.types.Scene, "skeleton_blobs"),
                        (bpy.types.Object, "skeleton_blobs_mesh"), (bpy.types.Object, "skeleton_blob")):
        if hasattr(owner, name):
            delattr(owner, name)
    for cls in reversed(CLASSES):
        if cls.is_registered:  # Blender's own shutdown may have gone first
            bpy.utils.unregister_class(cls)
