"""Engine conversions: the one place that turns PRT Baker's SH data into what an engine lights with.

The project's data (``docs/conventions.md``) is real orthonormal SH **with** the
Condon–Shortley (CS) phase, in Blender's right-handed Z-up frame, metres. Each engine reads SH
in its own frame and its own basis spelling; converting is, per engine,

1. a change of frame ``A`` (3×3, Blender world → engine world; a proper rotation for Y-up
   right-handed engines, a reflection for left-handed ones), applied to SH as the rotation
   ``D(A)`` of :func:`core.frames.sh_rotation_matrix` (band ``l`` times ``(-1)^l`` for the
   parity of a reflection). For a Z-up → Y-up turn ``D`` is a signed permutation in band 1 and
   mixes band 2 (entries ±0.5, ±0.866): negating odd-|m| coefficients alone is *not* a frame change;
2. the engine's basis signs: three.js and Godot evaluate the basis without the CS sign
   (``+0.488603·y`` for index 1), so their coefficients are ``diag((-1)^|m|)`` times ours;
   Unity's SRP and Unreal's ``SHCommon.ush`` use the CS-signed basis like ours;
3. the engine's storage scaling: three.js ``SphericalHarmonics3`` and Unreal hold radiance
   coefficients; Godot's ``LightmapGI`` capture data hold radiance / π (its lightmapper
   accumulates ``4/N Σ L·Y``); Unity's ``SphericalHarmonicsL2`` holds coefficients premultiplied
   by the basis constants (with their CS signs) and the clamped-cosine lobe divided by π
   (SRP ``SphericalHarmonicMath.UndoCosineRescaling`` / ``PremultiplyCoefficients``).

Transfer vectors, volume transfer matrices and LDPRT axes follow the same frame change: the
conversion ``D`` of a frame/sign change is orthogonal, so transfer converted with ``D`` dotted
with lighting converted with ``D`` gives the same exit radiance (``(D L)·(D T) = L·T``).

Every product here is a **fixed-order** sum over the (few) non-zero entries of the block-
diagonal ``D``, entries snapped to exact 0/±1 where they are (the Ivanic–Ruedenberg
recurrence leaves ~1e-17 noise): no BLAS kernel takes part, so a conversion is bit-identical on
every CPU and for any chunking of the data (the project's "same bake everywhere" rule).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import frames, sh

# Blender world (x right, y forward, z up; right-handed) → glTF (+Y up, +Z forward = Blender -y).
_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
# Unity as UnityGLTF imports glTF: X mirrored (SchemaExtensions.CoordinateSpaceConversionScale
# = (-1, 1, 1)); glTFast mirrors X as well (Jobs.cs GetFloat3Float: x = -x); UniGLTF (UniVRM)
# mirrors Z instead.
_UNITY_X = np.diag([-1.0, 1.0, 1.0]) @ _GLTF
_UNITY_IMPORTERS = {"unitygltf": _UNITY_X, "gltfast": _UNITY_X, "unigltf": np.diag([1.0, 1.0, -1.0]) @ _GLTF}
# Unreal: left-handed, Z up, X forward, Y right, centimetres; Blender scenes arrive with Y
# mirrored (the FBX / Datasmith / "Send to Unreal" convention).
_UNREAL = np.diag([1.0, -1.0, 1.0])

SNAP = 1e-12  # |entry| below this is rounding noise of the recurrence (true entries are ≥ 1e-3)


@dataclasses.dataclass(frozen=True)
class Engine:
    """What one engine needs: frame, units, basis signs and storage scaling (see module doc)."""

    name: str
    frame: np.ndarray          # (3, 3) Blender world direction → engine world direction
    unit_scale: float          # engine length units per metre
    cs_phase: bool             # the engine's SH basis has the Condon–Shortley sign
    handedness: str
    up: str
    storage: str               # what the engine's SH arrays hold
    frame_text: str

    def describe(self) -> dict:
        """JSON-ready description written into every sidecar / extension."""
        return {"engine": self.name, "frame_from_blender": self.frame.tolist(), "unit_scale": self.unit_scale,
                "handedness": self.handedness, "up": self.up, "condon_shortley_phase": self.cs_phase,
                "storage": self.storage, "frame": self.frame_text,
                "basis": "real orthonormal SH, index l*l+l+m, evaluated at engine-frame unit directions",
                "reference": "docs/engines.md"}


def _engines() -> dict:
    return {
        "blender": Engine("blender", np.eye(3), 1.0, True, "right", "+Z", "radiance SH",
                          "Blender world: right-handed, Z up, metres (the project's own convention)"),
        "gltf": Engine("gltf", _GLTF, 1.0, True, "right", "+Y", "radiance SH",
                       "glTF: right-handed, +Y up, +Z forward; (X, Y, Z) = Blender (x, z, -y), metres"),
        "threejs": Engine("threejs", _GLTF, 1.0, False, "right", "+Y",
                          "radiance SH as SphericalHarmonics3 (basis without the CS sign)",
                          "three.js = glTF frame: (X, Y, Z) = Blender (x, z, -y), metres"),
        "unity": Engine("unity", _UNITY_IMPORTERS["unitygltf"], 1.0, True, "left", "+Y",
                        "SphericalHarmonicsL2: CS-signed basis constants and cosine/π premultiplied",
                        "Unity as UnityGLTF imports glTF: left-handed, +Y up; (X, Y, Z) = Blender (-x, z, -y), metres"),
        "godot": Engine("godot", _GLTF, 1.0, False, "right", "+Y",
                        "LightmapGI capture SH: radiance / pi, basis without the CS sign",
                        "Godot 4 = glTF frame: right-handed, +Y up; (X, Y, Z) = Blender (x, z, -y), metres"),
        "unreal": Engine("unreal", _UNREAL, 100.0, True, "left", "+Z", "radiance SH (SHCommon.ush basis)",
                         "Unreal: left-handed, Z up, X forward; (X, Y, Z) = Blender (x, -y, z) * 100 (cm)"),
    }


ENGINES = _engines()
EXPORT_ENGINES = ("gltf", "threejs", "unity", "godot", "unreal")


def get(name: str, unity_importer: str = "unitygltf") -> Engine:
    """The :class:`Engine` called ``name`` (``ValueError`` naming the choices otherwise)."""
    key = str(name).lower().replace(".", "")
    key = {"three": "threejs", "ue": "unreal", "ue5": "unreal"}.get(key, key)
    if key not in ENGINES:
        raise ValueError(f"unknown engine {name!r}: choose one of {', '.join(EXPORT_ENGINES)}")
    eng = ENGINES[key]
    if key == "unity":
        if unity_importer not in _UNITY_IMPORTERS:
            raise ValueError(f"unknown Unity glTF importer {unity_importer!r}: choose "
                             f"{' or '.join(sorted(_UNITY_IMPORTERS))}")
        if unity_importer == "unigltf":
            eng = dataclasses.replace(eng, frame=_UNITY_IMPORTERS[unity_importer],
                                      frame_text="Unity as UniGLTF imports glTF: left-handed, +Y up; "
                                                 "(X, Y, Z) = Blender (x, z, y), metres")
    return eng


# ---------------------------------------------------------------- the SH matrix of an engine
def cs_signs(order: int) -> np.ndarray:
    """``(n²,)`` ``(-1)^|m|``: our CS-signed basis → a basis without the CS sign."""
    m = np.concatenate([np.arange(-l, l + 1) for l in range(sh.check_order(order))])
    return np.where(np.abs(m) % 2 == 1, -1.0, 1.0)


def sh_matrix(engine, order: int) -> np.ndarray:
    """``(n², n²)`` ``D`` with ``c_engine = D @ c_blender`` (frame change + basis signs).

    ``c_engine`` are the coefficients, in the engine's basis spelling, of the same function
    of direction written in the engine's frame: ``Σ c_engine,i Y^eng_i(A ω) = Σ c_i Y_i(ω)``.
    """
    eng = get(engine) if isinstance(engine, str) else engine
    D = frames.sh_rotation_matrix(eng.frame, sh.check_order(order))
    if not eng.cs_phase:
        D = cs_signs(order)[:, None] * D
    D = np.where(np.abs(D) < SNAP, 0.0, D)
    for exact in (1.0, 0.5, math.sqrt(3.0) / 2.0):  # the 90° turns' entries in the low bands
        D = np.where(np.abs(np.abs(D) - exact) < SNAP, np.sign(D) * exact, D)
    return D


def apply(D: np.ndarray, data, axis: int = 0) -> np.ndarray:
    """``D`` applied along ``axis`` of ``data`` as a fixed-order sum (float64 out).

    ``out[.., i, ..] = Σ_j D[i, j] · data[.., j, ..]`` over the non-zero ``D[i, j]`` in
    increasing ``j``: element-wise numpy only, so bit-identical on every CPU and chunking.
    """
    x = np.moveaxis(np.asarray(data, dtype=np.float64), axis, 0)
    n = D.shape[1]
    if x.shape[0] != n:
        raise ValueError(f"axis {axis} has {x.shape[0]} coefficients, the conversion expects {n}")
    out = np.zeros((D.shape[0],) + x.shape[1:])
    for i in range(D.shape[0]):
        acc = out[i]
        for j in np.flatnonzero(D[i]):
            acc += D[i, j] * x[j]
    return np.moveaxis(out, 0, axis)


def _order(n2: int) -> int:
    return sh.order_from_num_coeffs(n2)


def convert_sh(coeffs, engine) -> np.ndarray:
    """Lighting / probe SH ``(n², ...)`` in our convention → the engine's frame and basis signs
    (radiance; the engine-specific storage scaling is applied by the ``*_probe`` helpers)."""
    c = np.asarray(coeffs)
    return apply(sh_matrix(engine, _order(c.shape[0])), c, 0)


def convert_transfer(transfer, engine) -> np.ndarray:
    """Vertex/texel transfer ``(..., n², 3)`` → the engine's frame and basis (float32), so that
    ``Σ_i L_engine[i, c] · T_engine[..., i, c]`` is the exit radiance."""
    t = np.asarray(transfer)
    return apply(sh_matrix(engine, _order(t.shape[-2])), t, t.ndim - 2).astype(np.float32)


def convert_volume_matrix(matrix, engine) -> np.ndarray:
    """Probe transfer matrices ``(..., n_out², n_in², 3)`` → ``D_out · M · D_inᵀ`` (float32):
    engine-frame input lighting gives engine-frame output radiance SH."""
    m = np.asarray(matrix)
    no, ni = m.shape[-3], m.shape[-2]
    out = apply(sh_matrix(engine, _order(no)), m, m.ndim - 3)
    return apply(sh_matrix(engine, _order(ni)), out, m.ndim - 2).astype(np.float32)


def convert_positions(points, engine) -> np.ndarray:
    """Points ``(..., 3)`` in Blender metres → engine coordinates and units (float64)."""
    eng = get(engine) if isinstance(engine, str) else engine
    return _apply3(eng.frame, points) * eng.unit_scale


def convert_directions(vectors, engine) -> np.ndarray:
    """Directions / axes ``(..., 3)`` (normals, LDPRT object-space axes) → engine frame."""
    eng = get(engine) if isinstance(engine, str) else engine
    return _apply3(eng.frame, vectors)


def _apply3(A, v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    # each frame is a signed permutation: one fixed-order sum per component
    return np.stack([A[i, 0] * v[..., 0] + A[i, 1] * v[..., 1] + A[i, 2] * v[..., 2] for i in range(3)], axis=-1)


# ---------------------------------------------------------------- per-engine storage
def _order3(coeffs) -> np.ndarray:
    """``(9, 3)``: bands 0..2 of ``(n², 3)`` (zero padded below order 3)."""
    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3:
        raise ValueError(f"expected RGB SH (n², 3), got shape {c.shape}")
    out = np.zeros((9, 3))
    k = min(9, c.shape[0])
    out[:k] = c[:k]
    return out


def threejs_sh3(coeffs) -> np.ndarray:
    """Our radiance SH ``(n², 3)`` (Blender frame) → ``SphericalHarmonics3.toArray()`` (27,):
    coefficient-major ``[c0.r, c0.g, c0.b, c1.r, …]`` in three.js's frame and basis.
    (``LightProbe.sh.fromArray`` of this lights a ``MeshStandardMaterial`` as the scene does.)"""
    return convert_sh(_order3(coeffs), "threejs").reshape(27)


UNITY_KS = np.array([0.28209479177387814347, -0.48860251190291992159, 0.48860251190291992159,
                     -0.48860251190291992159, 1.09254843059207907054, -1.09254843059207907054,
                     0.31539156525252000603, -1.09254843059207907054, 0.54627421529603953527])
COSINE_OVER_PI = np.array([1.0, 2.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0, 0.25, 0.25, 0.25, 0.25, 0.25])


def unity_sh_l2(coeffs, importer: str = "unitygltf") -> np.ndarray:
    """Our radiance SH ``(n², 3)`` → ``SphericalHarmonicsL2`` values ``(3, 9)`` = ``sh[rgb, i]``.

    ``sh[c, i] = Â_l/π · ks_i · L_unity[i, c]`` with ``ks`` the CS-signed basis constants
    (SRP ``SphericalHarmonicMath.ks``) and ``Â_l/π = 1, 2/3, 1/4``: the layout
    ``RenderSettings.ambientProbe`` / ``LightProbes.bakedProbes`` hold, i.e. what
    ``UndoCosineRescaling`` turns back into canonical radiance and what ``PackCoefficients`` +
    ``SampleSH9`` evaluate as irradiance / π (multiplied by albedo in Unity's shaders).
    """
    L = convert_sh(_order3(coeffs), get("unity", importer))
    return (L * (COSINE_OVER_PI * UNITY_KS)[:, None]).T.copy()


def unity_canonical(sh_l2) -> np.ndarray:
    """Inverse of :func:`unity_sh_l2`'s scaling: ``(3, 9)`` → canonical radiance ``(9, 3)``
    in Unity's frame (SRP ``UndoCosineRescaling``)."""
    return (np.asarray(sh_l2, dtype=np.float64) / (COSINE_OVER_PI * UNITY_KS)[None, :]).T.copy()


def unity_pack(sh_l2) -> np.ndarray:
    """``(7, 4)`` shader constants ``unity_SHAr … unity_SHC`` from ``SphericalHarmonicsL2``
    values (3, 9), as SRP ``SphericalHarmonicMath.PackCoefficients`` lays them out."""
    s = np.asarray(sh_l2, dtype=np.float64)
    out = np.zeros((7, 4))
    for c in range(3):
        out[c] = (s[c, 3], s[c, 1], s[c, 2], s[c, 0] - s[c, 6])
        out[3 + c] = (s[c, 4], s[c, 5], 3.0 * s[c, 6], s[c, 7])
    out[6] = (s[0, 8], s[1, 8], s[2, 8], 1.0)
    return out


def godot_capture_sh(coeffs) -> np.ndarray:
    """Our radiance SH ``(n², 3)`` → one ``LightmapGI`` probe's 9 capture colours ``(9, 3)``:
    radiance / π in Godot's frame, basis without CS sign (what ``lm_compute.glsl`` stores and the
    scene shader's ``c1..c5`` irradiance formula reads)."""
    return convert_sh(_order3(coeffs), "godot") / math.pi


def unreal_sh(coeffs) -> np.ndarray:
    """Our radiance SH ``(n², 3)`` → Unreal's frame (``SHCommon.ush`` basis, radiance)."""
    return convert_sh(coeffs, "unreal")


# ---------------------------------------------------------------- capacity of engine layouts
VEC4_FLOATS = 4
GODOT_CUSTOM_FLOATS = 16          # _CUSTOM0..3, RGBA float each (Godot 4 glTF import)
UNITY_UV_FLOATS = 7 * 2           # glTF TEXCOORD_1..7 are VEC2 (TEXCOORD_0: the UV map); Unity imports UV0..7 only


def vertex_floats(order: int, layout: str) -> int:
    """Floats per vertex of a transfer layout: ``rgb`` (3·n²) or ``mono`` (n² + 3 albedo)."""
    n2 = sh.num_coeffs(order)
    if layout == "rgb":
        return 3 * n2
    if layout == "mono":
        return n2 + 3
    raise ValueError(f"unknown transfer layout {layout!r}: choose rgb or mono")


def check_vertex_capacity(engine: str, order: int, layout: str) -> None:
    """``ValueError`` naming the option that fits when ``engine``'s mesh attributes cannot hold
    the transfer (never a silent truncation)."""
    need = vertex_floats(order, layout)
    cap = {"godot": (GODOT_CUSTOM_FLOATS, "_CUSTOM0..3 (16 floats)"),
           "unity": (UNITY_UV_FLOATS, "TEXCOORD_1..7 (VEC2: 14 floats)")}.get(engine)
    if cap is None or need <= cap[0]:
        return
    fits = [f"--transfer-layout mono (Transfer Layout: Mono + Albedo) at order {o}" for o in range(order, 0, -1)
            if vertex_floats(o, "mono") <= cap[0]][:1]
    fits += [f"order {o} RGB" for o in range(order - 1, 0, -1) if vertex_floats(o, "rgb") <= cap[0]][:1]
    raise ValueError(f"{engine}: order-{order} {layout.upper()} transfer needs {need} floats per vertex, but "
                     f"{engine.capitalize()} meshes carry only {cap[1]}; use " + " or ".join(fits)
                     + " (or --engine gltf, whose attributes have no such limit)")


# ---------------------------------------------------------------- compact: mono transfer + albedo
def mono_transfer(transfer) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rank-one split ``T[v, i, c] ≈ t[v, i] · albedo[v, c]`` → ``(t (V, n²), albedo (V, 3),
    relative error (V,))``; exact for a grey-transport bake (no coloured interreflection).

    ``albedo`` is the dominant direction of the three channel columns (power iteration on the
    3×3 Gram matrix, fixed-order sums), scaled so its largest component is 1; ``t = T·a/(a·a)``.
    """
    T = np.asarray(transfer, dtype=np.float64)
    if T.ndim != 3 or T.shape[2] != 3:
        raise ValueError(f"transfer must be (V, n², 3), got {T.shape}")
    cols = [T[:, :, c] for c in range(3)]
    G = [[np.zeros(len(T)) for _ in range(3)] for _ in range(3)]
    for a in range(3):
        for b in range(3):
            acc = G[a][b]
            for i in range(T.shape[1]):
                acc += cols[a][:, i] * cols[b][:, i]
    a = [G[0][0] + G[0][1] + G[0][2] + 1e-300, G[1][0] + G[1][1] + G[1][2], G[2][0] + G[2][1] + G[2][2]]
    for _ in range(24):  # Gram matrices here are nearly rank one: converges in a few steps
        nxt = [G[r][0] * a[0] + G[r][1] * a[1] + G[r][2] * a[2] for r in range(3)]
        big = np.maximum(np.maximum(np.abs(nxt[0]), np.abs(nxt[1])), np.abs(nxt[2]))
        big = np.where(big > 0, big, 1.0)
        a = [x / big for x in nxt]
    alb = np.stack(a, axis=1)
    norm2 = alb[:, 0] * alb[:, 0] + alb[:, 1] * alb[:, 1] + alb[:, 2] * alb[:, 2]
    safe = np.where(norm2 > 0, norm2, 1.0)
    t = (cols[0] * alb[:, :1] + cols[1] * alb[:, 1:2] + cols[2] * alb[:, 2:3]) / safe[:, None]
    resid = T - t[:, :, None] * alb[:, None, :]
    num = np.sqrt(np.sum(resid * resid, axis=(1, 2)))
    den = np.sqrt(np.sum(T * T, axis=(1, 2)))
    err = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    return t.astype(np.float32), alb.astype(np.float32), err.astype(np.float32)
