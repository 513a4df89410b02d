"""The attribute-budget check and the CPU fallback, shared by every product's preview.

EEVEE refuses materials that read more than :data:`ATTRIBUTE_BUDGET` (14) vec4 vertex
attributes. :func:`choose_method` counts what a product's group reads (its
``attribute_count(order)``) plus what the original material reads, and falls back to the
CPU when that does not fit: ``core.relight.exit_radiance`` relights the object-space data per
vertex into the one POINT ``FLOAT_COLOR`` attribute :data:`RADIANCE_ATTR`, written on the
product's own storage mesh (and copied onto the evaluated mesh by the product's copy modifier
when the bake lives on a helper).
"""
from __future__ import annotations

import numpy as np

from .. import nodes
from ..storage import mesh_attributes, metadata
from ...core import relight as core_relight

ATTRIBUTE_BUDGET = 14
RADIANCE_ATTR = "_prt_radiance"
RADIANCE_NODE = "PRT Radiance"


def material_attribute_estimate(mat) -> int:
    """Estimated vertex attributes (UVs, colours, generated coords, tangents) a material reads."""
    if mat is None or mat.node_tree is None:
        return 0
    used = set()

    def walk(tree, depth=0):
        if depth > nodes.MAX_DEPTH:
            return
        for n in tree.nodes:
            idn = n.bl_idname
            if n.mute:
                continue
            if idn == "ShaderNodeAttribute" and n.attribute_type == "GEOMETRY":
                used.add(("attr", n.attribute_name))
            elif idn == "ShaderNodeVertexColor":
                used.add(("color", n.layer_name))
            elif idn == "ShaderNodeUVMap":
                used.add(("uv", n.uv_map))
            elif idn == "ShaderNodeTexCoord":
                for out in n.outputs:
                    if out.is_linked and out.name in ("UV", "Generated"):
                        used.add(("uv", "") if out.name == "UV" else ("orco", ""))
            elif idn in ("ShaderNodeNormalMap", "ShaderNodeTangent"):
                if getattr(n, "space", "TANGENT") == "TANGENT" or idn == "ShaderNodeTangent":
                    used.add(("tangent", getattr(n, "uv_map", "")))
                    used.add(("uv", getattr(n, "uv_map", "")))
            elif idn.startswith("ShaderNodeTex") and idn not in ("ShaderNodeTexEnvironment", "ShaderNodeTexSky"):
                vec = n.inputs.get("Vector")
                if vec is not None and not vec.is_linked:
                    used.add(("uv", "") if idn == "ShaderNodeTexImage" else ("orco", ""))
            elif idn == "ShaderNodeGroup" and n.node_tree is not None:
                walk(n.node_tree, depth + 1)

    walk(mat.node_tree)
    return len(used)


def choose_method(obj, need: int, order: int, settings, label: str | None = None) -> tuple[str, str]:
    """``(method, reason)`` for ``obj`` whose preview group reads ``need`` attributes at
    ``order`` (``label``: how the reason names it, default "order N"), under
    ``scene.prt_preview`` settings."""
    extra = 0
    if settings.keep_original:
        extra = max((material_attribute_estimate(s.material) for s in obj.material_slots), default=0)
    fits = need + extra <= ATTRIBUTE_BUDGET
    if settings.method == "CPU":
        return "CPU", "CPU colour chosen in the settings"
    detail = f"{label or f'order {order}'} needs {need} attributes" + (f" + {extra} of the material" if extra else "")
    if fits:
        return "NODES", f"shader nodes ({detail}, EEVEE allows {ATTRIBUTE_BUDGET})"
    why = f"CPU colour: {detail}, over EEVEE's {ATTRIBUTE_BUDGET}-attribute limit"
    if settings.method == "NODES":
        why += " (Shader Nodes was requested)"
    return "CPU", why


def add_source(tree):
    """The preview material's radiance source for the CPU method: an Attribute node."""
    src = tree.nodes.new("ShaderNodeAttribute")
    src.attribute_type = "GEOMETRY"
    src.attribute_name = RADIANCE_ATTR
    src.name = src.label = RADIANCE_NODE
    return src, src.outputs["Color"]


# ---------------------------------------------------------------- relighting
_memo: dict = {}  # (object session_uid, kind) -> (key, object-space array)


def object_data(obj, writer):
    """``(storage mesh, object-space (V, n², 3))`` of ``obj``'s own bake (memoised on the
    bake metadata and the mesh size)."""
    mesh = writer.storage_mesh(obj)
    if mesh is None:
        raise ValueError(f"object {obj.name!r} has no {writer.kind} bake of its own")
    slot = (obj.session_uid, writer.kind)
    key = (metadata.signature(obj), mesh.name, len(mesh.vertices))
    hit = _memo.get(slot)
    if hit is None or hit[0] != key:
        hit = (key, writer.read(obj))
        _memo[slot] = hit
    return mesh, hit[1]


def clear_memo():
    _memo.clear()


def write_radiance(obj, writer, radiance: np.ndarray):
    """(V, 3) → :data:`RADIANCE_ATTR` (alpha 1) on ``obj``'s storage mesh; a helper-stored
    bake's copy modifier then copies it too."""
    mesh = writer.storage_mesh(obj)
    v = len(mesh.vertices)
    rgba = np.ones((v, 4), dtype=np.float32)
    rgba[:, :3] = radiance[:v]
    new = mesh.attributes.get(RADIANCE_ATTR) is None
    mesh_attributes.write_color_attribute(mesh, RADIANCE_ATTR, rgba)
    mesh.update()
    if new:
        writer.sync_modifier(obj)


def relight(obj, writer, L_obj):
    _mesh, t = object_data(obj, writer)
    write_radiance(obj, writer, core_relight.exit_radiance(t, L_obj))


def remove_radiance(obj, writer) -> bool:
    """Drop :data:`RADIANCE_ATTR` from ``obj``'s own storage mesh (and the copy of it)."""
    mesh = writer.storage_mesh(obj)
    if mesh is None or mesh.attributes.get(RADIANCE_ATTR) is None:
        return False
    mesh_attributes.remove_attributes(mesh, [RADIANCE_ATTR])
    writer.sync_modifier(obj)
    return True
