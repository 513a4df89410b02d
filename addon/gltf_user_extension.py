"""glTF-Blender-IO user extension: Blender's own File ▸ Export ▸ glTF carries the PRT data in
glTF's frame and the ``PRTBAKER_radiance_transfer`` extension, when the user asks
(``Scene.prt_gltf_extension``, drawn in the glTF export dialog).

glTF-Blender-IO looks for ``glTF2ExportUserExtension`` (and ``draw_export``) on every enabled
add-on's module; the package ``__init__`` forwards both names here lazily (PEP 562), so its top
level stays free of ``bpy``. Per mesh (``gather_mesh_hook``: once per mesh data, whose frame is
the object frame the bake stores) the ``_PRT_T{R,G,B}_{k}`` accessors are converted with
``core.engines`` (Z-up → Y-up SH rotation) and the primitive gets the extension; the root gets it
in ``gather_gltf_extensions_hook``. The index map ``_PRT_VERTEX`` and the compact layouts are
written by *Export PRT Bake* / ``--export`` only (they need the bake's arrays).
"""
from __future__ import annotations

import re

import bpy
import numpy as np

from ..core import engines, gltf_prt, sh
from . import lighting

PROP = "prt_gltf_extension"
_TR = re.compile(r"^_PRT_T([RGB])_(\d+)$")


def enabled(context=None) -> bool:
    scene = (context or bpy.context).scene
    return bool(getattr(scene, PROP, False))


class glTF2ExportUserExtension:  # noqa: N801 - the name glTF-Blender-IO looks for
    def __init__(self):
        from io_scene_gltf2.io.com.gltf2_io_extensions import Extension  # only while glTF-IO exports: it calls us

        self.Extension = Extension
        self.meshes = 0

    def gather_mesh_hook(self, gltf2_mesh, blender_mesh, blender_object, vertex_groups, modifiers, materials,
                         export_settings):
        if not enabled():
            return
        for prim in gltf2_mesh.primitives or ():
            attrs = prim.attributes or {}
            blocks = {}
            for name, acc in attrs.items():
                m = _TR.match(name)
                if m:
                    blocks[(m.group(1), int(m.group(2)))] = acc
            k = 1 + max((i for _c, i in blocks), default=-1)
            if not k or any((c, i) not in blocks for c in "RGB" for i in range(k)):
                continue
            order = int(np.floor(np.sqrt(4 * k)))
            while order > 1 and sh.num_coeffs(order) > 4 * k:
                order -= 1
            n2 = sh.num_coeffs(order)
            arr = {key: np.frombuffer(acc.buffer_view.data, dtype=np.float32).reshape(-1, 4)
                   for key, acc in blocks.items()}
            T = np.stack([np.concatenate([arr[(c, i)] for i in range(k)], axis=1)[:, :n2] for c in "RGB"], axis=2)
            T = engines.convert_transfer(T, "gltf")
            for ci, c in enumerate("RGB"):
                pad = np.zeros((len(T), 4 * k), np.float32)
                pad[:, :n2] = T[:, :, ci]
                for i in range(k):
                    acc = blocks[(c, i)]
                    acc.buffer_view = type(acc.buffer_view)(np.ascontiguousarray(pad[:, 4 * i: 4 * i + 4]).tobytes(),
                                                            acc.buffer_view.bufferViewTarget)
                    if acc.min is not None:
                        acc.min = pad[:, 4 * i: 4 * i + 4].min(axis=0).tolist()
                        acc.max = pad[:, 4 * i: 4 * i + 4].max(axis=0).tolist()
            ext = {"order": order, "layout": "rgb", "transfer": sum(gltf_prt.transfer_names(order), []),
                   "vertex_map": None}
            if prim.extensions is None:
                prim.extensions = {}
            prim.extensions[gltf_prt.EXTENSION] = self.Extension(name=gltf_prt.EXTENSION, extension=ext,
                                                                 required=False)
            self.meshes += 1

    def gather_gltf_extensions_hook(self, gltf2_plan, export_settings):
        if not enabled() or not self.meshes:
            return
        L = lighting.stored(bpy.context.scene)
        root = gltf_prt.root_extension("gltf", "rgb", lighting=None if L is None else engines.convert_sh(L, "gltf"),
                                       products={"sh_transfer"})
        root["vertex_map"] = "not written by Blender's glTF exporter (use Export PRT Bake for _PRT_VERTEX)"
        if gltf2_plan.extensions is None:
            gltf2_plan.extensions = {}
        gltf2_plan.extensions[gltf_prt.EXTENSION] = self.Extension(name=gltf_prt.EXTENSION, extension=root,
                                                                   required=False)
        if gltf_prt.EXTENSION not in (gltf2_plan.extensions_used or []):
            gltf2_plan.extensions_used = [*(gltf2_plan.extensions_used or []), gltf_prt.EXTENSION]


def draw_export(context, layout):
    """glTF-Blender-IO draws this in its export dialog."""
    header, body = layout.panel("PRT_gltf_export", default_closed=True)
    header.prop(context.scene, PROP, text="PRT Baker Transfer")
    if body is not None:
        body.active = enabled(context)
        body.label(text="_PRT_* attributes in glTF's frame + " + gltf_prt.EXTENSION)


def register():
    setattr(bpy.types.Scene, PROP, bpy.props.BoolProperty(
        name="PRT Baker Transfer", default=False,
        description="Blender's glTF export writes the PRT transfer in glTF's frame (Y up) and the "
                    f"{gltf_prt.EXTENSION} extension (docs/engines.md)"))


def unregister():
    if hasattr(bpy.types.Scene, PROP):
        delattr(bpy.types.Scene, PROP)
