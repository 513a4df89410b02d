"""Issue 16 item 5: the LDPRT glTF export of a mesh with n-gons carries TANGENT (engines rebuild
the lobe axes from NORMAL + TANGENT). Blender's exporter cannot compute tangents for n-gons
("Could not calculate tangents") and wrote none, while the add-on reported success; the export
now triangulates the n-gons in the exported copy (as the fit's frames do), and the object keeps
its own modifiers."""
import importlib
import json

import bpy
import numpy as np

import ldprt_scenes as L
import preview_scenes as P


def test_ldprt_gltf_of_a_mesh_with_ngons_has_tangents(addon, clean_scene, tmp_path):
    bpy.ops.mesh.primitive_cylinder_add(vertices=8, radius=0.5, depth=1.0, end_fill_type="NGON")
    cyl = bpy.context.object
    bpy.ops.object.shade_smooth()
    assert max(len(p.vertices) for p in cyl.data.polygons) == 8
    L.write_transfer(addon, cyl, L.field_transfer(P.positions(cyl.data)[:, :2], 3, 1))
    assert bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL") == {"FINISHED"}
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    mods_before = [m.name for m in cyl.modifiers]
    path = tmp_path / "out" / "bake.json"
    assert bpy.ops.prt.export_bake(filepath=str(path), scope="ALL") == {"FINISHED"}
    assert [m.name for m in cyl.modifiers] == mods_before
    assert max(len(p.vertices) for p in cyl.data.polygons) == 8, "the object's own mesh is untouched"
    bpy.context.view_layer.update()
    products = P.mod(addon, "products")
    assert products.status(cyl, "ldprt").stale == "" and cyl.prt_preview.active
    side = json.loads(path.read_text())
    gpath = path.parent / side["gltf"]["file"]
    gltf = json.loads(gpath.read_text())
    test_export = importlib.import_module("test_export")
    bin_data = test_export._load_bin(gltf, gpath.parent)
    prims = [p for m in gltf["meshes"] for p in m["primitives"]]
    assert prims and all("TANGENT" in p["attributes"] for p in prims), [list(p["attributes"]) for p in prims]
    for p in prims:
        tan = test_export._accessor(gltf, bin_data, p["attributes"]["TANGENT"]).astype(np.float64)
        pos = test_export._accessor(gltf, bin_data, p["attributes"]["POSITION"])
        assert len(tan) == len(pos)
        np.testing.assert_allclose(np.linalg.norm(tan[:, :3], axis=1), 1.0, atol=1e-3)
        assert set(np.unique(tan[:, 3])) <= {-1.0, 1.0}
