"""Scene lighting → SH radiance coefficients (world frame), stored on the scene.

What is read (see ``docs/preview.md``):

- the World's active output → Background (or Emission) node: ``Strength`` × ``Color``;
- ``Color`` linked to an Environment Texture (equirectangular): the image is projected with
  ``core.envmap.project`` once and cached in the *texture* frame; a Mapping node feeding the
  texture's ``Vector`` only rotates that cached projection (no re-projection);
- ``Color`` not linked: a constant environment (DC only);
- Sun lights: an SH disk of the sun's angular diameter (``sun.angle``) around the light's +Z
  axis (the sun shines along its local −Z, so +Z points *towards* the sun), scaled so a facing
  white diffuse surface receives irradiance ``strength`` (Blender's sun unit, W/m²).

Direction convention of the Mapping node, checked against Cycles
(``tests/blender/test_lighting_mapping.py``): with vector type Point/Vector the texture is
looked up at ``M d`` for view direction ``d`` (``M = R_xyz(rotation) · diag(scale)``); with
Texture at ``M⁻¹ d``. The world radiance is therefore ``L(s) = E(M s)`` and its coefficients
are ``rotate(E, M⁻¹)`` (``core.sh_rotate`` semantics: rotating by ``R`` gives ``f(R⁻¹ s)``).

The result is stored at order :data:`MAX_ORDER` (8) as JSON in ``scene.prt_light.coefficients``;
consumers truncate to their order (truncation commutes with rotation).
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Euler

from ..core import color, envmap, frames, sh_lights, tolerances
from ..core.log import Log
from . import nodes

MAX_ORDER = 8
ENV_MAX_WIDTH = 512          # images are box-filtered (solid-angle exact) to at most this width
MIN_SUN_HALF_ANGLE = 1e-4    # radians; a sun with angle 0 is treated as this tiny disk
_ROUND = 7                   # decimals kept in change signatures
# scene key -> the lighting signature last derived into scene.prt_light (by the surface
# previews' handler or a probe volume's): neither derives it twice for one signature.
DERIVED: dict = {}


# ---------------------------------------------------------------- property group
class PRT_PG_lighting(bpy.types.PropertyGroup):
    """``scene.prt_light``: where the preview lighting comes from, and the projected result."""

    auto_update: bpy.props.BoolProperty(
        name="Track Scene Lighting", default=True,
        description="Re-derive the SH lighting when the world (mapping rotation, strength, image) "
                    "or the sun lights change, and update the previews (no re-bake needed)")
    use_world: bpy.props.BoolProperty(
        name="World", default=True, description="Include the World background in the SH lighting")
    use_suns: bpy.props.BoolProperty(
        name="Sun Lights", default=True,
        description="Include Sun lights (as disks of their angular diameter) in the SH lighting")
    coefficients: bpy.props.StringProperty(
        name="SH Lighting", options={'HIDDEN'},
        description="World-frame SH radiance coefficients (JSON, order 8, RGB)")
    env_cache: bpy.props.StringProperty(
        name="Environment Cache", options={'HIDDEN'},
        description="Projection of the environment image in its texture frame (JSON)")
    source: bpy.props.StringProperty(name="Source", description="What the SH lighting was derived from")
    notes: bpy.props.StringProperty(name="Notes", description="Warnings of the last projection")


# ---------------------------------------------------------------- world parsing
@dataclass
class WorldInfo:
    kind: str = "none"                  # "image" | "color" | "none"
    image: object = None
    image_key: str = ""
    mapping: np.ndarray = field(default_factory=lambda: np.eye(3))   # lookup = mapping @ d
    strength: float = 1.0
    color: tuple = (0.0, 0.0, 0.0)
    notes: list = field(default_factory=list)   # [(level, message)]

    def signature(self):
        return (self.kind, self.image_key, tuple(np.round(self.mapping, _ROUND).ravel()),
                round(float(self.strength), _ROUND), tuple(round(float(c), _ROUND) for c in self.color))


def _mapping_matrix(node, notes) -> np.ndarray:
    """3×3 ``M`` with lookup = ``M d`` for a Mapping node."""
    def val(name, default):
        sock = node.inputs.get(name)
        if sock is None:
            return np.array(default, dtype=np.float64)
        if sock.is_linked:
            notes.append(("WARNING", f"Mapping node '{node.name}': linked '{name}' input is not "
                                     "evaluated; its unlinked value is used"))
        return np.array(sock.default_value[:], dtype=np.float64)

    vtype = node.vector_type
    rot = val("Rotation", (0.0, 0.0, 0.0))
    scale = val("Scale", (1.0, 1.0, 1.0))
    R = np.array(Euler(tuple(rot), "XYZ").to_matrix(), dtype=np.float64)
    if vtype in ("POINT", "TEXTURE"):
        loc = val("Location", (0.0, 0.0, 0.0))
        if np.abs(loc).max() > 1e-9:
            notes.append(("WARNING", f"Mapping node '{node.name}': Location distorts a world "
                                     "lookup and is ignored"))
    if np.any(np.abs(scale) < 1e-12):
        notes.append(("WARNING", f"Mapping node '{node.name}': zero scale is ignored"))
        scale = np.ones(3)
    S = np.diag(scale)
    if vtype in ("POINT", "VECTOR"):
        M = R @ S
    elif vtype == "TEXTURE":
        M = np.diag(1.0 / scale) @ R.T
    else:  # NORMAL
        M = R @ np.diag(1.0 / scale)
    return M


def _orthonormal(M, notes, what) -> np.ndarray:
    """Closest orthogonal matrix (keeps a mirror, :func:`core.frames.world_rotation`); warns
    when ``M`` is not a similarity."""
    sv = np.linalg.svd(M, compute_uv=False)
    if sv.max() - sv.min() > tolerances.SIMILARITY_SPREAD * sv.max():
        notes.append(("WARNING", f"{what}: non-uniform scale distorts the environment; "
                                 "only its rotation is used"))
    return frames.world_rotation(M)


def _vector_source(env_node, notes) -> np.ndarray:
    """Lookup matrix for what feeds an Environment Texture's Vector input."""
    M = np.eye(3)
    node, sock = nodes.linked_from(env_node.inputs.get("Vector"))
    hops = 0
    while node is not None and hops < nodes.MAX_DEPTH:
        hops += 1
        if node.bl_idname == "ShaderNodeMapping":
            M = M @ _mapping_matrix(node, notes)
            node, sock = nodes.linked_from(node.inputs.get("Vector"))
            continue
        if node.bl_idname == "ShaderNodeTexCoord":
            if sock.name not in ("Generated", "Object", "Normal") or (
                    sock.name == "Object" and node.object is not None):
                notes.append(("WARNING", f"Texture Coordinate '{sock.name}' output is not a world "
                                         "direction; it is treated as the view direction"))
            break
        notes.append(("WARNING", f"'{node.name}' ({node.bl_idname}) before the Environment Texture "
                                 "is not supported; treated as the view direction"))
        break
    return _orthonormal(M, notes, "Mapping")


def image_key(image) -> str:
    """Cheap identity of an image's content (no pixel read): name, file, size, colour space."""
    parts = (image.name, image.filepath_raw, image.source, tuple(image.size), bool(image.is_float),
             image.colorspace_settings.name, image.packed_file is not None, image.is_dirty,
             getattr(image, "generated_type", ""))
    return hashlib.blake2b(repr(parts).encode(), digest_size=10).hexdigest()


def describe_world(world) -> WorldInfo:
    """Parse ``world`` (original or evaluated) into a :class:`WorldInfo`. Reads no pixels."""
    info = WorldInfo()
    if world is None:
        info.notes.append(("WARNING", "The scene has no World: no environment lighting"))
        return info
    uses_nodes = world.node_tree is not None
    if uses_nodes and bpy.app.version < (5, 0, 0):
        uses_nodes = bool(world.use_nodes)
    if not uses_nodes:
        info.kind, info.color = "color", tuple(world.color[:3])
        return info
    out = nodes.active_output(world.node_tree, "ShaderNodeOutputWorld")
    if out is None:
        info.notes.append(("WARNING", f"World '{world.name}' has no World Output node: no environment lighting"))
        return info
    node, _ = nodes.linked_from(out.inputs.get("Surface"))
    if node is None:
        info.notes.append(("WARNING", f"World '{world.name}' output is not connected: no environment lighting"))
        return info
    if node.bl_idname not in ("ShaderNodeBackground", "ShaderNodeEmission"):
        info.kind, info.color = "color", tuple(world.color[:3])
        info.notes.append(("WARNING", f"World shader '{node.name}' ({node.bl_idname}) is not supported: "
                                      "using the world's viewport colour"))
        return info
    info.strength = float(node.inputs["Strength"].default_value)
    if node.inputs["Strength"].is_linked:
        info.notes.append(("WARNING", "A linked Background Strength is not evaluated; its value is used"))
    col = node.inputs["Color"]
    info.color = tuple(col.default_value[:3])
    info.kind = "color"
    src, _ = nodes.linked_from(col)
    if src is None:
        return info
    if src.bl_idname != "ShaderNodeTexEnvironment":
        info.notes.append(("WARNING", f"'{src.name}' ({src.bl_idname}) feeding the Background is not "
                                      "supported (only an Environment Texture): using the Background colour"))
        return info
    if src.image is None:
        info.notes.append(("WARNING", f"Environment Texture '{src.name}' has no image: "
                                      "using the Background colour"))
        return info
    if src.projection != "EQUIRECTANGULAR":
        info.notes.append(("WARNING", f"Environment Texture projection {src.projection} is not supported "
                                      "(only Equirectangular): using the Background colour"))
        return info
    if tuple(src.image.size[:]) == (0, 0):          # reading .size loads the file if it can
        info.notes.append(("WARNING", f"Image '{src.image.name}' has no pixels (missing file?): "
                                      "using the Background colour"))
        return info
    info.kind, info.image = "image", src.image
    info.image_key = image_key(src.image)
    info.mapping = _vector_source(src, info.notes)
    return info


# ---------------------------------------------------------------- image → SH
def image_pixels(image, notes=None) -> np.ndarray:
    """``(H, W, 3) float32`` scene-linear pixels, row 0 = TOP (Blender stores bottom-up)."""
    w, h = image.size[:]
    buf = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(buf)
    px = buf.reshape(h, w, 4)[::-1, :, :3]
    if not image.is_float:
        cs = image.colorspace_settings.name
        if cs not in ("Non-Color", "Raw", "Linear Rec.709", "scene_linear"):
            if cs != "sRGB" and notes is not None:
                notes.append(("WARNING", f"Image '{image.name}': colour space '{cs}' is decoded as sRGB"))
            px = color.srgb_to_linear(px)
    return np.ascontiguousarray(px, dtype=np.float32)


def downsample_equirect(px: np.ndarray, max_width: int = ENV_MAX_WIDTH) -> np.ndarray:
    """Box-filter an equirect image by an integer factor so width ≤ ``max_width``.

    Rows are averaged with solid-angle weights, so every coarse pixel carries exactly the
    integral of the fine pixels it covers.
    """
    h, w = px.shape[:2]
    f = max(1, math.ceil(w / max_width))
    while f > 1 and (w % f or h % f):
        f -= 1
    if f == 1:
        return px
    wts = envmap.equirect_row_solid_angles(h, w).reshape(h // f, f)
    blocks = px.reshape(h // f, f, w // f, f, 3).mean(axis=3)             # columns: plain mean
    out = (blocks * wts[:, :, None, None]).sum(axis=1) / wts.sum(axis=1)[:, None, None]
    return np.ascontiguousarray(out, dtype=np.float32)


def project_pixels(px: np.ndarray, order: int = MAX_ORDER) -> np.ndarray:
    """``(H, W, 3)`` top-first equirect radiance → ``(n², 3)`` SH in the texture frame."""
    return np.asarray(envmap.project(downsample_equirect(px), order, mapping="equirect"), dtype=np.float64)


_env_memo: dict = {}   # image_key -> (n², 3) at MAX_ORDER


def image_coefficients(image, settings=None, force: bool = False, notes=None) -> np.ndarray:
    """SH (texture frame, order 8) of ``image``, from the memo / scene cache unless ``force``."""
    key = image_key(image)
    if not force:
        if key in _env_memo:
            return _env_memo[key]
        if settings is not None and settings.env_cache:
            try:
                data = json.loads(settings.env_cache)
                if data.get("key") == key and data.get("order") == MAX_ORDER:
                    c = np.array(data["coefficients"], dtype=np.float64).reshape(-1, 3)
                    _env_memo[key] = c
                    return c
            except (ValueError, KeyError, TypeError):
                pass
    c = project_pixels(image_pixels(image, notes), MAX_ORDER)
    _env_memo[key] = c
    if settings is not None:
        settings.env_cache = json.dumps({"key": key, "image": image.name, "order": MAX_ORDER,
                                         "frame": "texture", "coefficients": np.round(c, 9).ravel().tolist()})
    return c


def clear_memo():
    _env_memo.clear()


# ---------------------------------------------------------------- lights
def _light_objects(scene, depsgraph=None):
    if depsgraph is not None:
        objs = [o for o in depsgraph.objects if o.type == "LIGHT"]
    else:
        objs = [o for o in scene.objects if o.type == "LIGHT"]
    return [o for o in objs if not o.hide_render]


def sun_entries(scene, depsgraph=None, notes=None) -> list:
    """``[(direction_to_sun (3,), half_angle, rgb * strength)]`` of the visible Sun lights."""
    out, skipped = [], 0
    for o in _light_objects(scene, depsgraph):
        light = o.data
        if light.type != "SUN":
            skipped += 1
            continue
        m = np.array(o.matrix_world, dtype=np.float64)
        d = m[:3, 2]
        n = np.linalg.norm(d)
        if n < 1e-12:
            continue
        half = max(float(light.angle) * 0.5, MIN_SUN_HALF_ANGLE)
        out.append((d / n, half, np.array(light.color[:3], dtype=np.float64) * float(light.energy)))
    if skipped and notes is not None:
        notes.append(("WARNING", f"{skipped} non-Sun light(s) ignored: PRT lighting is distant "
                                 "(world and sun lights only)"))
    return out


def sun_coefficients(entries, order: int = MAX_ORDER) -> np.ndarray:
    L = np.zeros((order * order, 3))
    for direction, half, rgb in entries:
        # normalize="exit": facing albedo-1 surface exits `color`, i.e. irradiance π·color.
        # Blender's sun strength is the irradiance, hence color = rgb·strength / π.
        L += sh_lights.cone(direction, half, order, rgb / math.pi, normalize="exit")
    return L


# ---------------------------------------------------------------- the scene lighting
def lighting_signature(scene, depsgraph=None):
    """Cheap tuple that changes whenever the derived lighting would change."""
    s = scene.prt_light
    world = _evaluated(scene.world, depsgraph)
    winfo = describe_world(world) if s.use_world else WorldInfo(kind="off")
    suns = tuple((tuple(np.round(d, _ROUND)), round(h, _ROUND), tuple(np.round(c, _ROUND)))
                 for d, h, c in sun_entries(scene, depsgraph)) if s.use_suns else ()
    return (s.use_world, s.use_suns, winfo.signature(), suns)


def _evaluated(idb, depsgraph):
    if idb is None or depsgraph is None:
        return idb
    try:
        return idb.evaluated_get(depsgraph)
    except (RuntimeError, ReferenceError, TypeError):
        return idb


def compute(scene, depsgraph=None, order: int = MAX_ORDER, force_project: bool = False):
    """World-frame SH radiance ``(n², 3)`` of ``scene``'s world and suns.

    Returns ``(coeffs, source_text, notes)``; ``notes`` is ``[(level, message)]``.
    Only re-projects the environment image when it is not cached or ``force_project``.
    """
    s = scene.prt_light
    notes, parts = [], []
    L = np.zeros((order * order, 3))
    if s.use_world:
        winfo = describe_world(_evaluated(scene.world, depsgraph))
        notes += winfo.notes
        if winfo.kind == "image":
            # Read pixels from the original image (evaluated copies share them).
            image = winfo.image.original if hasattr(winfo.image, "original") else winfo.image
            E = image_coefficients(image, s, force=force_project, notes=notes)[: order * order]
            Minv = winfo.mapping.T                       # orthonormal: M⁻¹ = Mᵀ
            L += winfo.strength * (frames.sh_rotation_matrix(Minv, order) @ E)
            rot = "" if np.allclose(winfo.mapping, np.eye(3), atol=1e-9) else ", rotated"
            parts.append(f"{image.name} ×{winfo.strength:g}{rot}")
        elif winfo.kind == "color":
            rgb = np.array(winfo.color, dtype=np.float64) * winfo.strength
            L += sh_lights.constant(order, rgb)
            parts.append("constant colour ({:.3g}, {:.3g}, {:.3g})".format(*rgb))
            if scene.world is not None and not any(lvl == "WARNING" for lvl, _ in winfo.notes):
                notes.append(("INFO", f"World '{scene.world.name}' has no Environment Texture: "
                                      "using its constant background colour"))
    if s.use_suns:
        entries = sun_entries(scene, depsgraph, notes)
        if entries:
            L += sun_coefficients(entries, order)
            parts.append(f"{len(entries)} sun{'s' if len(entries) > 1 else ''}")
    return L, (" + ".join(parts) or "nothing (black)"), notes


def store(scene, coeffs, source: str, notes):
    """Write world-frame coefficients (any order ≤ 8) into ``scene.prt_light``."""
    c = np.asarray(coeffs, dtype=np.float64).reshape(-1, 3)
    s = scene.prt_light
    text = json.dumps({"order": int(round(math.sqrt(c.shape[0]))), "frame": "world", "channels": "rgb",
                       "coefficients": np.round(c, 9).ravel().tolist()})
    if s.coefficients != text:
        s.coefficients = text
    if s.source != source:
        s.source = source
    note_text = "\n".join(m for lvl, m in notes if lvl != "INFO")  # one warning a line
    if s.notes != note_text:
        s.notes = note_text


_parsed: dict = {}


def stored(scene, order: int | None = None):
    """World-frame coefficients stored on ``scene`` as ``(n², 3)`` (truncated/zero-padded to
    ``order``), or None when nothing was projected yet."""
    text = scene.prt_light.coefficients
    if not text:
        return None
    c = _parsed.get(text)
    if c is None:
        try:
            c = np.array(json.loads(text)["coefficients"], dtype=np.float64).reshape(-1, 3)
        except (ValueError, KeyError, TypeError):
            return None
        _parsed.clear()
        _parsed[text] = c
    if order is None:
        return c.copy()
    n2 = order * order
    out = np.zeros((n2, 3))
    k = min(n2, c.shape[0])
    out[:k] = c[:k]
    return out


def update_scene(scene, depsgraph=None, force_project: bool = False, log: Log | None = None):
    """Compute and store the scene lighting. Returns ``(coeffs (64,3), source, log)``: the
    warnings and notes go into ``log`` (a :class:`core.log.Log`, new when None) and, as text,
    into ``scene.prt_light.notes``."""
    L, source, notes = compute(scene, depsgraph, MAX_ORDER, force_project=force_project)
    store(scene, L, source, notes)
    log = Log() if log is None else log
    for level, msg in notes:
        {"INFO": log.info, "WARNING": log.warning, "ERROR": log.error}[level](msg)
    return L, source, log


classes = (PRT_PG_lighting,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.prt_light = bpy.props.PointerProperty(type=PRT_PG_lighting)


def unregister():
    del bpy.types.Scene.prt_light
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
