"""Build, bake and render the PRT Baker demo scene (headless, the bpy module).

    .venv/bin/python scripts/demo.py [--out DIR] [--samples N] [--order N]

Steps (≈1–2 minutes on 2 cores):

1. build the scene: Suzanne (Subdivision level 1, smooth, Diffuse BSDF) over a ground grid, a
   block resting on the ground (its foot line on grid vertices: surfaces in contact), a
   bundled HDRI (``studiolights/world/forest.exr``) through a rotated Mapping node, a camera;
   save ``demo_scene.blend``;
2. bake it headless through the add-on's CLI handler (``blender -c prt_bake … --preview``,
   called as a function) into ``demo_baked.blend``: shadowed transfer, EEVEE preview set up;
3. render the PRT preview with EEVEE and the same scene with Cycles (the original Diffuse
   materials, same HDRI, direct light only: diffuse bounces 0, which is what shadowed PRT
   models), and write ``demo_compare.png``: EEVEE PRT preview (left) | Cycles (right);
4. the LDPRT panel (``docs/ldprt.md``): one bone of an armature turns Suzanne's head after the
   bake; the same posed Suzanne under the PRT preview (its transfer is frozen in the rest pose),
   the LDPRT preview with 1 and with 3 lobes (``prt.fit_ldprt``: the lobes' axes follow the
   deformation) and Cycles, in ``demo_ldprt.png`` (PRT | LDPRT 1 | LDPRT 3 | Cycles), with each
   preview's mean difference to Cycles on Suzanne.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time

import bpy
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REPO_MODULE = "prt_demo"
HDRI = "forest.exr"
HDRI_ROTATION_Z = math.radians(67.5)   # puts the forest's bright sky front-left of the camera
RES = (480, 320)
OBJECTS = ("Suzanne", "Block", "Ground")  # baked jointly (Suzanne floats ~1 cm above the ground)


def log(msg):
    print(f"demo: {msg}", file=sys.stderr, flush=True)


def enable_addon():
    """Enable this checkout as an extension (``bl_ext.prt_demo.prt_baker``), as the tests do."""
    import addon_utils

    prefs = bpy.context.preferences
    prefs.use_preferences_save = False          # never write the user's preferences
    repo_dir = tempfile.mkdtemp(prefix="prt_demo_repo_")
    os.symlink(ROOT, os.path.join(repo_dir, "prt_baker"))
    if REPO_MODULE not in {r.module for r in prefs.extensions.repos}:
        prefs.extensions.repos.new(name=REPO_MODULE, module=REPO_MODULE, custom_directory=repo_dir,
                                   source="USER")

    def _raise(ex):
        raise ex

    mod = addon_utils.enable(f"bl_ext.{REPO_MODULE}.prt_baker", default_set=True, handle_error=_raise)
    if mod is None:
        raise RuntimeError("could not enable the PRT Baker add-on from this checkout")
    return mod


def diffuse_material(name, color):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (*color, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.0        # Lambertian
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    mat.diffuse_color = (*color, 1.0)
    return mat


def build_scene():
    from mathutils import Vector

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    # Suzanne, smooth, one live subdivision level (the bake stores it via the helper modifier).
    bpy.ops.mesh.primitive_monkey_add(size=2.0, location=(0.0, 0.0, 1.0), rotation=(0.0, 0.0, math.radians(-20)))
    suz = bpy.context.object
    suz.name = "Suzanne"
    bpy.ops.object.shade_smooth()
    sub = suz.modifiers.new("Subdivision", "SUBSURF")
    # The bake stores the viewport topology: renders must evaluate the same level.
    sub.levels = sub.render_levels = 1
    suz.data.materials.append(diffuse_material("Suzanne Clay", (0.8, 0.55, 0.35)))
    # Ground: a grid fine enough for per-vertex shadows.
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=48, y_subdivisions=48, size=8.0, location=(0, 0, 0.02))
    ground = bpy.context.object
    ground.name = "Ground"
    ground.data.materials.append(diffuse_material("Ground Grey", (0.5, 0.5, 0.5)))
    # A block standing on the ground: 4 × 4 grid cells, so its foot line runs along ground
    # vertices (coincident, separate vertices: they must bake lit, not as a black seam). Its
    # faces are split apart, so per-vertex transfer shades it flat, as Cycles does.
    import bmesh

    cell = 8.0 / 48
    block = bpy.data.objects.new("Block", bpy.data.meshes.new("Block"))
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=4 * cell)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=3, use_grid_fill=True)
    bmesh.ops.split_edges(bm, edges=[e for e in bm.edges if e.calc_face_angle(0.0) > 0.5])
    bm.to_mesh(block.data)
    bm.free()
    block.location = (-12 * cell, -7 * cell, 0.02 + 2 * cell)  # front left, clear of Suzanne
    scene.collection.objects.link(block)
    block.data.materials.append(diffuse_material("Block Blue", (0.3, 0.45, 0.7)))
    # World: bundled HDRI through a Mapping node.
    world = bpy.data.worlds.new("Forest")
    scene.world = world
    nt = world.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputWorld")
    bg = nt.nodes.new("ShaderNodeBackground")
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(
        os.path.join(bpy.utils.system_resource("DATAFILES", path="studiolights/world"), HDRI))
    mapping = nt.nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, HDRI_ROTATION_Z)
    tc = nt.nodes.new("ShaderNodeTexCoord")
    nt.links.new(tc.outputs["Generated"], mapping.inputs["Vector"])
    nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    nt.links.new(bg.outputs["Background"], out.inputs["Surface"])
    # Camera.
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = 42.0
    cam.location = (1.2, -6.6, 2.9)
    cam.rotation_mode = "QUATERNION"
    cam.rotation_quaternion = (Vector((0.0, 0.0, 0.85)) - cam.location).to_track_quat("-Z", "Y")
    scene.collection.objects.link(cam)
    scene.camera = cam
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = RES[0], RES[1], 100
    scene.view_settings.view_transform = "Standard"
    for o in bpy.context.view_layer.objects:
        o.select_set(o.name in OBJECTS)
    bpy.context.view_layer.objects.active = suz
    return scene


def bake(addon, scene_path, out_path, order, samples):
    """Headless bake through the bake engineer's CLI handler, with ``--preview``."""
    import importlib

    try:
        cli = importlib.import_module(addon.__name__ + ".addon.cli")
    except ImportError as ex:
        raise RuntimeError(f"the add-on's CLI (addon/cli.py) is not available: {ex}") from None
    argv = [scene_path, "--objects", ",".join(OBJECTS), "--order", str(order), "--samples", str(samples),
            "--mode", "shadowed", "--preview", "--output", out_path]
    log("prt_bake " + " ".join(argv))
    code = cli.cli_bake(argv)
    if code != 0:
        raise RuntimeError(f"prt_bake exited with {code}")
    return bpy.context.scene            # the CLI leaves the baked file open


def render(scene, engine, path, samples):
    scene.render.engine = engine
    if engine == "CYCLES":
        c = scene.cycles
        c.device, c.samples, c.use_denoising = "CPU", samples, True
        c.diffuse_bounces, c.glossy_bounces, c.transmission_bounces = 0, 0, 0
        c.max_bounces = 1
        c.use_adaptive_sampling = True
    else:
        scene.eevee.taa_render_samples = samples
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.filepath = path
    t = time.time()
    bpy.ops.render.render(write_still=True)
    log(f"{engine}: {path} ({time.time() - t:.1f} s)")
    return load_png(path)


def load_png(path):
    img = bpy.data.images.load(path, check_existing=False)
    try:
        w, h = img.size[:]
        buf = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(buf)
    finally:
        bpy.data.images.remove(img)
    return buf.reshape(h, w, 4)


def save_png(pixels, path):
    h, w = pixels.shape[:2]
    img = bpy.data.images.new("demo_compare", w, h, alpha=True)
    try:
        img.pixels.foreach_set(np.ascontiguousarray(pixels, np.float32).ravel())
        img.filepath_raw = path
        img.file_format = "PNG"
        img.save()
    finally:
        bpy.data.images.remove(img)


LDPRT_RES = (220, 180)                  # per image of the LDPRT panel
LDPRT_TWIST = math.radians(75.0)        # the bone turns Suzanne's head about the vertical


def ldprt_panel(scene, preview, export, out, cycles_samples):
    """Step 4: PRT | LDPRT 1 lobe | LDPRT 3 lobes | Cycles of Suzanne posed by a bone."""
    suz = bpy.data.objects["Suzanne"]
    arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    scene.collection.objects.link(arm)
    vl = bpy.context.view_layer
    vl.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    bone = arm.data.edit_bones.new("Neck")
    bone.head, bone.tail = (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)   # vertical, through Suzanne's centre
    bpy.ops.object.mode_set(mode="OBJECT")
    vg = suz.vertex_groups.new(name="Neck")
    vg.add(list(range(len(suz.data.vertices))), 1.0, "REPLACE")
    mod = suz.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    suz.modifiers.move(list(suz.modifiers).index(mod), 0)   # deform the base mesh, before subdividing
    pb = arm.pose.bones["Neck"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.0, LDPRT_TWIST, 0.0)        # about the bone's own axis: the vertical

    def rest(on):
        """Fit in the pose that was baked: the armature off (bit-exact rest positions)."""
        mod.show_viewport = mod.show_render = not on
        vl.update()

    r = scene.render
    saved = (r.resolution_x, r.resolution_y)
    r.resolution_x, r.resolution_y = LDPRT_RES
    vl.objects.active = suz
    for o in vl.objects:
        o.select_set(o.name == "Suzanne")
    images = {}
    try:
        rest(False)
        eevee = preview.eevee_engine_id()
        assert bpy.ops.prt.setup_preview(scope="SELECTED", product="sh_transfer") == {"FINISHED"}
        images["prt"] = render(scene, eevee, os.path.join(out, "demo_ldprt_prt.png"), 16)
        for lobes in (1, 3):
            rest(True)
            assert bpy.ops.prt.fit_ldprt(lobes=lobes, scope="SELECTED") == {"FINISHED"}
            rest(False)
            assert bpy.ops.prt.setup_preview(scope="SELECTED", product="ldprt") == {"FINISHED"}
            log(f"Suzanne, LDPRT {lobes} lobe(s): {suz.prt_preview.note}")
            images[f"ldprt{lobes}"] = render(scene, eevee, os.path.join(out, f"demo_ldprt_{lobes}.png"), 16)
        objs = [suz, bpy.data.objects["Ground"]]
        with preview.materials.original_materials(objs):
            images["cycles"] = render(scene, "CYCLES", os.path.join(out, "demo_ldprt_cycles.png"), cycles_samples)
    finally:
        r.resolution_x, r.resolution_y = saved
    # the differences are measured over the middle of the frame, where the head is
    h, w = images["cycles"].shape[:2]
    box = (slice(int(0.15 * h), int(0.95 * h)), slice(int(0.2 * w), int(0.8 * w)))
    ref = images["cycles"][box][..., :3]
    for key in ("prt", "ldprt1", "ldprt3"):
        log(f"LDPRT panel: {key} vs Cycles, mean |difference| over the head {np.abs(images[key][box][..., :3] - ref).mean():.3f}")
    gap = np.ones((h, 6, 4), np.float32)
    row = [images["prt"], gap, images["ldprt1"], gap, images["ldprt3"], gap, images["cycles"]]
    path = os.path.join(out, "demo_ldprt.png")
    save_png(np.concatenate(row, axis=1), path)
    log(f"{os.path.basename(path)}: posed Suzanne under PRT | LDPRT 1 lobe | LDPRT 3 lobes | Cycles")
    return path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=os.path.join(ROOT, "out", "demo"), help="output folder (default out/demo)")
    p.add_argument("--order", type=int, default=3, help="SH order of the bake (default 3)")
    p.add_argument("--samples", type=int, default=256, help="bake rays per vertex (default 256)")
    p.add_argument("--cycles-samples", type=int, default=64)
    p.add_argument("--no-ldprt", action="store_true", help="skip step 4, the LDPRT panel")
    args = p.parse_args(argv)
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    t0 = time.time()
    addon = enable_addon()
    build_scene()
    scene_path = os.path.join(out, "demo_scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=scene_path, check_existing=False)
    log(f"scene saved: {scene_path}")
    baked_path = os.path.join(out, "demo_baked.blend")
    scene = bake(addon, scene_path, baked_path, args.order, args.samples)
    log(f"baked + preview: {baked_path} ({time.time() - t0:.1f} s so far)")
    preview = __import__(addon.__name__ + ".addon.preview.objects", fromlist=["objects"])
    export = __import__(addon.__name__ + ".addon.export", fromlist=["export"])
    for name in OBJECTS:
        pv = bpy.data.objects[name].prt_preview
        log(f"{name}: preview {'on' if pv.active else 'OFF'} ({pv.note})")
    eevee = render(scene, preview.eevee_engine_id(), os.path.join(out, "demo_eevee.png"), 16)
    objs = [bpy.data.objects[name] for name in OBJECTS]
    with preview.materials.original_materials(objs):
        cycles = render(scene, "CYCLES", os.path.join(out, "demo_cycles.png"), args.cycles_samples)
    gap = np.ones((eevee.shape[0], 8, 4), np.float32)
    save_png(np.concatenate([eevee, gap, cycles], axis=1), os.path.join(out, "demo_compare.png"))
    diff = np.abs(eevee[..., :3] - cycles[..., :3]).mean()
    log(f"demo_compare.png: EEVEE PRT preview (left) | Cycles (right); mean |difference| {diff:.3f} "
        f"(display-referred 0..1); {time.time() - t0:.1f} s so far")
    if not args.no_ldprt:
        ldprt_panel(scene, preview, export, out, max(8, args.cycles_samples // 2))
    log(f"total {time.time() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] if "--" not in sys.argv else sys.argv[sys.argv.index("--") + 1:]))
