"""Textured materials on blobs and meshes against Cycles (bpy, CPU, small sizes): each node of a
material's surface evaluated in the engine (docs/math.md 15) as Cycles evaluates it on a UV sphere
of the blob's shape, at zero bounces: the pictures within 15% mean absolute error, and the albedo
(the picture over a flat material's) correlated >= 0.85."""

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from helpers_blender import add_camera, add_light, black_world, new_empty, render_still, sphere_mesh  # noqa: E402

pytestmark = pytest.mark.blender


def principled(name):
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    tree = mat.node_tree
    bsdf = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    return mat, tree, bsdf


def link(tree, a, b):
    tree.links.new(a, b)


def checker(tree, bsdf):
    node = tree.nodes.new("ShaderNodeTexChecker")
    node.inputs["Scale"].default_value = 4.0
    node.inputs["Color1"].default_value = (0.9, 0.2, 0.1, 1.0)
    node.inputs["Color2"].default_value = (0.1, 0.3, 0.8, 1.0)
    link(tree, node.outputs["Color"], bsdf.inputs["Base Color"])


def noise_ramp(tree, bsdf):
    noise = tree.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 3.0
    noise.inputs["Detail"].default_value = 2.5
    noise.inputs["Distortion"].default_value = 0.4
    ramp = tree.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].position, ramp.color_ramp.elements[0].color = 0.35, (0.05, 0.1, 0.6, 1.0)
    ramp.color_ramp.elements[1].position, ramp.color_ramp.elements[1].color = 0.65, (0.95, 0.8, 0.2, 1.0)
    link(tree, noise.outputs["Fac"], ramp.inputs["Fac"])
    link(tree, ramp.outputs["Color"], bsdf.inputs["Base Color"])


def noise_color(tree, bsdf):
    noise = tree.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 2.0
    noise.inputs["Detail"].default_value = 1.0
    link(tree, noise.outputs["Color"], bsdf.inputs["Base Color"])


def object_gradient(tree, bsdf):
    coord = tree.nodes.new("ShaderNodeTexCoord")
    mapping = tree.nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, math.radians(30))
    mapping.inputs["Scale"].default_value = (0.5, 0.5, 0.5)
    grad = tree.nodes.new("ShaderNodeTexGradient")
    mix = tree.nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    mix.inputs[0].default_value = 1.0
    link(tree, coord.outputs["Object"], mapping.inputs["Vector"])
    link(tree, mapping.outputs["Vector"], grad.inputs["Vector"])
    mix.inputs[6].default_value = (0.2, 0.9, 0.4, 1.0)
    link(tree, grad.outputs["Color"], mix.inputs[7])
    link(tree, mix.outputs[2], bsdf.inputs["Base Color"])


def math_separate(tree, bsdf):
    coord = tree.nodes.new("ShaderNodeTexCoord")
    sep = tree.nodes.new("ShaderNodeSeparateXYZ")
    m = tree.nodes.new("ShaderNodeMath")
    m.operation, m.use_clamp = "MULTIPLY_ADD", True
    m.inputs[1].default_value, m.inputs[2].default_value = 0.5, 0.5
    comb = tree.nodes.new("ShaderNodeCombineXYZ")
    comb.inputs["Y"].default_value, comb.inputs["Z"].default_value = 0.3, 0.6
    link(tree, coord.outputs["Normal"], sep.inputs[0])
    link(tree, sep.outputs["Z"], m.inputs[0])
    link(tree, m.outputs[0], comb.inputs["X"])
    link(tree, comb.outputs[0], bsdf.inputs["Base Color"])


def group_hsv(tree, bsdf):
    group = bpy.data.node_groups.new("Stripes", "ShaderNodeTree")
    group.interface.new_socket("Color", in_out="OUTPUT", socket_type="NodeSocketColor")
    group.interface.new_socket("Scale", in_out="INPUT", socket_type="NodeSocketFloat")
    gin, gout = group.nodes.new("NodeGroupInput"), group.nodes.new("NodeGroupOutput")
    tex = group.nodes.new("ShaderNodeTexChecker")
    group.links.new(gin.outputs[0], tex.inputs["Scale"])
    group.links.new(tex.outputs["Color"], gout.inputs[0])
    node = tree.nodes.new("ShaderNodeGroup")
    node.node_tree = group
    node.inputs[0].default_value = 3.0
    hsv = tree.nodes.new("ShaderNodeHueSaturation")
    hsv.inputs["Hue"].default_value = 0.3
    bc = tree.nodes.new("ShaderNodeBrightContrast")
    bc.inputs["Contrast"].default_value = 0.4
    link(tree, node.outputs[0], hsv.inputs["Color"])
    link(tree, hsv.outputs[0], bc.inputs["Color"])
    link(tree, bc.outputs[0], bsdf.inputs["Base Color"])


def mix_shader(tree, bsdf):
    out = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    red, blue = tree.nodes.new("ShaderNodeBsdfDiffuse"), tree.nodes.new("ShaderNodeBsdfDiffuse")
    red.inputs["Color"].default_value, blue.inputs["Color"].default_value = (0.8, 0.1, 0.1, 1), (0.1, 0.2, 0.8, 1)
    tex = tree.nodes.new("ShaderNodeTexChecker")
    tex.inputs["Scale"].default_value = 3.0
    mix = tree.nodes.new("ShaderNodeMixShader")
    link(tree, tex.outputs["Fac"], mix.inputs["Fac"])
    link(tree, red.outputs[0], mix.inputs[1])
    link(tree, blue.outputs[0], mix.inputs[2])
    link(tree, mix.outputs[0], out.inputs["Surface"])


def image_uv(tree, bsdf):
    img = bpy.data.images.get("grid") or bpy.data.images.new("grid", 64, 32)
    img.generated_type = "COLOR_GRID"
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.image = img
    link(tree, tex.outputs["Color"], bsdf.inputs["Base Color"])


def image_generated_closest(tree, bsdf):
    img = bpy.data.images.get("grid") or bpy.data.images.new("grid", 64, 32)
    img.generated_type = "COLOR_GRID"
    coord = tree.nodes.new("ShaderNodeTexCoord")
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.image, tex.interpolation, tex.extension = img, "Closest", "MIRROR"
    link(tree, coord.outputs["Generated"], tex.inputs["Vector"])
    link(tree, tex.outputs["Color"], bsdf.inputs["Base Color"])


def wave_magic(tree, bsdf):
    wave = tree.nodes.new("ShaderNodeTexWave")
    wave.wave_type, wave.rings_direction, wave.wave_profile = "RINGS", "SPHERICAL", "SAW"
    wave.inputs["Scale"].default_value, wave.inputs["Distortion"].default_value = 1.5, 2.0
    magic = tree.nodes.new("ShaderNodeTexMagic")
    magic.turbulence_depth = 3
    mix = tree.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    link(tree, wave.outputs["Fac"], mix.inputs[0])
    mix.inputs[6].default_value = (0.9, 0.6, 0.2, 1.0)
    link(tree, magic.outputs["Color"], mix.inputs[7])
    link(tree, mix.outputs[2], bsdf.inputs["Base Color"])


def voronoi(tree, bsdf):
    cells = tree.nodes.new("ShaderNodeTexVoronoi")
    cells.inputs["Scale"].default_value = 3.0
    edges = tree.nodes.new("ShaderNodeTexVoronoi")
    edges.feature, edges.distance = "F2", "MANHATTAN"
    edges.inputs["Scale"].default_value, edges.inputs["Detail"].default_value = 2.0, 1.5
    edges.inputs["Randomness"].default_value = 0.7
    mix = tree.nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    link(tree, cells.outputs["Color"], mix.inputs[6])
    link(tree, edges.outputs["Distance"], mix.inputs[7])
    mix.inputs[0].default_value = 0.6
    link(tree, mix.outputs[2], bsdf.inputs["Base Color"])


def bricks(tree, bsdf):
    node = tree.nodes.new("ShaderNodeTexBrick")
    node.inputs["Scale"].default_value, node.inputs["Mortar Smooth"].default_value = 3.0, 0.3
    node.inputs["Color1"].default_value, node.inputs["Color2"].default_value = (0.7, 0.2, 0.1, 1), (0.4, 0.3, 0.2, 1)
    node.offset, node.squash, node.squash_frequency = 0.4, 0.8, 3
    link(tree, node.outputs["Color"], bsdf.inputs["Base Color"])


def bump_noise(tree, bsdf):
    noise = tree.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value, noise.inputs["Detail"].default_value = 4.0, 1.0
    bump = tree.nodes.new("ShaderNodeBump")
    bump.inputs["Distance"].default_value, bump.inputs["Strength"].default_value = 0.3, 0.9
    link(tree, noise.outputs["Fac"], bump.inputs["Height"])
    link(tree, bump.outputs["Normal"], bsdf.inputs["Normal"])
    bsdf.inputs["Base Color"].default_value = (0.7, 0.6, 0.5, 1.0)


def bump_checker_inverted(tree, bsdf):
    """A bumped checker's colour over a diffuse, the bump inverted and fed a Geometry normal."""
    out = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    wave = tree.nodes.new("ShaderNodeTexWave")
    wave.inputs["Scale"].default_value, wave.inputs["Distortion"].default_value = 2.0, 0.0
    geometry = tree.nodes.new("ShaderNodeNewGeometry")
    bump = tree.nodes.new("ShaderNodeBump")
    bump.invert = True
    bump.inputs["Distance"].default_value = 0.05
    link(tree, wave.outputs["Fac"], bump.inputs["Height"])
    link(tree, geometry.outputs["Normal"], bump.inputs["Normal"])
    link(tree, bump.outputs["Normal"], diffuse.inputs["Normal"])
    link(tree, wave.outputs["Color"], diffuse.inputs["Color"])
    link(tree, diffuse.outputs[0], out.inputs["Surface"])


def camera_window(tree, bsdf):
    coord = tree.nodes.new("ShaderNodeTexCoord")
    tex = tree.nodes.new("ShaderNodeTexChecker")
    tex.inputs["Scale"].default_value = 1.5
    mix = tree.nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    mix.inputs[0].default_value = 1.0
    link(tree, coord.outputs["Camera"], tex.inputs["Vector"])
    link(tree, tex.outputs["Color"], mix.inputs[6])
    link(tree, coord.outputs["Window"], mix.inputs[7])
    link(tree, mix.outputs[2], bsdf.inputs["Base Color"])


def reflection_geometry(tree, bsdf):
    coord = tree.nodes.new("ShaderNodeTexCoord")
    geometry = tree.nodes.new("ShaderNodeNewGeometry")
    half = tree.nodes.new("ShaderNodeVectorMath")
    half.operation = "MULTIPLY_ADD"
    half.inputs[1].default_value, half.inputs[2].default_value = (0.5, 0.5, 0.5), (0.5, 0.5, 0.5)
    tex = tree.nodes.new("ShaderNodeTexChecker")
    tex.inputs["Scale"].default_value = 2.0
    mix = tree.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    link(tree, coord.outputs["Reflection"], half.inputs[0])
    link(tree, geometry.outputs["Position"], tex.inputs["Vector"])
    link(tree, tex.outputs["Fac"], mix.inputs[0])
    link(tree, half.outputs[0], mix.inputs[6])
    link(tree, geometry.outputs["Incoming"], mix.inputs[7])
    link(tree, mix.outputs[2], bsdf.inputs["Base Color"])


MATERIALS = {"checker": checker, "noise_ramp": noise_ramp, "noise_color": noise_color,
             "object_gradient": object_gradient, "math_separate": math_separate, "group_hsv": group_hsv,
             "mix_shader": mix_shader, "image_uv": image_uv, "image_generated_closest": image_generated_closest,
             "wave_magic": wave_magic, "voronoi": voronoi, "bricks": bricks, "bump_noise": bump_noise,
             "bump_checker_inverted": bump_checker_inverted, "camera_window": camera_window,
             "reflection_geometry": reflection_geometry}
ON_MESH_ONLY = {"image_uv"}  # (a blob's UV is its Generated coordinates: a UV sphere's map is not that)


def ball_scene(textured, on_mesh):
    scene = bpy.context.scene
    mat, tree, bsdf = principled("tex")
    if textured is not None:
        MATERIALS[textured](tree, bsdf)
    ball = new_empty("Ball", (0.0, 0.0, 0.0), 1.0)
    ball.rotation_euler = (0.3, 0.2, 0.5)  # Object coordinates turn with the blob
    ball.skeleton_blob.material = mat
    if textured in ON_MESH_ONLY:  # a UV sphere with its UV map
        bpy.ops.mesh.primitive_uv_sphere_add(segments=96, ring_count=48, radius=1.0)
        mesh = bpy.context.object
        mesh.data.shade_smooth()
    else:
        mesh = sphere_mesh("BallMesh", (0.0, 0.0, 0.0), 1.0)
    mesh.rotation_euler = ball.rotation_euler
    mesh.data.materials.append(mat)
    ball.hide_render = on_mesh  # the engine draws the mesh instead of the blob
    add_light("SUN", (-2.0, -3.0, 4.0), target=(0.0, 0.0, 0.0), energy=3.0, angle=math.radians(3))
    black_world(scene, (0.05, 0.05, 0.05))
    scene.skeleton_blobs.lighting = "SCENE"
    scene.skeleton_blobs.device = "CPU"
    add_camera(loc=(0.0, -5.0, 0.0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 80, 80, 100
    return scene


@pytest.mark.parametrize("on_mesh", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["blob", "mesh"])
@pytest.mark.parametrize("textured", list(MATERIALS))
def test_a_textured_material_matches_cycles(addon, tmp_path, textured, on_mesh):
    if textured in ON_MESH_ONLY and not on_mesh:
        pytest.skip("a mesh's UV map")
    scene = ball_scene(textured, on_mesh)
    ours = render_still(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 16, meshes=on_mesh)
    cycles = render_still(scene, "CYCLES", tmp_path / "cycles.exr", 64)
    both = (ours[..., 3] > 0.999) & (cycles[..., 3] > 0.999)
    assert both.sum() > 1200
    err = np.abs(ours[..., :3] - cycles[..., :3])[both].mean() / cycles[..., :3][both].mean()
    # the albedo: the picture over the same scene's with a flat white material (and no bump: a
    # Bump's pattern is in the shading)
    bsdf = next(n for n in bpy.data.materials["tex"].node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    out = next(n for n in bpy.data.materials["tex"].node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    tree = bpy.data.materials["tex"].node_tree
    for lk in list(bsdf.inputs["Base Color"].links) + list(bsdf.inputs["Normal"].links) + list(
            out.inputs["Surface"].links):
        tree.links.remove(lk)
    tree.links.new(bsdf.outputs[0], out.inputs["Surface"])
    bsdf.inputs["Base Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    flat_ours = render_still(scene, "SKELETON_BLOBS", tmp_path / "flat_ours.exr", 16, meshes=on_mesh)
    flat_cycles = render_still(scene, "CYCLES", tmp_path / "flat_cycles.exr", 64)
    lit = both & (flat_cycles[..., :3].mean(-1) > 0.05) & (flat_ours[..., :3].mean(-1) > 0.05)
    if textured.startswith("bump"):  # a Bump's pattern is in the shading: what it changes, not a ratio
        a_ours, a_cyc = (ours - flat_ours)[..., :3][both], (cycles - flat_cycles)[..., :3][both]
    else:
        a_ours = (ours[..., :3] / np.maximum(flat_ours[..., :3], 1e-6))[lit]
        a_cyc = (cycles[..., :3] / np.maximum(flat_cycles[..., :3], 1e-6))[lit]
    corr = np.corrcoef(a_ours.ravel(), a_cyc.ravel())[0, 1]
    print(f"{textured} on a {'mesh' if on_mesh else 'blob'}: relative MAE {err:.3f}, albedo correlation {corr:.3f} "
          f"(albedo spread {a_cyc.std():.3f})")
    assert a_cyc.std() > (0.02 if textured.startswith("bump") else 0.05)  # a pattern, not a flat colour
    assert err <= 0.15 and corr >= 0.85, (err, corr)


def test_images_are_read_from_disk_packed_or_missing(addon, tmp_path):
    """An image on disk and packed reads as the generated one it was saved from (linearised from
    sRGB); a missing file is magenta, as Cycles shows it, and named; an unchanged image keeps its
    texels' array (the renderer uploads it once)."""
    from skeleton_blobs.addon.gather.nodes import MISSING, image_texels

    grid = bpy.data.images.new("grid", 16, 8)
    grid.generated_type = "COLOR_GRID"
    first, note = image_texels(grid)
    assert note is None and first.shape == (8, 16, 4) and image_texels(grid)[0] is first
    path = str(tmp_path / "grid.png")
    grid.save(filepath=path)
    disk = bpy.data.images.load(path)
    texels, _ = image_texels(disk)
    assert np.abs(texels - first).max() < 2e-3
    disk.pack()
    assert np.abs(image_texels(disk)[0] - first).max() < 2e-3
    gone = bpy.data.images.new("gone", 4, 4)
    gone.source, gone.filepath = "FILE", str(tmp_path / "nowhere.png")
    texels, note = image_texels(gone)
    assert texels is MISSING and "cannot be read" in note


def test_a_broken_value_in_a_material_falls_back_and_is_named(addon):
    """A script's NaN in a node's input: the material falls back to its viewport colour, named,
    and the frame still renders."""
    from skeleton_blobs.addon.gather.nodes import compile_material

    mat, tree, bsdf = principled("broken")
    checker(tree, bsdf)
    tex = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeTexChecker")
    tex.inputs["Scale"].default_value = float("nan")
    program, unread = compile_material(mat)
    assert program is None and "not a finite number" in unread[0]


@pytest.mark.slow  # (Cycles' renders; tests/test_shaders.py checks the corners' coordinates in the fast tier)
def test_the_live_mesh_carries_the_blobs_coordinates_to_cycles(addon, tmp_path):
    """Two textured blobs pressed together, turned: Cycles renders their Live Mesh (its material
    copies reading the corners' blob_generated / blob_object attributes and the blob UV map) as
    the engine renders the blobs: the same pattern, within 15%; editing the material follows."""
    scene = bpy.context.scene
    mat_a, tree_a, bsdf_a = principled("object checker and noise")
    coord = tree_a.nodes.new("ShaderNodeTexCoord")
    check = tree_a.nodes.new("ShaderNodeTexChecker")
    check.inputs["Scale"].default_value = 3.0
    check.inputs["Color1"].default_value, check.inputs["Color2"].default_value = (0.9, 0.3, 0.1, 1), (0.1, 0.3, 0.8, 1)
    noise = tree_a.nodes.new("ShaderNodeTexNoise")  # its Vector unlinked: Generated coordinates
    noise.inputs["Scale"].default_value = 3.0
    mix = tree_a.nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    mix.inputs[0].default_value = 0.7
    link(tree_a, coord.outputs["Object"], check.inputs["Vector"])
    link(tree_a, check.outputs["Color"], mix.inputs[6])
    link(tree_a, noise.outputs["Color"], mix.inputs[7])
    link(tree_a, mix.outputs[2], bsdf_a.inputs["Base Color"])
    mat_b, tree_b, bsdf_b = principled("uv grid")
    image_uv(tree_b, bsdf_b)
    a = new_empty("A", (-0.75, 0.0, 0.0), 1.0)
    b = new_empty("B", (0.75, 0.0, 0.1), 0.9)
    a.rotation_euler, b.rotation_euler = (0.3, 0.2, 0.5), (-0.4, 0.6, 0.1)
    a.skeleton_blob.material, b.skeleton_blob.material = mat_a, mat_b
    add_light("SUN", (-2.0, -3.0, 4.0), target=(0.0, 0.0, 0.0), energy=3.0, angle=math.radians(3))
    black_world(scene, (0.05, 0.05, 0.05))
    scene.skeleton_blobs.lighting, scene.skeleton_blobs.device = "SCENE", "CPU"
    add_camera(loc=(0.0, -6.0, 0.0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 120, 80, 100
    bpy.ops.skeleton_blobs.add_live_mesh(voxel=0.03)
    live = bpy.context.object
    me = live.data
    # what the materials read: Object (the checker), Generated (the noise's default), UVs (the image's)
    assert {"blob_generated", "blob_object"} <= set(me.attributes.keys()) and me.uv_layers.get("UVMap")
    assert "blob_normal" not in me.attributes
    assert [m.name for m in me.materials] == ["object checker and noise (mesh)", "uv grid"]  # (an image reads UVs)
    live.hide_render = True
    ours = render_still(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 16)
    live.hide_render = False
    cycles = render_still(scene, "CYCLES", tmp_path / "cycles.exr", 64)
    both = (ours[..., 3] > 0.999) & (cycles[..., 3] > 0.999)
    assert both.sum() > 2500
    err = np.abs(ours[..., :3] - cycles[..., :3])[both].mean() / cycles[..., :3][both].mean()
    corr = np.corrcoef(ours[..., :3][both].ravel(), cycles[..., :3][both].ravel())[0, 1]
    print(f"live mesh against the blobs: relative MAE {err:.3f}, correlation {corr:.3f}")
    assert err <= 0.15 and corr >= 0.9, (err, corr)
    # the material edited: the mesh's copy is made again, and the slot follows
    check.inputs["Scale"].default_value = 6.0
    scene.frame_set(scene.frame_current)
    copy = me.materials[0]
    assert copy.name == "object checker and noise (mesh)"
    copied = next(n for n in copy.node_tree.nodes if n.bl_idname == "ShaderNodeTexChecker")
    assert copied.inputs["Scale"].default_value == 6.0


def alpha_constant(tree, bsdf):
    bsdf.inputs["Alpha"].default_value = 0.45
    bsdf.inputs["Base Color"].default_value = (0.9, 0.4, 0.1, 1.0)


def alpha_cutout(tree, bsdf):
    tex = tree.nodes.new("ShaderNodeTexChecker")
    tex.inputs["Scale"].default_value = 3.0
    link(tree, tex.outputs["Fac"], bsdf.inputs["Alpha"])
    bsdf.inputs["Base Color"].default_value = (0.2, 0.7, 0.3, 1.0)


def transparent_mix(tree, bsdf):
    out = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    noise = tree.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 3.0
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (0.3, 0.4, 0.9, 1.0)
    mix = tree.nodes.new("ShaderNodeMixShader")
    link(tree, noise.outputs["Fac"], mix.inputs["Fac"])
    link(tree, tree.nodes.new("ShaderNodeBsdfTransparent").outputs[0], mix.inputs[1])
    link(tree, diffuse.outputs[0], mix.inputs[2])
    link(tree, mix.outputs[0], out.inputs["Surface"])


@pytest.mark.slow  # (Cycles' renders; tests/test_shaders.py counts the surfaces in the fast tier)
@pytest.mark.parametrize("kind", [alpha_constant, alpha_cutout, transparent_mix], ids=lambda f: f.__name__)
def test_alpha_is_blended_along_the_ray_as_cycles(addon, tmp_path, kind):
    """A partly transparent blob in front of an opaque one (and of the transparent film): its near
    and far sides and what lies behind them blended as Cycles blends them at zero bounces, colour
    and film alpha within 15%. (The light casts no shadow: the engine's shadows of partly
    transparent surfaces are full, and named.)"""
    from skeleton_blobs.addon.gather.looks import material_unread

    scene = bpy.context.scene
    mat, tree, bsdf = principled("glass")
    kind(tree, bsdf)
    front = new_empty("Front", (-0.4, -1.0, 0.1), 1.0)
    front.rotation_euler = (0.3, 0.2, 0.5)
    front.skeleton_blob.material = mat
    back = new_empty("Back", (0.9, 1.5, -0.2), 1.0)
    back.skeleton_blob.material = material_of_color("behind", (0.8, 0.8, 0.75))
    for ob, name in ((front, "FrontMesh"), (back, "BackMesh")):
        mesh = sphere_mesh(name, tuple(ob.location), 1.0)
        mesh.rotation_euler = ob.rotation_euler
        mesh.data.materials.append(ob.skeleton_blob.material)
    sun = add_light("SUN", (-2.0, -3.0, 4.0), target=(0.0, 0.0, 0.0), energy=3.0, angle=math.radians(3))
    sun.data.use_shadow = False
    black_world(scene, (0.05, 0.05, 0.05))
    scene.skeleton_blobs.lighting, scene.skeleton_blobs.device = "SCENE", "CPU"
    add_camera(loc=(0.0, -7.0, 0.0))
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 96, 80, 100
    ours = render_still(scene, "SKELETON_BLOBS", tmp_path / "ours.exr", 16)
    cycles = render_still(scene, "CYCLES", tmp_path / "cycles.exr", 64)
    seen = (ours[..., 3] > 0.01) | (cycles[..., 3] > 0.01)
    assert seen.sum() > 1500 and (cycles[..., 3][seen] < 0.95).mean() > 0.1  # see-through, not opaque
    err = np.abs(ours - cycles)[seen].mean() / cycles[seen].mean()
    corr = np.corrcoef(ours[seen].ravel(), cycles[seen].ravel())[0, 1]
    print(f"{kind.__name__}: relative MAE {err:.3f} (film alpha {np.abs(ours - cycles)[seen][:, 3].mean():.3f}), "
          f"correlation {corr:.3f}")
    assert err <= 0.15 and corr >= 0.9, (err, corr)
    assert any("transparent shadows" in note for note in material_unread(mat))


def material_of_color(name, color):
    mat, _, bsdf = principled(name)
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    return mat
