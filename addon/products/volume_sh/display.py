"""Viewport display of a baked probe volume's probes (toggle ``object.prt_volume.show_probes``).

One mesh object per volume, ``PRT Probes · <volume>``: a small icosphere at every probe where it
was traced (grid point + virtual offset), radius ``probe_size`` × the smallest grid spacing,
coloured per vertex with the probe's diffuse exit radiance for a white surface facing that way
(``albedo/π · E(n)`` of the relit SH, :func:`.probe_lit_group.exit_radiance`) — so each sphere
shows the light at its probe as a white ball there would. Invalid probes (inside geometry, filled
by dilation) are drawn at half size in pure red. The display object never renders and is left
out of every bake (``hide_render``); it is re-coloured when the lighting changes.
"""
from __future__ import annotations

import bmesh
import bpy
import numpy as np

from . import object as volume_object
from . import preview as probe_lit_group

PREFIX = "PRT Probes · "
TAG = "prt_probe_display"   # on the display object and mesh: the volume's name
COLOR_ATTR = "prt_probe_color"
MATERIAL = ".PRT Probe Display"
INVALID_COLOR = (1.0, 0.0, 0.0)
_sigs: dict = {}  # volume session_uid -> signature drawn
_geom_sigs: dict = {}  # volume session_uid -> (volume state key, probe size) of the drawn spheres


def displayed_volumes(scene) -> list:
    return [o for o in scene.objects if volume_object.is_volume(o)
            and getattr(getattr(o, "prt_volume", None), "show_probes", False)]


def display_object(vol_obj):
    for o in bpy.data.objects:
        if o.get(TAG) == vol_obj.name and o.name.startswith(PREFIX):
            return o
    return None


def remove(vol_obj) -> bool:
    o = display_object(vol_obj)
    _sigs.pop(vol_obj.session_uid, None)
    _geom_sigs.pop(vol_obj.session_uid, None)
    if o is None:
        return False
    mesh = o.data
    bpy.data.objects.remove(o)
    if mesh is not None and mesh.users == 0:
        bpy.data.meshes.remove(mesh)
    return True


def _icosphere():
    bm = bmesh.new()
    try:
        bmesh.ops.create_icosphere(bm, subdivisions=1, radius=1.0)
        v = np.array([tuple(x.co) for x in bm.verts], dtype=np.float64)
        f = np.array([[x.index for x in face.verts] for face in bm.faces], dtype=np.int32)
    finally:
        bm.free()
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def _material():
    mat = bpy.data.materials.get(MATERIAL)
    if mat is not None and mat.get(TAG):
        return mat
    mat = bpy.data.materials.new(MATERIAL)
    mat[TAG] = True
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    at = nt.nodes.new("ShaderNodeAttribute")
    at.attribute_type = "GEOMETRY"
    at.attribute_name = COLOR_ATTR
    nt.links.new(at.outputs["Color"], em.inputs["Color"])
    nt.links.new(em.outputs[0], out.inputs["Surface"])
    return mat


def refresh(vol_obj, st, L_world, lsig, force: bool = False) -> bool:
    """Draw ``vol_obj``'s probes (``st``: its :func:`.probe_lit.volume_state`) under
    ``L_world``; False when nothing changed."""


    rad = st.relight(L_world, lsig)
    size = float(vol_obj.prt_volume.probe_size)
    sig = (st.key, lsig, round(size, 6))
    o = display_object(vol_obj)
    if not force and o is not None and _sigs.get(vol_obj.session_uid) == sig:
        return False
    sv, sf = _icosphere()
    vol = st.vol
    P = vol.grid.count
    centres = (vol.grid.points().reshape(P, 3) + vol.offset.reshape(P, 3).astype(np.float64))
    valid = vol.valid.reshape(P)
    nv = len(sv)
    R = rad.reshape((P,) + rad.shape[3:])
    # The probe-lit groups' shading (probe_lit_group.exit_radiance, albedo 1) for every probe
    # at once: one weight set per probe, one monomial table for the shared sphere (a loop over
    # probes took 1.7 s at 32³).
    W = probe_lit_group.monomial_weights(R)  # (P, 9, 3)
    col = np.maximum(np.einsum("vt,ptc->pvc", probe_lit_group.monomials(sv), W), 0.0)
    col[~valid] = INVALID_COLOR
    rgba = np.ones((P * nv, 4), dtype=np.float32)
    rgba[:, :3] = col.reshape(-1, 3)
    geom = (st.key, round(size, 6))
    if o is not None and _geom_sigs.get(vol_obj.session_uid) == geom and o.data is not None \
            and len(o.data.vertices) == P * nv and COLOR_ATTR in o.data.attributes:
        # Only the lighting changed: recolour the spheres in place (rebuilding the mesh of
        # P × nv vertices on every lighting change cost most of a refresh).
        o.data.attributes[COLOR_ATTR].data.foreach_set("color", rgba.ravel())
        o.data.update()
        _sigs[vol_obj.session_uid] = sig
        return True
    r = size * float(vol.grid.spacing.min()) * np.where(valid, 1.0, 0.5)
    pos = (centres[:, None, :] + r[:, None, None] * sv[None]).reshape(-1, 3)
    faces = (sf[None] + (np.arange(P) * nv)[:, None, None]).reshape(-1, 3)
    name = PREFIX + vol_obj.name
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(pos))
    mesh.vertices.foreach_set("co", pos.astype(np.float32).ravel())
    mesh.loops.add(3 * len(faces))
    mesh.polygons.add(len(faces))
    mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(faces), 3, dtype=np.int32))
    mesh.update()
    mesh.polygons.foreach_set("use_smooth", np.ones(len(faces), dtype=bool))
    attr = mesh.attributes.new(COLOR_ATTR, "FLOAT_COLOR", "POINT")
    attr.data.foreach_set("color", rgba.ravel())
    mesh.materials.append(_material())
    mesh[TAG] = vol_obj.name
    if o is None:
        o = bpy.data.objects.new(name, mesh)
        o[TAG] = vol_obj.name
        o.hide_render = True
        o.hide_select = True
        o.display_type = "TEXTURED"
        colls = list(vol_obj.users_collection) or [bpy.context.scene.collection]
        colls[0].objects.link(o)
    else:
        old = o.data
        o.data = mesh
        if old is not None and old.users == 0:
            bpy.data.meshes.remove(old)
    _sigs[vol_obj.session_uid] = sig
    _geom_sigs[vol_obj.session_uid] = geom
    return True
