"""PRT data inside a binary glTF (``.glb``), in an engine's frame, self-described by a vendor
extension (``PRTBAKER_radiance_transfer``, schema ``docs/schema/PRTBAKER_radiance_transfer.schema.json``).

Blender's glTF exporter writes the ``_PRT_*`` attributes as it finds them: Blender object
frame, Z up. :func:`rewrite` takes that file and, per mesh primitive,

- converts the transfer attributes ``_PRT_T{R,G,B}_{k}`` into the chosen engine's frame and SH
  basis (``core.engines.convert_transfer``: the glTF/three.js/Godot Y-up turn, Unity's mirror, …);
  LDPRT attributes hold tangent-space axes, which no frame change touches, and stay as they are;
- adds ``_PRT_VERTEX`` (SCALAR FLOAT, exact integers below 2²⁴; glTF forbids UNSIGNED_INT
  vertex attributes): the bake vertex (row of the export's npz) each glTF
  vertex came from (Blender's exporter splits vertices at UV seams and hard edges);
- for Unity and Godot, whose importers drop custom attributes, the transfer also packed where
  they read it (``_CUSTOM0..3`` for Godot, the first free ``TEXCOORD_n`` for Unity): RGB when it
  fits (order ≤ 2), else the compact mono transfer + albedo (``layout="mono"``);
- and writes the extension: at the root (convention, engine frame, layouts, formulas) and on
  each primitive (its attribute names, order, LDPRT lobes, ``_PRT_LDPRT_ERROR``, vertex map).

bpy-free and in-memory: the caller writes the result atomically.
"""
from __future__ import annotations

import json
import math
import struct

import numpy as np

from . import engines, sh

EXTENSION = "PRTBAKER_radiance_transfer"
EXTENSION_VERSION = 1
SCHEMA = "docs/schema/PRTBAKER_radiance_transfer.schema.json"
VERTEX_ATTR = "_PRT_VERTEX"
ERROR_ATTR = "_PRT_LDPRT_ERROR"
MAX_MAPPED = 1 << 24        # float32 holds every integer up to 2^24 exactly
_JSON, _BIN = 0x4E4F534A, 0x004E4942
_COMP = {5126: ("<f4", 4), 5125: ("<u4", 4), 5123: ("<u2", 2), 5121: ("u1", 1)}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


class Glb:
    """A parsed ``.glb``: ``doc`` (the JSON) and ``bin`` (the one buffer, a bytearray)."""

    def __init__(self, data: bytes):
        magic, version, length = struct.unpack_from("<4sII", data, 0)
        if magic != b"glTF" or version != 2:
            raise ValueError("not a binary glTF 2.0 file")
        off, self.doc, self.bin = 12, None, bytearray()
        while off < length:
            clen, ctype = struct.unpack_from("<II", data, off)
            chunk = data[off + 8: off + 8 + clen]
            if ctype == _JSON:
                self.doc = json.loads(chunk.decode("utf-8"))
            elif ctype == _BIN:
                self.bin = bytearray(chunk)
            off += 8 + clen
        if self.doc is None:
            raise ValueError("binary glTF without a JSON chunk")

    def to_bytes(self) -> bytes:
        if self.doc.get("buffers"):
            self.doc["buffers"][0]["byteLength"] = len(self.bin)
        js = json.dumps(self.doc, separators=(",", ":")).encode("utf-8")
        js += b" " * (-len(js) % 4)
        bn = bytes(self.bin) + b"\0" * (-len(self.bin) % 4)
        total = 12 + 8 + len(js) + (8 + len(bn) if bn else 0)
        out = struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(js), _JSON) + js
        if bn:
            out += struct.pack("<II", len(bn), _BIN) + bn
        return out

    # -- accessors
    def _view(self, acc):
        bv = self.doc["bufferViews"][acc["bufferView"]]
        dtype, size = _COMP[acc["componentType"]]
        width = _WIDTH[acc["type"]]
        stride = bv.get("byteStride") or size * width
        start = bv.get("byteOffset", 0) + acc.get("byteOffset", 0)
        return dtype, size, width, stride, start

    def read(self, index: int) -> np.ndarray:
        acc = self.doc["accessors"][index]
        dtype, size, width, stride, start = self._view(acc)
        n = acc["count"]
        raw = np.frombuffer(self.bin, dtype=np.uint8, count=(n - 1) * stride + size * width, offset=start)
        rows = np.lib.stride_tricks.as_strided(raw, shape=(n, size * width), strides=(stride, 1))
        return np.ascontiguousarray(rows).view(dtype).reshape(n, width)

    def write(self, index: int, values) -> None:
        """Overwrite an accessor's data in place (same count and type), min/max kept true."""
        acc = self.doc["accessors"][index]
        dtype, size, width, stride, start = self._view(acc)
        v = np.ascontiguousarray(np.asarray(values).reshape(acc["count"], width).astype(dtype))
        b = v.view(np.uint8).reshape(acc["count"], size * width)
        for r in range(acc["count"]) if stride != size * width else ():
            self.bin[start + r * stride: start + r * stride + size * width] = b[r].tobytes()
        if stride == size * width:
            self.bin[start: start + b.size] = b.tobytes()
        if "min" in acc:
            acc["min"], acc["max"] = v.min(axis=0).tolist(), v.max(axis=0).tolist()

    def add(self, values, gltf_type: str, component: int = 5126) -> int:
        """Append an accessor (a vertex attribute) and return its index."""
        dtype = _COMP[component][0]
        v = np.ascontiguousarray(np.asarray(values).astype(dtype)).reshape(len(values), _WIDTH[gltf_type])
        self.bin += b"\0" * (-len(self.bin) % 4)
        if not self.doc.get("buffers"):
            self.doc["buffers"] = [{"byteLength": 0}]
        view = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": int(v.nbytes), "target": 34962}
        self.bin += v.tobytes()
        self.doc.setdefault("bufferViews", []).append(view)
        acc = {"bufferView": len(self.doc["bufferViews"]) - 1, "componentType": component, "count": int(len(v)),
               "type": gltf_type}
        if component == 5126:
            acc["min"], acc["max"] = v.min(axis=0).tolist(), v.max(axis=0).tolist()
        self.doc.setdefault("accessors", []).append(acc)
        return len(self.doc["accessors"]) - 1


def transfer_names(order: int) -> list[list[str]]:
    """``[[_PRT_TR_0, …], [_PRT_TG_0, …], [_PRT_TB_0, …]]`` for an order (4 coefficients each)."""
    k = math.ceil(sh.num_coeffs(order) / 4)
    return [[f"_PRT_T{c}_{i}" for i in range(k)] for c in "RGB"]


def read_transfer(glb: Glb, attrs: dict, order: int) -> np.ndarray:
    n2 = sh.num_coeffs(order)
    cols = [np.concatenate([glb.read(attrs[a]) for a in names], axis=1)[:, :n2] for names in transfer_names(order)]
    return np.stack(cols, axis=2).astype(np.float64)        # (Vg, n², 3)


def write_transfer(glb: Glb, attrs: dict, order: int, T) -> None:
    n2 = sh.num_coeffs(order)
    for c, names in enumerate(transfer_names(order)):
        pad = np.zeros((len(T), 4 * len(names)), np.float32)
        pad[:, :n2] = T[:, :, c]
        for k, a in enumerate(names):
            glb.write(attrs[a], pad[:, 4 * k: 4 * k + 4])


def vertex_map(positions_gltf, transfer_gltf, bake_positions, bake_transfer) -> np.ndarray:
    """Bake vertex of every glTF vertex: the one at the same position (exact: both come from the
    same evaluated mesh, the exporter's (x, z, -y) is exact), ties between coincident bake
    vertices broken by the identical transfer the exporter copied. ``ValueError`` if one is missing."""
    back = np.ascontiguousarray(np.stack([positions_gltf[:, 0], -positions_gltf[:, 2], positions_gltf[:, 1]], 1),
                                dtype=np.float32)
    bp = np.ascontiguousarray(bake_positions, dtype=np.float32)
    table: dict[bytes, list[int]] = {}
    for i, key in enumerate(map(bytes, bp)):
        table.setdefault(key, []).append(i)
    out = np.empty(len(back), dtype=np.uint32)
    bt = np.asarray(bake_transfer, dtype=np.float32)
    tg = np.asarray(transfer_gltf, dtype=np.float32)
    for g, key in enumerate(map(bytes, back)):
        cand = table.get(key)
        if not cand:
            raise ValueError(f"glTF vertex {g} at {back[g].tolist()} matches no baked vertex (was the mesh "
                             "changed after the bake?)")
        if len(cand) > 1:
            diff = [float(np.abs(bt[c] - tg[g]).max()) for c in cand]
            cand = [cand[int(np.argmin(diff))]]
        out[g] = cand[0]
    return out


def pack_floats(values, width: int) -> list[np.ndarray]:
    """Split ``(V, F)`` floats into ``ceil(F / width)`` zero-padded ``(V, width)`` blocks."""
    v = np.asarray(values, dtype=np.float32)
    k = math.ceil(v.shape[1] / width)
    pad = np.zeros((len(v), k * width), np.float32)
    pad[:, : v.shape[1]] = v
    return [pad[:, width * i: width * (i + 1)] for i in range(k)]


def camera_section(matrix_world, camera_type: str, aspect: float, yfov: float = None, ortho_height: float = None,
                   clip=(0.01, 1000.0), engine="gltf") -> dict:
    """The scene camera in the engine frame (three.js/glTF cameras look down local -Z with +Y
    up, as Blender's do): a column-major 4×4 world matrix, the vertical field of view (radians)
    or the orthographic height, the aspect ratio."""
    eng = engines.get(engine) if isinstance(engine, str) else engine
    M = np.asarray(matrix_world, dtype=np.float64)
    R = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0)
    out = np.eye(4)
    out[:3, :3] = eng.frame @ R
    out[:3, 3] = engines.convert_positions(M[:3, 3], eng)
    cam = {"type": camera_type, "matrix": out.T.reshape(-1).tolist(), "aspect": float(aspect),
           "near": float(clip[0]), "far": float(clip[1])}
    if camera_type == "orthographic":
        cam["height"] = float(ortho_height)
    else:
        cam["yfov"] = float(yfov)
    return cam


def root_extension(engine, layout: str, lighting=None, products=(), camera=None) -> dict:
    eng = engines.get(engine) if isinstance(engine, str) else engine
    ext = {
        "version": EXTENSION_VERSION, "schema": SCHEMA, "generator": "PRT Baker",
        "convention": {**sh.convention(), "frame": eng.frame_text, "condon_shortley_phase": eng.cs_phase,
                       "band1": ("Y1-1 = +0.488603*y, Y10 = +0.488603*z, Y11 = +0.488603*x (no CS sign)"
                                 if not eng.cs_phase else "Y1-1 = -0.488603*y, Y10 = +0.488603*z, Y11 = -0.488603*x"),
                       "normalisation": "orthonormal: integral of Y_i Y_j over the sphere = delta_ij"},
        "engine": eng.describe(),
        "products": sorted(products),
        "transfer": {
            "frame": "each node's local frame, in the engine convention above (glTF mesh space)",
            "layout": layout,
            "shading": "exit_radiance[c] = sum_i light_local[i, c] * T[i, c], light_local = the world "
                       "lighting (radiance SH, engine frame and basis) rotated into the node's frame",
            "attributes": "VEC4 FLOAT _PRT_T{R,G,B}_{k}: coefficients 4k..4k+3 of channel R/G/B, zero padded",
        },
        "ldprt": {
            "formula": "exit_radiance[c] = sum_k sum_l zh[k, l, c] * T_l,c(axis_k), T_l,c(s) = sqrt(4 pi/(2l+1)) "
                       "* sum_m light[l*l+l+m, c] * Y_lm(s)",
            "attributes": "VEC4 FLOAT _PRT_LDPRT_{k}_{j}: xyz = RGB zh of lobe k band j, w = component j (< 3) of "
                          "lobe k's tangent-space axis; axis = normalize(x T + y B + z N), B = TANGENT.w * "
                          "cross(NORMAL, TANGENT.xyz); SCALAR FLOAT _PRT_LDPRT_ERROR: relative L2 fit error",
        },
        "vertex_map": f"SCALAR FLOAT {VERTEX_ATTR}: the bake vertex (row of the export's npz) of each "
                      "glTF vertex, an exact integer (< 2^24)",
    }
    if camera is not None:
        ext["camera"] = camera
    if lighting is not None:
        ext["lighting"] = {"frame": "engine world", "coefficients": np.round(np.asarray(lighting, float), 9).tolist(),
                           "note": "the scene's world lighting at export, radiance SH converted with the engine's "
                                   "frame and basis"}
    return ext


def rewrite(data: bytes, engine, objects: dict, *, layout: str = "rgb", lighting=None, products=(),
            camera=None) -> bytes:
    """Convert a Blender-exported ``.glb`` (see the module doc). ``objects``: node name →
    ``{"order", "positions" (V, 3) object space, "transfer" (V, n², 3) object space,
    "ldprt": {"order", "lobes"} or None}``. Returns the new file's bytes."""
    eng = engines.get(engine) if isinstance(engine, str) else engine
    glb = Glb(data)
    doc = glb.doc
    done = []
    for node in doc.get("nodes", []):
        info = objects.get(node.get("name"))
        if info is None or "mesh" not in node:
            continue
        order = int(info["order"])
        for prim in doc["meshes"][node["mesh"]]["primitives"]:
            attrs = prim["attributes"]
            if transfer_names(order)[0][0] not in attrs:
                continue
            T = read_transfer(glb, attrs, order)
            vmap = vertex_map(glb.read(attrs["POSITION"]), T, info["positions"], info["transfer"])
            T_eng = engines.convert_transfer(T, eng)
            write_transfer(glb, attrs, order, T_eng)
            if len(info["positions"]) > MAX_MAPPED:
                raise ValueError(f"{node['name']}: {len(info['positions'])} vertices is more than the index map "
                                 f"can hold exactly ({MAX_MAPPED}, float32 integers)")
            attrs[VERTEX_ATTR] = glb.add(vmap.astype(np.float32), "SCALAR")
            pext = {"order": order, "vertex_map": VERTEX_ATTR, "layout": layout,
                    "transfer": sum(transfer_names(order), [])}
            if layout == "mono":
                mono, albedo, err = engines.mono_transfer(T_eng)
                names = _pack(glb, attrs, eng.name, np.concatenate([mono, albedo], axis=1))
                pext["mono"] = {"attributes": names, "floats": mono.shape[1] + 3,
                                "packing": "n^2 mono coefficients then albedo r, g, b, zero padded",
                                "max_relative_error": float(err.max()) if len(err) else 0.0}
            elif eng.name in PACKED_ENGINES:   # RGB that fits the engine's few attributes (order <= 2)
                flat = np.concatenate([T_eng[:, :, c] for c in range(3)], axis=1)
                pext["packed"] = {"attributes": _pack(glb, attrs, eng.name, flat), "floats": int(flat.shape[1]),
                                  "packing": "n^2 coefficients of R, then G, then B, zero padded"}
            ld = info.get("ldprt")
            if ld:
                from . import ldprt_attrs

                pext["ldprt"] = {"order": ld["order"], "lobes": ld["lobes"],
                                 "attributes": [n.upper() for n in ldprt_attrs.names(ld["order"], ld["lobes"])]}
                if ERROR_ATTR in attrs:
                    pext["ldprt"]["error"] = ERROR_ATTR
            prim.setdefault("extensions", {})[EXTENSION] = pext
            done.append(node["name"])
    if not done:
        raise ValueError("the glTF holds no PRT transfer attributes of the baked objects")
    doc.setdefault("extensions", {})[EXTENSION] = root_extension(eng, layout, lighting, products, camera)
    used = doc.setdefault("extensionsUsed", [])
    if EXTENSION not in used:
        used.append(EXTENSION)
    return glb.to_bytes()


PACKED_ENGINES = ("unity", "godot")   # importers that drop custom attributes: pack into UVs / _CUSTOMn


def _pack(glb: Glb, attrs: dict, engine: str, flat) -> list[str]:
    if engine == "unity":  # glTF TEXCOORD_n are VEC2: the first free sets (the UV maps stay first)
        first = 1 + max([int(a.split("_")[1]) for a in attrs if a.startswith("TEXCOORD_")], default=-1)
        names = []
        for i, block in enumerate(pack_floats(flat, 2)):
            name = f"TEXCOORD_{first + i}"
            attrs[name] = glb.add(block, "VEC2")
            names.append(name)
        return names
    names = []
    for i, block in enumerate(pack_floats(flat, 4)):   # Godot: _CUSTOM0.._CUSTOM3 (RGBA float)
        name = f"_CUSTOM{i}"
        attrs[name] = glb.add(block, "VEC4")
        names.append(name)
    return names
