"""Probe-lit previews: dynamic objects lit by a baked PRT probe volume (``docs/volumes.md``).

An object gets a probe-lit preview with :func:`setup` (operator ``prt.setup_probe_lit``): each
of its material slots gets a preview material (:mod:`.materials`, the same slot swap, mix and
restore as the surface previews) whose radiance comes from a "PRT Probe Lit" group
(:mod:`.probe_lit_group`) times the material's own base colour (its Principled/Diffuse BSDF
colour, linked through when it is a texture). Two modes (``object.prt_probe.mode``):

``OBJECT``
    :func:`sync` interpolates the relit probes at the object's *evaluated* origin
    (``core.volume_ops.sample``: trilinear with the validity damping) and their spatial gradient
    (same weights), and writes both into the group node; the shader extrapolates to each shading
    point. Redone when the object moves, the lighting changes, the frame changes, or the volume
    is re-baked.
``PIXEL``
    One group per volume samples an irradiance atlas image (``.PRT Probe Atlas · <volume>``:
    per probe the nine quadratic-form weights of ``E``, z-slices laid out side by side) at the
    shading point. :func:`sync` refills the atlas from the matrices when the lighting changes.

State kept here (memory only): per volume the matrices read from its atlas image, the relit
radiance and gradients for the current lighting; per object the signature last written.
Handlers (``depsgraph_update_post``, ``frame_change_post``, ``load_post``, undo/redo) call
:func:`sync`; they are this module's own, registered after :mod:`addon.handlers`.
"""
from __future__ import annotations

import hashlib
import logging

import bpy
import numpy as np
from bpy.app.handlers import persistent

from ....core import volume_ops
from ... import lighting, nodes
from ...preview import materials
from . import object as volume_object
from . import preview as probe_lit_group, display as probe_viz
from . import writer as volume_writer
from .preview import GROUP_NODE

MODES = ("OBJECT", "PIXEL")
ATLAS_PREFIX = ".PRT Probe Atlas · "
METHOD_PREFIX = "PROBE_"   # the preview materials' method tag: PROBE_OBJECT / PROBE_PIXEL
_log = logging.getLogger("prt_baker.preview")

_busy = False
_volumes: dict = {}        # volume object session_uid -> _VolumeState
_object_sigs: dict = {}    # (scene key, object session_uid) -> signature last written
_light_sigs: dict = {}     # scene key -> lighting signature last derived here
stats = {"calls": 0, "object_updates": 0, "relights": 0, "atlas_fills": 0, "scans": 0}
# Per scene: its probe-lit objects and the volumes whose probes are drawn, found by one scan
# of the scene's objects and kept until something could change them (objects added, removed
# or linked: a collection update; set-up and removal; the Show Probes toggle; load, undo and
# redo), so an unrelated edit costs no per-object work (it was ~1.2 µs per object per update).
_users: dict = {}   # scene key -> (targets, displays): lists of objects


def _writer():
    return volume_writer.WRITER


def forget_users():
    """Drop the per-scene lists of probe-lit objects and displayed volumes (rescanned when next asked)."""
    _users.clear()


def reset():
    _object_sigs.clear()
    _light_sigs.clear()
    _users.clear()
    for st in _volumes.values():
        st.atlas_sig = None


def forget_volumes():
    _volumes.clear()
    _writer().forget()
    reset()


# ---------------------------------------------------------------- volume state
class _VolumeState:
    def __init__(self, key, vol, meta):
        self.key = key
        self.vol = vol              # core.volume_ops.Volume
        self.meta = meta
        self.lsig = None
        self.radiance = None        # (NX, NY, NZ, n², 3)
        self.grad = None            # (NX, NY, NZ, 3, n², 3)
        self.atlas_sig = None

    def relight(self, L_world, lsig):
        if self.lsig != lsig or self.radiance is None:
            L = np.zeros((self.vol.order_in ** 2, 3))
            k = min(len(L), L_world.shape[0])
            L[:k] = L_world[:k]
            self.radiance = self.vol.relight(L)
            self.grad = self.vol.gradients(self.radiance)
            self.lsig = lsig
            stats["relights"] += 1
        return self.radiance


def volume_state(vol_obj) -> _VolumeState:
    """The in-memory volume of a baked volume object (``ValueError`` when it has none)."""
    w = _writer()
    if not w.is_baked(vol_obj):
        why = w.not_owned_reason(vol_obj) or "bake it first (PRT ▸ Bake Probe Volume)"
        raise ValueError(f"volume {vol_obj.name!r} has no PRT probe bake: {why}")
    meta = w.metadata(vol_obj)
    img = w.image(vol_obj)
    key = (img.name, meta.get("date"), meta.get("image"), tuple(meta.get("resolution", ())),
           tuple(meta.get("bounds", ())), meta.get("order"), meta.get("order_in"))
    st = _volumes.get(vol_obj.session_uid)
    if st is not None and st.key == key:
        return st
    arrays, side = w.read_arrays(vol_obj)
    vmeta = {"bounds": meta["bounds"], "resolution": meta["resolution"], "order": meta["order"],
             "order_in": meta["order_in"], "product": "volume_sh"}
    vol = volume_ops.Volume(vmeta, arrays["matrix"], arrays["validity"], arrays["valid"], arrays["offset"])
    st = _VolumeState(key, vol, meta)
    _volumes[vol_obj.session_uid] = st
    return st


def volume_changed(vol_obj):
    """Call after (re-)baking ``vol_obj``: its memory state and dependants are recomputed."""
    _volumes.pop(vol_obj.session_uid, None)
    _writer().forget()
    reset()


def lookup(st: _VolumeState, origin) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(R0 (n², 3), G (3, n², 3), valid)`` at world point ``origin`` (relit state)."""
    rad = st.radiance
    s = volume_ops.sample(st.vol, rad, np.asarray(origin, dtype=np.float64)[None], visibility=False)
    return s.coefficients[0], s.apply(st.grad)[0], bool(s.valid[0])


# ---------------------------------------------------------------- the atlas (per pixel)
def atlas_image(vol_obj):
    """The per-pixel irradiance atlas image of ``vol_obj`` (None before a per-pixel set-up)."""
    return bpy.data.images.get(ATLAS_PREFIX + vol_obj.name)


def _fill_atlas(vol_obj, st: _VolumeState):
    """Write the relit weights into the volume's atlas image (made or resized as needed)."""
    px = probe_lit_group.atlas_pixels(st.radiance)
    h, w = px.shape[:2]
    name = ATLAS_PREFIX + vol_obj.name
    img = bpy.data.images.get(name)
    if img is not None and (tuple(img.size) != (w, h) or not img.is_float):
        img.name = name + " (old)"
        if img.users == 0:
            bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True, is_data=True)
        img["prt_probe_atlas"] = vol_obj.name
    img.colorspace_settings.name = "Non-Color"
    if hasattr(img, "use_half_precision"):
        img.use_half_precision = False
    img.alpha_mode = "NONE"
    img.pixels.foreach_set(px.ravel())
    img.update()
    img.file_format = "OPEN_EXR"
    try:
        img.pack()  # kept in the .blend as a float EXR (renders without the add-on's handlers)
    except RuntimeError as ex:  # still drawn now; refilled by the handler after a reload
        _log.warning("PRT probe lit: the probe atlas %r could not be packed into the .blend (%s); "
                     "it is refilled when the file is opened with the add-on enabled", img.name, ex)
    stats["atlas_fills"] += 1
    return img


def pixel_group(vol_obj, st: _VolumeState, img):
    return probe_lit_group.build_pixel(vol_obj.name, img, st.meta["bounds"], st.meta["resolution"])


# ---------------------------------------------------------------- set-up and removal
def check(obj, vol_obj, mode: str = "OBJECT"):
    """``ValueError`` with the reason when ``obj`` cannot be lit by ``vol_obj`` in ``mode``."""
    if obj is None:
        raise ValueError("no object to light")
    if getattr(obj, "type", None) != "MESH":
        raise ValueError(f"{obj.name!r} is {volume_object.describe(obj)}: only mesh objects can be "
                         "probe-lit (Object ▸ Convert ▸ Mesh)")
    if mode not in MODES:
        raise ValueError(f"probe-lit mode must be one of {', '.join(MODES)}, got {mode!r}")
    why = volume_object.not_volume_reason(vol_obj)
    if why:
        raise ValueError(f"cannot light {obj.name!r}: {why}")
    if not _writer().is_baked(vol_obj):
        raise ValueError(f"cannot light {obj.name!r}: volume {vol_obj.name!r} is not baked "
                         "(PRT ▸ Bake Probe Volume)")


def _albedo_link(tree, group_node, original):
    """Link the material's base colour (Principled / Diffuse BSDF) into the group's Albedo."""
    sock_in = group_node.inputs["Albedo"]
    out = nodes.active_output(tree, "ShaderNodeOutputMaterial")
    bsdf = None
    for n in tree.nodes:  # the BSDF the surface came from (before the preview's mix)
        if n.bl_idname in ("ShaderNodeBsdfPrincipled", "ShaderNodeBsdfDiffuse"):
            bsdf = n if bsdf is None else bsdf
    if out is not None:
        src, _ = nodes.linked_from(out.inputs.get("Surface"))
        if src is not None and src.bl_idname in ("ShaderNodeBsdfPrincipled", "ShaderNodeBsdfDiffuse"):
            bsdf = src
    if bsdf is None and original is not None and original.node_tree is None:
        sock_in.default_value = (*original.diffuse_color[:3], 1.0)
        return "material colour"
    if bsdf is None:
        return "default grey (no Principled/Diffuse BSDF)"
    sock = bsdf.inputs.get("Base Color") or bsdf.inputs.get("Color")
    src, src_sock = nodes.linked_from(sock)
    if src is not None:
        tree.links.new(src_sock, sock_in)
        return f"{src.bl_label} → base colour"
    sock_in.default_value = tuple(sock.default_value)
    return "base colour"


def setup(obj, scene, vol_obj, mode: str = "OBJECT", log=None, clear_preview=None) -> str:
    """Give ``obj`` a probe-lit preview from ``vol_obj`` (replacing any preview it has).
    Returns a note for the user. Checks first (``ValueError``), then changes materials.
    ``clear_preview(obj)``: removes a surface PRT preview of ``obj`` first (callers pass
    :func:`addon.preview.objects.remove`, which sits above the registry; without it only the
    preview materials are restored)."""
    check(obj, vol_obj, mode)
    st = volume_state(vol_obj)
    L = _scene_lighting(scene, None)
    st.relight(L, _lighting_key(scene))
    pv = obj.prt_probe
    remove(obj, keep_mode=True)

    # a surface PRT preview would fight over the slots
    if clear_preview is not None:
        clear_preview(obj)
    else:
        materials.restore(obj)
    settings = scene.prt_preview
    if mode == "OBJECT":
        group = probe_lit_group.ProbeLitGroup.build()
    else:
        img = _fill_atlas(vol_obj, st)
        st.atlas_sig = st.lsig
        group = pixel_group(vol_obj, st, img)
    notes = []

    def make(i, n, original):
        def add_source(tree):
            node = tree.nodes.new("ShaderNodeGroup")
            node.node_tree = group
            node.name = node.label = GROUP_NODE
            notes.append(_albedo_link(tree, node, original))
            return node, node.outputs["Radiance"]

        return materials.build(obj, i, n, original, METHOD_PREFIX + mode, add_source, settings.keep_original,
                               settings.mix)

    materials.assign(obj, make)
    pv.mode, pv.volume, pv.active = mode, vol_obj, True
    forget_users()
    kind = "per object (origin + gradient)" if mode == "OBJECT" else "per pixel (probe atlas)"
    pv.note = f"lit by {vol_obj.name} {kind}; albedo: {', '.join(sorted(set(notes)))}"
    _object_sigs.pop((_scene_key(scene), obj.session_uid), None)
    sync(scene, force=False)
    if log is not None:
        log.info(f"{obj.name}: {pv.note}")
    return pv.note


def remove(obj, keep_mode: bool = False) -> bool:
    """Restore ``obj``'s materials (probe-lit ones only). Returns True if it had any."""
    had = False
    if any(str(m.get(materials.KEY, "")).startswith(METHOD_PREFIX) for m in materials.preview_materials(obj)):
        had = materials.restore(obj)
    pv = getattr(obj, "prt_probe", None)
    forget_users()
    if pv is not None:
        pv.active = False
        if not keep_mode:
            pv.mode = "NONE"
            pv.note = ""
    for k in [k for k in _object_sigs if k[1] == obj.session_uid]:
        del _object_sigs[k]
    return had


# ---------------------------------------------------------------- keeping it current
def _scene_key(scene):
    return getattr(scene, "session_uid", None) or scene.name


def update_display(vol_obj):
    """After the Show Probes toggle or the probe size changed: draw the volume's probes (with
    the scene's lighting) or remove them."""
    if not vol_obj.prt_volume.show_probes:
        probe_viz.remove(vol_obj)
        return
    scene = bpy.context.scene
    L = _scene_lighting(scene, None)
    if L is not None:
        probe_viz.refresh(vol_obj, volume_state(vol_obj), L, _lighting_key(scene), force=True)


def _lighting_key(scene) -> str:
    return hashlib.blake2b(scene.prt_light.coefficients.encode(), digest_size=8).hexdigest()


def _scene_lighting(scene, depsgraph, force=False):
    s = scene.prt_light
    key = _scene_key(scene)
    if s.auto_update or not s.coefficients or force:
        sig = lighting.lighting_signature(scene, depsgraph)
        if force or not s.coefficients or _light_sigs.get(key) != sig:
            # The surface previews' handler may have derived it already for this signature.
            if force or not s.coefficients or lighting.DERIVED.get(key) != sig:
                lighting.update_scene(scene, depsgraph)
            _light_sigs[key] = sig
    return lighting.stored(scene)


def _targets(scene):
    return [o for o in scene.objects
            if o.type == "MESH" and getattr(getattr(o, "prt_probe", None), "active", False)]


def _volume_cleared(vol_obj) -> bool:
    """The probe-lit preview's volume is gone or its bake was cleared (no metadata): the
    preview is removed. A bake that is only stale or missing its atlas file keeps the
    preview, with a note, until it is re-baked or found."""
    if vol_obj is None:
        return True
    try:
        return volume_object.is_volume(vol_obj) and _writer().metadata(vol_obj) is None
    except ReferenceError:
        return True


def has_targets(scene) -> bool:
    """Some object of ``scene`` has a probe-lit preview (the index: no scan on a redraw)."""
    return scene is not None and bool(_probe_users(scene)[0])


def _probe_users(scene, depsgraph=None):
    """``(targets, displays)`` of ``scene`` from the index (:data:`_users`); a collection
    update in ``depsgraph`` (objects added, removed, linked, duplicated) rescans."""
    key = _scene_key(scene)
    if depsgraph is not None and key in _users:
        if any(isinstance(u.id, bpy.types.Collection) for u in depsgraph.updates):
            del _users[key]
    entry = _users.get(key)
    if entry is not None:
        try:  # a removed object that slipped past (ReferenceError): scan again
            if all(o.name is not None for o in entry[0]) and all(o.name is not None for o in entry[1]):
                return entry
        except ReferenceError:
            pass
    stats["scans"] += 1
    entry = (_targets(scene), probe_viz.displayed_volumes(scene))
    _users[key] = entry
    return entry


def sync(scene, depsgraph=None, force: bool = False) -> dict:
    """Bring ``scene``'s probe-lit previews (and probe displays) up to date."""
    global _busy
    result = {"objects": [], "atlases": [], "displays": []}
    if _busy or scene is None or not hasattr(scene, "prt_light"):
        return result
    _busy = True
    try:
        _sync(scene, depsgraph, force, result)
    finally:
        _busy = False
    return result


def _sync(scene, depsgraph, force, result):
    stats["calls"] += 1
    targets, displays = _probe_users(scene, depsgraph)
    if not targets and not displays:
        return
    gone = [o for o in targets if _volume_cleared(o.prt_probe.volume)]
    for obj in gone:  # its volume's bake was cleared (or the volume deleted): no light to show
        vol = obj.prt_probe.volume
        remove(obj, keep_mode=True)
        obj.prt_probe.note = (f"removed: volume {vol.name!r} has no bake any more (bake it and set up "
                              "the probe lighting again)" if vol is not None else
                              "removed: its volume was deleted")
        _log.info("PRT probe lit: %s: %s", obj.name, obj.prt_probe.note)
        result["objects"].append(obj.name)
    if gone:
        targets, displays = _probe_users(scene)
    L = _scene_lighting(scene, depsgraph)
    if L is None:
        return
    lsig = _lighting_key(scene)
    skey = _scene_key(scene)
    mix = float(scene.prt_preview.mix)
    for obj in targets:
        pv = obj.prt_probe
        vol_obj = pv.volume
        try:
            check(obj, vol_obj, pv.mode)
            st = volume_state(vol_obj)
        except ValueError as ex:
            if pv.note != f"not updated: {ex}":
                pv.note = f"not updated: {ex}"
            _log.warning("PRT probe lit: %s: %s", obj.name, ex)
            continue
        st.relight(L, lsig)
        mats = materials.preview_materials(obj, own=True)
        if pv.mode == "PIXEL":
            if force or st.atlas_sig != st.lsig:
                _fill_atlas(vol_obj, st)
                st.atlas_sig = st.lsig
                result["atlases"].append(vol_obj.name)
            sig = (st.key, lsig, "PIXEL", round(mix, 6), len(mats))
        else:
            ev = obj
            if depsgraph is not None:
                try:
                    ev = obj.evaluated_get(depsgraph)
                except (RuntimeError, ReferenceError):
                    ev = obj
            origin = np.array(ev.matrix_world.translation, dtype=np.float64)
            sig = (st.key, lsig, "OBJECT", tuple(np.round(origin, 7)), round(mix, 6), len(mats))
        okey = (skey, obj.session_uid)
        if not force and _object_sigs.get(okey) == sig:
            continue
        if pv.mode == "OBJECT":
            R0, G, valid = lookup(st, origin)
            values = probe_lit_group.object_inputs(R0, G)
            for mat in mats:
                probe_lit_group.ProbeLitGroup.write_inputs(mat, values, origin=origin)
        materials.set_mix(mats, mix)
        _object_sigs[okey] = sig
        result["objects"].append(obj.name)
        stats["object_updates"] += 1
    for vol_obj in displays:
        try:
            if probe_viz.refresh(vol_obj, volume_state(vol_obj), L, lsig, force=force):
                result["displays"].append(vol_obj.name)
        except ValueError as ex:
            _log.warning("PRT probe display: %s: %s", vol_obj.name, ex)


# ---------------------------------------------------------------- handlers
def _handlers():
    @persistent
    def prt_probe_lit_depsgraph(scene, depsgraph=None):
        if not _busy:
            sync(scene, depsgraph)

    @persistent
    def prt_probe_lit_frame(scene, depsgraph=None):
        if not _busy:
            sync(scene, depsgraph)

    @persistent
    def prt_probe_lit_load(*_args):
        forget_volumes()
        for scene in bpy.data.scenes:
            try:
                sync(scene, None, force=True)
            except Exception as ex:  # noqa: BLE001 - a handler never stops the load
                _log.warning("PRT probe lit: %s: %s", scene.name, ex)

    @persistent
    def prt_probe_lit_undo(*_args):
        forget_volumes()

    h = bpy.app.handlers
    return ((h.depsgraph_update_post, prt_probe_lit_depsgraph), (h.frame_change_post, prt_probe_lit_frame),
            (h.load_post, prt_probe_lit_load), (h.undo_post, prt_probe_lit_undo),
            (h.redo_post, prt_probe_lit_undo))


_installed = []


def register():
    for lst, fn in _handlers():
        for old in [f for f in lst if getattr(f, "__name__", "") == fn.__name__]:
            lst.remove(old)
        lst.append(fn)
        _installed.append((lst, fn))


def unregister():
    while _installed:
        lst, fn = _installed.pop()
        if fn in lst:
            lst.remove(fn)
    forget_volumes()
