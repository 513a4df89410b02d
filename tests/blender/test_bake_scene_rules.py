"""What takes part in a bake, and which side of it: mirrored and inside-out meshes (issue 7,
item 3), instances, curves and text as occluders (item 6), Blender's render and ray visibility
rather than viewport hiding (item 8)."""
import importlib
import math

import bmesh
import bpy
import numpy as np
import pytest

import scenes as S


@pytest.fixture
def mods(addon):
    base = addon.__name__
    m = {n: importlib.import_module(f"{base}.addon.{n}") for n in ("products", "runner", "extract")}
    m["runner"] = importlib.import_module(f"{base}.addon.products.ldprt.runner")  # transfer (+ LDPRT)
    m["writer"] = m["products"].get("sh_transfer").writer
    return m


def _bake(mods, scene, receivers=None, **kw):
    """Bake with the blocking runner; returns ``({receiver: (V, n², 3)}, log messages)``."""
    runner = mods["runner"]
    settings = runner.settings_from_scene(scene, **kw)
    job = runner.TransferRunner(bpy.context, receivers=receivers, settings=settings)
    assert job.run_blocking()
    written = job.finish()
    W = mods["writer"]
    return ({n: W.read(bpy.data.objects[n]) for n in written},
            [m for _, m in job.log.messages()])


def _material(name, rgb):
    mat = bpy.data.materials.new(name)
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*rgb, 1.0)
    return mat


def _plane_dc(mods, scene, **kw):
    """DC (red) of a receiver plane's transfer, per vertex."""
    t, _ = _bake(mods, scene, receivers=["Plane"], samples=32, order=2, **kw)
    return t["Plane"][:, 0, 0]


def _plane_only_dc(mods, scene):
    """The plane's DC with nothing above it (every other object switched off for renders)."""
    others = [o for o in scene.objects if o.name != "Plane" and not o.hide_render]
    for o in others:
        o.hide_render = True
    try:
        return _plane_dc(mods, scene)
    finally:
        for o in others:
            o.hide_render = False


def _shadowed(dc, free):
    return float(dc.min()) < float(free.min()) - 0.02


def _same(a, b):
    """Equal up to sample noise: the per-point twist follows the objects' order, which moving an
    object between collections changes (the shadow itself is a ~0.1 difference here)."""
    return float(np.abs(a - b).max()) < 0.03


# ------------------------------------------------------------------ item 3: front faces
def _wall_and_ball(scale_x):
    wall = S.add_grid("Wall", size=2.0, subdivisions=8, location=(0, 0, 1), rotation=(math.pi / 2, 0, 0))
    wall.scale.x = scale_x  # the same surface; a mirroring world matrix
    wall.data.materials.append(_material("Orange", (1.0, 0.4, 0.0)))
    ball = S.add_sphere("Ball", radius=0.4, location=(0, -0.9, 1), subdivisions=2)
    S.select(ball)
    return wall, ball


def _bounce_red(mods, scene):
    t_sh, _ = _bake(mods, scene, receivers=["Ball"], samples=128, order=2, mode="shadowed")
    t_ir, msgs = _bake(mods, scene, receivers=["Ball"], samples=128, order=2, mode="interreflected", bounces=1)
    return float((t_ir["Ball"] - t_sh["Ball"])[:, 0, 0].sum()), msgs


def test_mirrored_wall_still_reflects(clean_scene, mods):
    """Negative scale reverses the triangles' winding: the bake must flip it back, or the
    wall's front faces look like back faces and reflect nothing."""
    wall, _ = _wall_and_ball(1.0)
    plain, _ = _bounce_red(mods, clean_scene)
    wall.scale.x = -1.0
    mirrored, msgs = _bounce_red(mods, clean_scene)
    assert plain > 0.05, plain
    assert mirrored == pytest.approx(plain, rel=0.1), (plain, mirrored)
    assert not any("inward" in m for m in msgs), msgs


def test_mirrored_closed_mesh_is_not_inside_out(clean_scene, mods):
    """A mirrored torus keeps its self-interreflection and is not reported as inward-facing."""
    bpy.ops.mesh.primitive_torus_add(major_radius=1.0, minor_radius=0.45, location=(0, 0, 0))
    torus = bpy.context.object
    torus.name = "Torus"
    S.select(torus)
    clean_scene.prt.samples = 64

    def gain():
        t_sh, _ = _bake(mods, clean_scene, receivers=["Torus"], samples=64, order=1, mode="shadowed")
        t_ir, msgs = _bake(mods, clean_scene, receivers=["Torus"], samples=64, order=1,
                           mode="interreflected", bounces=1)
        return float(t_ir["Torus"][:, 0, 0].sum() / t_sh["Torus"][:, 0, 0].sum()), msgs

    plain, _ = gain()
    torus.scale = (-1.0, 1.0, 1.0)
    mirrored, msgs = gain()
    assert plain > 1.02
    assert mirrored == pytest.approx(plain, rel=0.01), (plain, mirrored)
    assert not any("inward" in m or "interior" in m for m in msgs), msgs


def _flip_normals(obj):
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.reverse_faces(bm, faces=bm.faces[:])
    bm.to_mesh(obj.data)
    bm.free()
    obj.data.update()


def test_inside_out_closed_mesh_is_baked_from_outside(clean_scene, mods):
    """Cycles shades a closed inside-out mesh seen from outside with the flipped normal: the
    bake does the same (not black) and says so."""
    good = S.add_sphere("Good", location=(0, 0, 0), subdivisions=2)
    bad = S.add_sphere("Bad", location=(0, 0, 0), subdivisions=2)
    _flip_normals(bad)
    bad.hide_render = True
    t, _ = _bake(mods, clean_scene, receivers=["Good"], samples=32, order=2)
    dc_good = t["Good"][:, 0, 0]
    bad.hide_render, good.hide_render = False, True
    t, msgs = _bake(mods, clean_scene, receivers=["Bad"], samples=32, order=2)
    dc_bad = t["Bad"][:, 0, 0]
    assert dc_bad.min() > 0.5 * dc_good.mean()  # lit, not black
    assert np.allclose(dc_bad, dc_good, atol=1e-3)
    warn = [m for m in msgs if "'Bad'" in m and "inwards" in m]
    assert warn and "baked from outside" in warn[0] and "Recalculate Outside" in warn[0], msgs
    assert not any("'Good'" in m and "inwards" in m for m in msgs)


# ------------------------------------------------------------------ item 6: instances
def _plane():
    plane = S.add_grid("Plane", size=4.0, subdivisions=8)
    S.select(plane)
    return plane


def _source_collection(scene, name="Src"):
    col = bpy.data.collections.new(name)
    scene.collection.children.link(col)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, 0, 0))
    cube = bpy.context.object
    cube.name = "SrcCube"
    for c in list(cube.users_collection):
        c.objects.unlink(cube)
    col.objects.link(cube)
    bpy.context.view_layer.layer_collection.children[name].exclude = True
    return col


def test_collection_instance_casts_shadow(clean_scene, mods):
    _plane()
    free = _plane_only_dc(mods, clean_scene)
    col = _source_collection(clean_scene)
    inst = bpy.data.objects.new("Inst", None)
    inst.instance_type = "COLLECTION"
    inst.instance_collection = col
    inst.location = (0, 0, 0.8)
    inst.scale = (-1.0, 1.0, 1.0)  # mirrored instance: still a proper occluder
    clean_scene.collection.objects.link(inst)
    t, msgs = _bake(mods, clean_scene, receivers=["Plane"], samples=32, order=2)
    assert _shadowed(t["Plane"][:, 0, 0], free)
    assert any("instance(s) from 'Inst'" in m and "cannot receive" in m for m in msgs), msgs
    with pytest.raises(ValueError, match="collection instance.*only occlude"):
        mods["runner"].TransferRunner(bpy.context, receivers=["Inst"])


def _instance_on_points(obj):
    ng = bpy.data.node_groups.new("Scatter", "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi, go = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    iop = ng.nodes.new("GeometryNodeInstanceOnPoints")
    cube = ng.nodes.new("GeometryNodeMeshCube")
    cube.inputs["Size"].default_value = (0.6, 0.6, 0.6)
    ng.links.new(gi.outputs[0], iop.inputs["Points"])
    ng.links.new(cube.outputs[0], iop.inputs["Instance"])
    ng.links.new(iop.outputs[0], go.inputs[0])
    obj.modifiers.new("Scatter", "NODES").node_group = ng


def test_geometry_nodes_instances_cast_shadow(clean_scene, mods):
    _plane()
    free = _plane_only_dc(mods, clean_scene)
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(0, 0, 0.8))
    scatter = bpy.context.object
    scatter.name = "Scatter"
    _instance_on_points(scatter)  # 4 cubes on the corners, no mesh of its own
    S.select(bpy.data.objects["Plane"])
    t, msgs = _bake(mods, clean_scene, receivers=["Plane"], samples=32, order=2)
    assert _shadowed(t["Plane"][:, 0, 0], free)
    assert any("4 instance(s) from 'Scatter'" in m for m in msgs), msgs
    with pytest.raises(ValueError, match="only instances.*Realize Instances"):
        mods["runner"].TransferRunner(bpy.context, receivers=["Scatter"]).run_blocking()


@pytest.mark.parametrize("kind", ["curve", "text"])
def test_bevelled_curve_and_extruded_text_cast_shadow(clean_scene, mods, kind):
    _plane()
    free = _plane_only_dc(mods, clean_scene)
    if kind == "curve":
        bpy.ops.curve.primitive_bezier_circle_add(radius=0.8, location=(0, 0, 0.6))
        obj = bpy.context.object
        obj.data.bevel_depth = 0.3
    else:
        bpy.ops.object.text_add(location=(-1.2, -0.3, 0.6))
        obj = bpy.context.object
        obj.data.size = 1.5
        obj.data.extrude = 0.2
        obj.data.body = "XX"
    obj.name = "Shape"
    S.select(bpy.data.objects["Plane"])
    t, msgs = _bake(mods, clean_scene, receivers=["Plane"], samples=32, order=2)
    assert _shadowed(t["Plane"][:, 0, 0], free)
    label = "curve" if kind == "curve" else "text"
    assert any(f"{label} object 'Shape' occludes" in m and "only meshes can receive" in m for m in msgs), msgs
    with pytest.raises(ValueError, match=f"'Shape' is a {label} object.*Convert"):
        mods["runner"].TransferRunner(bpy.context, receivers=["Shape"])


# ------------------------------------------------------------------ item 8: visibility
def _sphere_over_plane(mods, scene):
    plane = _plane()
    free = _plane_only_dc(mods, scene)
    sphere = S.add_sphere("Sphere", radius=0.6, location=(0, 0, 0.8))
    S.select(plane)
    full = _plane_dc(mods, scene)
    assert _shadowed(full, free)
    return plane, sphere, free, full


def test_viewport_hiding_does_not_matter(clean_scene, mods):
    """Eye (hide_set), monitor (hide_viewport) and hidden collections still shadow, as in a
    render; every flag is back as it was afterwards."""
    plane, sphere, free, full = _sphere_over_plane(mods, clean_scene)
    sphere.hide_set(True)
    assert _same(_plane_dc(mods, clean_scene), full)
    assert sphere.hide_get()
    sphere.hide_set(False)
    sphere.hide_viewport = True  # not even evaluated by the viewport depsgraph
    assert _same(_plane_dc(mods, clean_scene), full)
    assert sphere.hide_viewport
    sphere.hide_viewport = False
    col = bpy.data.collections.new("Hidden")
    clean_scene.collection.children.link(col)
    clean_scene.collection.objects.unlink(sphere)
    col.objects.link(sphere)
    col.hide_viewport = True
    bpy.context.view_layer.layer_collection.children["Hidden"].hide_viewport = True
    assert _same(_plane_dc(mods, clean_scene), full)
    assert col.hide_viewport and bpy.context.view_layer.layer_collection.children["Hidden"].hide_viewport


def test_render_visibility_decides(clean_scene, mods):
    plane, sphere, free, full = _sphere_over_plane(mods, clean_scene)
    sphere.hide_render = True
    assert _same(_plane_dc(mods, clean_scene), free)
    sphere.hide_render = False
    col = bpy.data.collections.new("NoRender")
    clean_scene.collection.children.link(col)
    clean_scene.collection.objects.unlink(sphere)
    col.objects.link(sphere)
    col.hide_render = True
    assert _same(_plane_dc(mods, clean_scene), free)
    col.hide_render = False
    bpy.context.view_layer.layer_collection.children["NoRender"].exclude = True
    assert _same(_plane_dc(mods, clean_scene), free)
    bpy.context.view_layer.layer_collection.children["NoRender"].exclude = False
    assert _same(_plane_dc(mods, clean_scene), full)
    plane.hide_render = True
    with pytest.raises(ValueError, match="do not render.*'Plane'.*disabled in renders"):
        mods["runner"].TransferRunner(bpy.context, receivers=["Plane"])


def test_hidden_receiver_can_be_named(clean_scene, mods):
    plane, sphere, free, full = _sphere_over_plane(mods, clean_scene)
    plane.hide_set(True)
    assert _same(_plane_dc(mods, clean_scene), full)


def test_ray_visibility(clean_scene, mods):
    """Shadow off: the object occludes nothing. Diffuse off: it shadows but reflects no light."""
    plane, sphere, free, full = _sphere_over_plane(mods, clean_scene)
    sphere.visible_shadow = False
    assert _same(_plane_dc(mods, clean_scene), free)
    sphere.visible_shadow = True
    sphere.data.materials.append(_material("White", (1.0, 1.0, 1.0)))
    inter = _plane_dc(mods, clean_scene, mode="interreflected", bounces=1)
    sphere.visible_diffuse = False
    dark = _plane_dc(mods, clean_scene, mode="interreflected", bounces=1)
    assert np.allclose(dark, full, atol=1e-6)  # = shadowed only: no bounce light off the sphere
    assert inter.sum() > dark.sum() + 0.05
    roles = dict((o.name, r) for o, r in mods["extract"].resolve_roles(bpy.context.view_layer, ["Plane"]))
    assert roles["Sphere"] == "blocker"
    plane.visible_shadow = False
    _, msgs = _bake(mods, clean_scene, receivers=["Plane"], samples=8, order=1)
    assert any("Plane" in m and "Shadow is off" in m for m in msgs), msgs


def test_linked_hidden_object_still_occludes(clean_scene, mods, tmp_path):
    """A viewport-disabled object linked from a library occludes like a local one, and its flag
    is put back (Blender lets visibility flags of linked data change; read-only data that
    cannot is skipped, not an error)."""
    S.add_sphere("LibSphere", radius=0.6, location=(0, 0, 0.8)).hide_viewport = True
    lib = tmp_path / "lib.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(lib))
    bpy.ops.wm.read_homefile(use_empty=True)
    plane = _plane()
    free = _plane_only_dc(mods, bpy.context.scene)
    with bpy.data.libraries.load(str(lib), link=True) as (src, dst):
        dst.objects = ["LibSphere"]
    linked = dst.objects[0]
    bpy.context.scene.collection.objects.link(linked)
    S.select(plane)
    assert _shadowed(_plane_dc(mods, bpy.context.scene), free)
    assert linked.hide_viewport and linked.library is not None
