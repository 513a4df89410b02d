"""Issue 16 item 10: a Geometry Nodes object whose output is instances only occludes through
its instances without a false warning. Before the fix the bake warned "Skipped occluder ...:
Object ... has no vertices" while the instances did occlude."""
import logging

import bpy
import numpy as np

import preview_scenes as P
import scenes as S


def _instancer(name="Scatter", z=0.6):
    """An object whose Geometry Nodes output is 4 cube instances (no mesh of its own)."""
    bpy.ops.mesh.primitive_plane_add(size=0.1, location=(0, 0, z))
    obj = bpy.context.object
    obj.name = name
    ng = bpy.data.node_groups.new("Instances Only", "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    n = ng.nodes
    gin, gout = n.new("NodeGroupInput"), n.new("NodeGroupOutput")
    grid = n.new("GeometryNodeMeshGrid")
    grid.inputs["Size X"].default_value = grid.inputs["Size Y"].default_value = 1.0
    grid.inputs["Vertices X"].default_value = grid.inputs["Vertices Y"].default_value = 2
    cube = n.new("GeometryNodeMeshCube")
    cube.inputs["Size"].default_value = (0.5, 0.5, 0.1)
    inst = n.new("GeometryNodeInstanceOnPoints")
    ng.links.new(grid.outputs["Mesh"], inst.inputs["Points"])
    ng.links.new(cube.outputs["Mesh"], inst.inputs["Instance"])
    ng.links.new(inst.outputs["Instances"], gout.inputs["Geometry"])
    mod = obj.modifiers.new("GN", "NODES")
    mod.node_group = ng
    return obj


def test_instances_only_occluder_occludes_without_a_warning(addon, clean_scene, caplog):
    scene = clean_scene
    P.color_world(scene, (1.0, 1.0, 1.0))
    S.settings(scene, order=2, samples=64, mode="SHADOWED")
    ground = S.add_grid("Ground", size=3.0, subdivisions=6)
    S.select(ground)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    W = P.writer(addon)
    open_sky = W.read(ground)[:, 0, 0].copy()
    scat = _instancer()
    S.select(ground)
    with caplog.at_level(logging.INFO):
        assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    text = "\n".join(r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING)
    assert "Skipped occluder" not in text and "has no vertices" not in text, text
    under = W.read(ground)[:, 0, 0]
    pos = S.positions(ground.data)
    centre = np.linalg.norm(pos[:, :2], axis=1) < 0.3
    assert under[centre].mean() < 0.8 * open_sky[centre].mean(), "the instances must occlude"
    assert any(f"from {scat.name!r} occlude" in r.getMessage() for r in caplog.records)
