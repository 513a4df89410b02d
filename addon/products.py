"""The Blender side of the product registry: mirrors :data:`core.products.PRODUCTS`.

Per kind a :class:`BlenderProduct` says how a core product is baked from the scene (its core
job and settings), where it is stored (its writer: :mod:`.storage`), how it is previewed (its
node group in :data:`.preview.groups.GROUPS`) and exported (:mod:`.export`), plus the short
summary the panels show. ``tests/blender/test_products.py`` checks that every core product
has all of them and a section in ``docs/architecture.md``.

Everything that asks "is this object baked?" asks :func:`is_baked`; the status text panels
and properties show comes from :func:`status`.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

from ..core import products as core_products
from . import export
from .preview import groups
from .storage import ldprt as ldprt_storage
from .storage import metadata, owner
from .storage.mesh_attributes import AttributeWriter
from .storage.volume_images import VolumeWriter

DEFAULT_KIND = "sh_transfer"

# Product folders (addon/products/<kind>/) beside this module until the registry itself becomes
# that package: a module with __path__ imports submodules like a package (issue 19).
__path__ = [__file__[:-3]]  # noqa: E305


@dataclasses.dataclass(frozen=True)
class BlenderProduct:
    kind: str
    label: str
    writer: AttributeWriter
    preview: object          # a preview.groups entry (build, write_inputs, attribute_count)
    exporter: object         # an export.Exporter
    make_job: Callable       # (meshes, core settings, log) -> core.jobs.ChunkedJob
    settings_type: type      # the core settings dataclass
    entry: Callable          # (inp, result, settings dict) -> the product's metadata keys
    summary: Callable        # (metadata entry) -> "order 3, shadowed, 256 samples"
    details: Callable | None = None  # (metadata entry) -> status lines (None: the vertex products')

    @property
    def core(self):
        return core_products.get(self.kind)


# ---------------------------------------------------------------- sh_transfer
from ..core.transfer import ATTRIBUTE_PATTERN as TRANSFER_PATTERN  # noqa: E402  (glTF: _PRT_T{C}_{K})


def _transfer_job(meshes, settings, log):
    from ..core import transfer

    return transfer.TransferBake(meshes, settings, log)


def _transfer_entry(inp, result, settings) -> dict:
    from ..core import sh

    return {
        "order": int(settings["order"]),
        "mode": str(settings["mode"]),
        "samples": int(settings["samples"]),
        "bounces": int(settings.get("bounces") or 0),
        "seed": int(settings.get("seed", 0)),
        "sampling": settings.get("sampling"),
        "convention": result.metadata.get("convention") or sh.convention(),
        "core": {k: result.metadata.get(k) for k in
                 ("prt_baker_version", "ray_backend", "rays", "pattern", "estimator") if k in result.metadata},
        "albedo_notes": getattr(inp, "notes", None) or None,
    }


def _transfer_summary(meta) -> str:
    return f"order {meta.get('order')}, {meta.get('mode')}, {meta.get('samples')} samples"


def _transfer_settings_type():
    from ..core import transfer

    return transfer.BakeSettings


TRANSFER = BlenderProduct(
    kind="sh_transfer",
    label="PRT transfer",
    writer=AttributeWriter("sh_transfer", TRANSFER_PATTERN, "transfer", "PRT Transfer", "prt_bake_order"),
    preview=groups.GROUPS["sh_transfer"],
    exporter=export.EXPORTERS["sh_transfer"],
    make_job=_transfer_job,
    settings_type=_transfer_settings_type(),
    entry=_transfer_entry,
    summary=_transfer_summary,
)

# ---------------------------------------------------------------- volume_sh
def _volume_job(meshes, settings, log):
    from ..core import volume

    return volume.VolumeBake(meshes, settings, log)


def _volume_entry(inp, result, settings) -> dict:
    return {"settings": dict(settings), "core": result.metadata}


def _volume_summary(meta) -> str:
    res = "×".join(str(v) for v in meta.get("resolution", ()))
    return f"{res} probes, order {meta.get('order')}×{meta.get('order_in')}, {meta.get('probes_invalid', 0)} invalid"


def _volume_details(meta) -> list:
    where = "packed in the .blend" if meta.get("storage") == "packed" else f"in {meta.get('path')}"
    out = [f"probe atlas {meta.get('image')!r}, {where}"]
    if meta.get("date"):
        out.append(f"Baked {meta['date']}")
    return out


def _volume_settings_type():
    from ..core import volume

    return volume.VolumeSettings


VOLUME = BlenderProduct(
    kind="volume_sh",
    label="PRT probe volume",
    writer=VolumeWriter(),
    preview=groups.GROUPS["volume_sh"],
    exporter=export.EXPORTERS["volume_sh"],
    make_job=_volume_job,
    settings_type=_volume_settings_type(),
    entry=_volume_entry,
    summary=_volume_summary,
    details=_volume_details,
)

# ---------------------------------------------------------------- ldprt
def _ldprt_job(transfers, settings, log):
    """LDPRT is a post-pass: its "meshes" are ``{name: transfer (V, n², 3)}`` (addon/ldprt.py)."""
    from ..core import ldprt

    return ldprt.FitJob(transfers, settings)


def _ldprt_entry(inp, result, settings) -> dict:
    return {"order": int(result.metadata.get("order")), "lobes": int(result.metadata.get("lobes")),
            "iterations": int(result.metadata.get("iterations")), "sign_rule": result.metadata.get("sign_rule")}


def _ldprt_summary(meta) -> str:
    err = (meta.get("error_summary") or {}).get("mean")
    lobes = meta.get("lobes")
    text = f"{lobes} lobe{'s' if lobes != 1 else ''}, order {meta.get('order')}"
    return text + (f", mean fit error {100 * err:.1f} %" if err is not None else "")


def _ldprt_settings_type():
    from ..core import ldprt

    return ldprt.Settings


LDPRT = BlenderProduct(
    kind="ldprt",
    label="LDPRT lobes",
    writer=ldprt_storage.WRITER,
    preview=groups.GROUPS["ldprt"],
    exporter=export.EXPORTERS["ldprt"],
    make_job=_ldprt_job,
    settings_type=_ldprt_settings_type(),
    entry=_ldprt_entry,
    summary=_ldprt_summary,
)

# ---------------------------------------------------------------- sh_transfer_texel
def _texel_job(meshes, settings, log):
    """Texel bakes need targets (UV layouts): addon/texel_runner.py builds the core job itself."""
    raise ValueError("a texel bake is run by addon.texel_runner.TexelRunner (prt.bake_texels)")


def _texel_summary(meta) -> str:
    res = "×".join(str(v) for v in meta.get("resolution", ()))
    return f"{res} texels on UV map {meta.get('uv_map')!r}, order {meta.get('order')}, {meta.get('mode')}, " \
           f"{meta.get('samples')} samples"


def _texel_details(meta) -> list:
    where = "packed in the .blend" if meta.get("storage") == "packed" else f"in {meta.get('folder')}"
    out = [f"{len(meta.get('parts') or [])} float images, {where}"]
    if meta.get("date"):
        out.append(f"Baked {meta['date']}")
    return out


def _texel_settings_type():
    from ..core import transfer

    return transfer.BakeSettings


from .storage import texel_images  # noqa: E402

TEXEL = BlenderProduct(
    kind="sh_transfer_texel",
    label="PRT transfer (image)",
    writer=texel_images.WRITER,
    preview=groups.GROUPS["sh_transfer_texel"],
    exporter=export.EXPORTERS["sh_transfer_texel"],
    make_job=_texel_job,
    settings_type=_texel_settings_type(),
    entry=lambda inp, result, settings: {},   # the runner writes the entry (addon/texel_runner.py)
    summary=_texel_summary,
    details=_texel_details,
)

PRODUCTS = {p.kind: p for p in (TRANSFER, VOLUME, LDPRT, TEXEL)}

# Core products without a Blender side yet (kind -> what it lacks). tests/blender/test_products.py
# expects exactly these to lack one: adding a product's Blender side means removing it here.
PENDING = {"shadow_field": "issue 19: the registry entry (a writer with staleness and clear, a GROUPS preview group, an exporter); the bake, storage and AO-field preview live in addon/products/shadow_field/"}


def get(kind: str = DEFAULT_KIND) -> BlenderProduct:
    try:
        return PRODUCTS[kind]
    except KeyError:
        raise ValueError(f"no Blender support for bake product {kind!r}; known: {', '.join(PRODUCTS)}") from None


def kinds() -> tuple[str, ...]:
    return tuple(PRODUCTS)


# ---------------------------------------------------------------- "is it baked?"
def baked_kinds(obj) -> list[str]:
    """Kinds ``obj`` holds a bake of its own of (stale or not), in registry order."""
    if not metadata.has_any(obj):
        return []
    return [k for k, p in PRODUCTS.items() if p.writer.is_baked(obj)]


def is_baked(obj, kind: str | None = None) -> bool:
    """The one "is it baked?" predicate: ``obj`` has metadata and stored data of its own of
    ``kind`` (any product when None). Copies and linked duplicates that merely see another
    object's data are not baked."""
    if not metadata.has_any(obj):
        return False
    if kind is not None:
        w = get(kind).writer
        return _stores_on(w, obj) and w.is_baked(obj)
    return any(_stores_on(p.writer, obj) and p.writer.is_baked(obj) for p in PRODUCTS.values())


def _stores_on(writer, obj) -> bool:
    """``obj`` is of a type ``writer`` stores on (meshes, unless it says otherwise)."""
    return getattr(obj, "type", None) in getattr(writer, "object_types", ("MESH",))


def has_any_data(obj) -> bool:
    """Anything the add-on wrote for ``obj`` (metadata, a copy modifier, attributes)."""
    if metadata.has_any(obj):
        return True
    for p in PRODUCTS.values():
        if p.writer.modifier(obj) is not None:
            return True
        data = getattr(obj, "data", None)
        if getattr(obj, "type", None) == "MESH" and data is not None and p.writer.mesh_names(data):
            return True
    return False


def clear(obj) -> bool:
    """Remove every product's bake of ``obj`` (only what ``obj`` owns; see storage.owner)."""
    from . import scene_state

    changed = False
    for p in PRODUCTS.values():
        changed = p.writer.clear(obj) or changed
    if changed:
        scene_state.forget()
    return changed


@dataclasses.dataclass
class Status:
    """What the panels and ``obj.prt.status`` say about one product's bake on an object."""

    baked: bool
    stale: str            # why the bake is outdated, "" when it is not (or not baked)
    text: str             # one line: "Not baked" | "Stale: …" | "Baked: order 3, …"
    details: list         # further lines (storage, date, why a copy is not baked)


def status(obj, kind: str = DEFAULT_KIND) -> Status:
    p = get(kind)
    w = p.writer
    meta = w.metadata(obj)
    if meta is None:
        return Status(False, "", "Not baked", [])
    if not w.is_baked(obj):
        why = w.not_owned_reason(obj) or w.stale_reason(obj, meta) or "the baked data is missing"
        return Status(False, "", "Not baked", [why])
    reason = w.stale_reason(obj, meta) or ""
    if p.details is not None:
        details = p.details(meta)
    else:
        where = "the mesh" if meta.get("storage") == "mesh" else "a helper mesh (modifiers)"
        details = [f"{meta.get('vertex_count')} vertices, stored on {where}"]
        if meta.get("date"):
            details.append(f"Baked {meta['date']}")
    text = f"Stale: {reason}" if reason else f"Baked: {p.summary(meta)}"
    return Status(True, reason, text, details)


# ---------------------------------------------------------------- writing a result
def write_result(product: BlenderProduct, inputs, result, settings: dict, log) -> list[str]:
    """Store each receiver's arrays (object space) + metadata. Returns the object names written.

    Every object is checked before the first write (a vanished or edited object is skipped
    with a warning)."""
    import bpy

    from ..core import frames

    plan = []
    arrays = result.array(product.writer.array)
    for inp in inputs:
        if inp.role != "receiver":
            continue
        obj = bpy.data.objects.get(inp.name)
        if obj is None or obj.type != "MESH":
            log.warning(f"Object {inp.name!r} was removed during the bake; skipped")
            continue
        a = arrays.get(inp.name)
        if a is None:
            log.warning(f"No {product.writer.array} computed for {inp.name!r}")
            continue
        if a.shape[0] != inp.vertex_count:
            raise ValueError(f"{inp.name!r}: {product.writer.array} has {a.shape[0]} rows for "
                             f"{inp.vertex_count} vertices")
        if inp.store_on_mesh and len(obj.data.vertices) != inp.vertex_count:
            log.warning(f"Object {inp.name!r} changed during the bake; skipped (bake it again)")
            continue
        plan.append((obj, inp, a))
    written = []
    for obj, inp, a in plan:
        w = product.writer
        if w.metadata(obj) is not None:
            reason = w.stale_reason(obj, topology=inp.topology_hash)
            if reason:
                log.info(f"Object {obj.name!r}: the previous bake was stale ({reason}); replaced")
        R = frames.world_rotation(inp.matrix_world)
        local = product.core.to_object_space({product.writer.array: a}, R)[product.writer.array]
        w.write(obj, inp, local, product.entry(inp, result, settings))
        written.append(obj.name)
    from . import scene_state

    scene_state.forget()
    return written


# ---------------------------------------------------------------- file life cycle
def _holders(obj):
    for p in PRODUCTS.values():
        st = p.writer.storage(obj)
        if st is not None:
            yield obj, st.holder, p.kind


def after_load(data):
    """New session ids after a file load: re-stamp every owner tag (storage.owner, rule 3)."""
    owner.new_session()
    triples = [t for obj in data.objects if obj.library is None and metadata.has_any(obj)
               for t in _holders(obj)]
    owner.restamp(triples)


def before_save(data):
    """Owner tags carry their owner's current name into the file (renames survive reloads);
    LDPRT's band images and the transfer previews' lighting image are packed with their
    current pixels."""
    owner.refresh_names(data)
    from .preview import band_images, sh_image

    band_images.pack()
    sh_image.pack()
