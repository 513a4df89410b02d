"""Export baked PRT for engines: the shared pieces (no product is named here).

:func:`export_products` runs every registered product's :class:`Exporter` (the products'
own exports live in ``addon/products/<kind>/export.py``); :func:`export_gltf` is Blender's
glTF exporter with the options PRT attributes need; :func:`lighting_section` is the scene
lighting every sidecar carries; :func:`without_prt_layers` keeps the add-on's attributes out of
Blender's own exporters. The transfer export's files (:mod:`addon.products.sh_transfer.export`):

Files for an export named ``<stem>`` (see ``docs/preview.md``):

- ``<stem>.json``: the sidecar: SH convention (``core.sh.convention()``), order, packing,
  attribute names (Blender and glTF spelling), frames, the objects, optionally the scene's
  SH lighting;
- ``<stem>.<object>.npz``: ``positions (V,3) float32``, ``normals (V,3) float32``,
  ``faces (F,3) int32`` (triangles), ``transfer (V,n²,3) float32``, ``order``,
  ``matrix_world (4,4)``: the evaluated mesh (modifiers applied: what was baked), object space;
- ``<stem>.gltf`` (+ ``.bin``) or ``<stem>.glb``: Blender's exporter with
  ``export_attributes=True`` (``_prt_tr_0`` → VEC4 float ``_PRT_TR_0``; names are upper-cased),
  ``export_vertex_color='ACTIVE'`` with ``export_all_vertex_colors=False`` (the artist's own
  render colour attribute, when the mesh has one, is ``COLOR_0``; the ``_prt_*`` colour
  attributes are not also written as ``COLOR_n``) and ``export_apply=True`` (the baked,
  evaluated topology).

Blender's own exporters, run by the user, see the ``_prt_*`` attributes as colour attributes:
:func:`without_prt_layers` keeps them out for one export (``prt.export_without_prt``).

The transfer is in each object's Blender frame (Z up) in every file, also in the glTF whose
positions the exporter converts to Y up.
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import re

import bpy
import numpy as np

from ..core import fileio  # every file is written beside its target and renamed when complete
from . import lighting
from .preview.materials import original_materials
from .storage import helpers, mesh_attributes
from .storage.writer import stores_baked

FORMAT_NAME = "prt-baker-export"
FORMAT_VERSION = 1
FRAME_NOTE = ("Transfer vectors are in OBJECT space of each Blender object (right-handed, Z up, before "
              "the object's world transform). Shade with the world lighting rotated into the object's "
              "frame: L_obj = rotate(L_world, R_obj^-1), R_obj = rotation part of matrix_world.")
DOCUMENTATION = ("README.md inside the PRT Baker extension (Edit > Preferences > Add-ons > PRT Baker, "
                 "or the extension's folder), section 'Export format'")
GLTF_OPTIONS = {"export_attributes": True, "export_vertex_color": "ACTIVE", "export_all_vertex_colors": False,
                "export_active_vertex_color_when_no_material": True, "export_apply": True, "export_yup": True}
GLTF_FRAME_NOTE = ("glTF positions/normals are converted to Y up by the exporter (glTF (X,Y,Z) = Blender "
                   "(x, z, -y)); the _PRT_* coefficients are NOT converted: a glTF-frame direction "
                   "(X,Y,Z) is the Blender object-frame direction (X, -Z, Y).")


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "object"


def _stem(filepath: str) -> str:
    root, ext = os.path.splitext(filepath)
    return root if ext.lower() in (".json", ".npz", ".gltf", ".glb") else filepath


@contextlib.contextmanager
def _selection(context, objects):
    view_layer = context.view_layer
    before = [o for o in view_layer.objects if o.select_get()]
    active = view_layer.objects.active
    for o in before:
        o.select_set(False)
    for o in objects:
        o.select_set(True)
    if objects:
        view_layer.objects.active = objects[0]
    try:
        yield
    finally:
        for o in objects:
            if o.name in view_layer.objects:
                o.select_set(False)
        for o in before:
            if o.name in view_layer.objects:
                o.select_set(True)
        view_layer.objects.active = active


def export_gltf(context, objects, path: str, fmt: str = "GLTF_SEPARATE", materials: str = "EXPORT",
                tangents: bool = False, vertex_colors: bool = True):
    """Blender's glTF exporter with the options PRT attributes need (``tangents``: also
    TANGENT, which LDPRT's tangent-space axes need). ``vertex_colors``: the artist's render
    colour attribute is ``COLOR_0`` (never the ``_prt_*`` ones; glTF numbers colours, so only
    that one is written)."""
    opts = dict(GLTF_OPTIONS)
    if not vertex_colors:
        opts.update(export_vertex_color="NONE", export_active_vertex_color_when_no_material=False)
    with fileio.staged_dir(os.path.dirname(path) or ".") as stage, \
            _selection(context, objects), original_materials(objects):
        res = bpy.ops.export_scene.gltf(
            filepath=os.path.join(stage, os.path.basename(path)), export_format=fmt, use_selection=True,
            export_materials=materials, export_tangents=bool(tangents),
            export_animations=False, export_cameras=False, export_lights=False, **opts)
        if "FINISHED" not in res:  # inside the stage: a failed export moves nothing into place
            raise RuntimeError(f"glTF export failed: {res}")
    return path


def lighting_section(scene) -> dict | None:
    """The scene's stored SH lighting as every sidecar writes it (world frame, order 8, RGB
    radiance), or None when there is none."""
    L = lighting.stored(scene)
    if L is None:
        return None
    return {"frame": "world", "order": lighting.MAX_ORDER, "channels": "rgb",
            "source": scene.prt_light.source, "coefficients": np.round(L, 9).tolist()}


# ---------------------------------------------------------------- Blender's own exporters
PRT_PREFIX = "_prt_"        # every attribute the add-on writes (all products, the CPU preview colour)
_ATTR_KEYS = {"FLOAT_COLOR": "color", "BYTE_COLOR": "color", "FLOAT": "value", "INT": "value",
              "FLOAT_VECTOR": "vector", "FLOAT2": "vector", "BOOLEAN": "value"}
_ATTR_WIDTH = {"color": 4, "vector": 3, "value": 1}


def prt_layers(mesh) -> list[str]:
    """The add-on's attributes on ``mesh`` (what ordinary exporters would write as colours)."""
    return [a.name for a in mesh.attributes if a.name.startswith(PRT_PREFIX)]


@contextlib.contextmanager
def without_prt_layers(objects):
    """Keep the add-on's data out of one export by Blender's own exporters (glTF, FBX, …),
    which write every colour attribute as a vertex-colour layer: the ``_prt_*`` attributes on
    the objects' meshes are set aside and removed, and the bake's copy modifiers (helper
    storage, which add them to the evaluated mesh) are switched off; everything is put back
    afterwards, also when the export fails. Yields the number of layers set aside."""
    meshes, stash, mods = {}, [], []
    for obj in objects:
        if getattr(obj, "type", None) != "MESH" or obj.data is None or obj.data.library is not None:
            continue
        meshes[obj.data.as_pointer()] = obj.data
        for mod in obj.modifiers:
            if helpers.is_copy_modifier(mod) and (mod.show_viewport or mod.show_render):
                mods.append((mod, mod.show_viewport, mod.show_render))
    try:
        for mesh in meshes.values():
            cols = mesh.color_attributes
            names = {"active": cols.active_color_name, "default": cols.default_color_name}
            saved = []
            for name in prt_layers(mesh):
                a = mesh.attributes[name]
                key = _ATTR_KEYS.get(a.data_type)
                if key is None:
                    continue
                buf = np.empty(len(a.data) * _ATTR_WIDTH[key], dtype=np.float32 if key != "value" or
                               a.data_type == "FLOAT" else np.int32)
                a.data.foreach_get(key, buf)
                saved.append((name, a.data_type, a.domain, key, buf))
            mesh_attributes.remove_attributes(mesh, [s[0] for s in saved])
            stash.append((mesh, names, saved))
        for mod, _v, _r in mods:
            mod.show_viewport = mod.show_render = False
        yield sum(len(s[2]) for s in stash)
    finally:
        for mod, v, r in mods:
            mod.show_viewport, mod.show_render = v, r
        for mesh, names, saved in stash:
            for name, dtype, domain, key, buf in saved:
                if mesh.attributes.get(name) is None:
                    mesh.attributes.new(name, dtype, domain).data.foreach_set(key, buf)
            mesh_attributes.restore_color_names(mesh, names["active"], names["default"])
            mesh.update()


@dataclasses.dataclass(frozen=True)
class Exporter:
    """A product's export: its kind, the arrays written per object (``arrays(obj, depsgraph)``)
    and the whole export (``export(context, objects, filepath, log=..., **options)``, taking
    the options it knows). ``section_of``: the kind whose export carries this product as a
    section instead (LDPRT inside the transfer's sidecar), written by ``add_section(context,
    objects, entries, stem, npz, log) -> section | None``; ``gltf_tangents``: a glTF that carries
    the section needs TANGENT."""

    kind: str
    arrays: object
    export: object = None
    section_of: str | None = None
    add_section: object = None
    gltf_tangents: bool = False


def export_products(context, objects, filepath: str, products, log=None, **options) -> dict:
    """Every product's export for the ``objects`` that carry it, side by side next to
    ``filepath``: ``{kind: sidecar}`` (``STEM.json`` transfer + LDPRT, ``STEM.volumes.json``
    probe volumes, ``STEM.texels.json`` texel images). ``products``: the registry's products
    (:data:`addon.products.PRODUCTS` values), in order. ``options`` go to every exporter, each
    taking the ones it knows. ``ValueError`` when none of the objects is baked."""
    products = list(products)
    done = {}
    for p in products:
        if p.exporter.section_of is not None or not any(stores_baked(p.writer, o) for o in objects):
            continue
        sections = [q.exporter for q in products if q.exporter.section_of == p.kind]
        extra = {"sections": sections} if sections else {}
        done[p.kind] = p.exporter.export(context, objects, filepath, log=log, **extra, **options)
    if not done:
        raise ValueError("none of the objects has a PRT bake")
    return done
