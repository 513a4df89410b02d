"""The "PRT Probe Lit" shader node groups (product ``volume_sh``, :data:`addon.products.GROUPS`).

An object lit by a probe volume shades its diffuse exit radiance

    L_o(P, N) = albedo/π · E(P, N),   E(P, N) = Σ_lm A_l R_lm(P) Y_lm(N)   (l ≤ 2)

from the probes' incident-radiance SH ``R`` (``docs/volumes.md``, "In Blender"). Both groups
evaluate ``E`` as Ramamoorthi & Hanrahan's quadratic form in the world normal: nine monomials
``f(N) = (x², y², xy, xz, yz, x, y, z, 1)`` (``z² = 1 − x² − y²`` on the sphere) with weights
``W = Pᵀ (A_l/π · R)`` per colour channel (:func:`monomial_weights`; ``P`` is fitted once from
:func:`core.sh.eval_basis`, so the group follows the project's SH convention exactly). Bands
``l ≥ 3`` are left out: ``A_3 = 0`` and ``|A_4|/A_0 = 1/24`` (a bake of order > 3 is truncated).

*Per object* (:meth:`ProbeLitGroup.build`, group ``"PRT Probe Lit"``): the handler looks the
volume up at the object's origin ``o`` (value and spatial gradient) and writes the weights into
the group node's inputs (:meth:`ProbeLitGroup.write_inputs`); the shader extrapolates to the
shading point with the gradient (Annen et al. 2004)::

    E(P, N) = f(N)·W₀ + (P − o) · (f(N)·W_x, f(N)·W_y, f(N)·W_z)

Inputs per channel ``c`` and term ``A`` (``E0`` the value, ``EX/EY/EZ`` its gradient):
``"{A} {c} sq"`` (Vector: weights of x², y², —), ``"{A} {c} xy"`` (Vector: xy, xz, yz),
``"{A} {c} n"`` (Vector: x, y, z), ``"{A} {c} 1"`` (Float), plus ``Origin`` and ``Albedo``.

*Per pixel* (:func:`build_pixel`, one group per volume, ``"PRT Probe Lit Pixel · <volume>"``):
the group samples the volume's irradiance atlas (:func:`atlas_pixels`: the nine weight layers of
every probe, z-slices side by side) at the shading point — grid coordinate ``g = (P − lo)/h``
moved by EEVEE's normal bias ``0.3 · normalize(N/h)`` and clamped into the grid, two slices
``k₀ = min(⌊g_z⌋, NZ − 2)`` and ``k₀ + 1`` each filtered bilinearly by the texture unit
(texel centres at the probes, so the filter never reaches a neighbouring tile) and blended
linearly in z.
"""
from __future__ import annotations

import functools
import math

import bpy
import numpy as np

from ....core import sh, sh_ops

GROUP_NODE = "PRT Probe Lit"        # the group node in a probe-lit material
GROUP_NAME = "PRT Probe Lit"
PIXEL_PREFIX = "PRT Probe Lit Pixel · "
GROUP_VERSION = 1
TERMS = ("E0", "EX", "EY", "EZ")
CHANNELS = ("R", "G", "B")
MONOMIALS = ("xx", "yy", "xy", "xz", "yz", "x", "y", "z", "1")
NORMAL_BIAS = 0.3  # EEVEE's grid normal bias in cells (core.volume_ops.NORMAL_BIAS)


# ---------------------------------------------------------------- the math (numpy only)
def monomials(n) -> np.ndarray:
    """``(N, 9)`` the monomials ``x², y², xy, xz, yz, x, y, z, 1`` of unit vectors ``n (N, 3)``."""
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.stack([x * x, y * y, x * y, x * z, y * z, x, y, z, np.ones_like(x)], axis=1)


@functools.lru_cache(maxsize=1)
def basis_to_monomials() -> np.ndarray:
    """``P (9, 9)`` with ``Y_k(n) = Σ_t P[k, t] f_t(n)`` on the unit sphere, k < 9 (bands 0–2)."""
    d = np.random.default_rng(0).normal(size=(4096, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    F = monomials(d)
    Y = sh.eval_basis(d, 3)
    sol, *_ = np.linalg.lstsq(F, Y, rcond=None)  # F @ sol = Y: sol = Pᵀ (9 monomials × 9 SH)
    return sol.T


def irradiance_scale(order: int = 3) -> np.ndarray:
    """``A_l / π`` per coefficient of bands ``0 .. order−1``."""
    return np.array([sh_ops.cosine_lobe_a(int(l)) for l in sh.band_of(order)]) / math.pi


def monomial_weights(R) -> np.ndarray:
    """``(..., 9, 3)`` weights of the exit radiance per unit albedo, from radiance SH
    ``R (..., n², 3)`` (bands above 2 dropped, missing ones zero)."""
    R = np.asarray(R, dtype=np.float64)
    n2 = R.shape[-2]
    R9 = np.zeros(R.shape[:-2] + (9, 3))
    R9[..., : min(9, n2), :] = R[..., : min(9, n2), :]
    E = R9 * irradiance_scale(3)[:, None]
    return np.einsum("kt,...kc->...tc", basis_to_monomials(), E)


def shade(weights, normals) -> np.ndarray:
    """``(N, 3)`` ``f(N) · W`` for weights ``(N, 9, 3)`` or ``(9, 3)`` (reference of the shader)."""
    f = monomials(normals)
    W = np.asarray(weights, dtype=np.float64)
    if W.ndim == 2:
        return f @ W
    return np.einsum("nt,ntc->nc", f, W)


def exit_radiance(R, normals, albedo) -> np.ndarray:
    """What the groups render: ``max(albedo/π · E(N), 0)`` for radiance SH ``R (N, n², 3)`` or
    ``(n², 3)`` at the shading points, normals ``(N, 3)``, albedo ``(3,)`` or ``(N, 3)``."""
    e = shade(monomial_weights(R), normals)
    return np.maximum(e, 0.0) * np.asarray(albedo, dtype=np.float64)


def object_inputs(R0, G) -> dict:
    """Socket values of the per-object group: ``{socket name: value}`` from the radiance SH at
    the origin ``R0 (n², 3)`` and its gradient ``G (3, n², 3)``."""
    terms = {"E0": monomial_weights(R0)}
    Wg = monomial_weights(np.asarray(G))
    for a, name in enumerate(("EX", "EY", "EZ")):
        terms[name] = Wg[a]
    out = {}
    for A, W in terms.items():
        for ci, c in enumerate(CHANNELS):
            w = W[:, ci]
            out[f"{A} {c} sq"] = (float(w[0]), float(w[1]), 0.0)
            out[f"{A} {c} xy"] = (float(w[2]), float(w[3]), float(w[4]))
            out[f"{A} {c} n"] = (float(w[5]), float(w[6]), float(w[7]))
            out[f"{A} {c} 1"] = float(w[8])
    return out


def atlas_layout(resolution) -> dict:
    nx, ny, nz = (int(v) for v in resolution)
    return {"width": nx * nz, "height": ny * len(MONOMIALS), "tile_width": nx, "tile_height": ny,
            "columns": nz, "rows": len(MONOMIALS)}


def atlas_pixels(radiance) -> np.ndarray:
    """``(H, W, 4) float32`` irradiance atlas (row 0 = bottom) of the relit volume
    ``radiance (NX, NY, NZ, n², 3)``: tile ``(column k, row t)`` holds z-slice k of weight
    layer t (:data:`MONOMIALS`), RGB = channels, A = 1."""
    W = monomial_weights(radiance).astype(np.float32)  # (NX, NY, NZ, 9, 3)
    nx, ny, nz = W.shape[:3]
    T = len(MONOMIALS)
    img = np.ones((T, ny, nz, nx, 4), dtype=np.float32)
    img[..., :3] = W.transpose(3, 1, 2, 0, 4)  # (t, j, k, i, c)
    return img.reshape(T * ny, nz * nx, 4)


# ---------------------------------------------------------------- node building helpers
def _math(nodes, op, a=None, b=None, links=None, loc=(0, 0), c=None):
    n = nodes.new("ShaderNodeMath")
    n.operation = op
    n.location = loc
    for i, v in enumerate((a, b, c)):
        if v is None:
            continue
        if hasattr(v, "is_linked") or hasattr(v, "links"):
            links.new(v, n.inputs[i])
        else:
            n.inputs[i].default_value = v
    return n.outputs[0]


def _vmath(nodes, op, a=None, b=None, links=None, loc=(0, 0), out="Vector"):
    n = nodes.new("ShaderNodeVectorMath")
    n.operation = op
    n.location = loc
    for i, v in enumerate((a, b)):
        if v is None:
            continue
        if hasattr(v, "links") or hasattr(v, "is_linked"):
            links.new(v, n.inputs[i])
        else:
            n.inputs[i].default_value = v
    if op == "SCALE":
        return n
    return n.outputs["Value" if out == "Value" else "Vector"]


def _combine(nodes, links, xs, loc=(0, 0)):
    n = nodes.new("ShaderNodeCombineXYZ")
    n.location = loc
    for i, v in enumerate(xs):
        if hasattr(v, "links") or hasattr(v, "is_linked"):
            links.new(v, n.inputs[i])
        else:
            n.inputs[i].default_value = v
    return n.outputs[0]


def _normal_terms(nodes, links, normal, x0=-900):
    """Sockets ``(sq, cross, n)`` of the monomial vectors of a normal socket."""
    nn = _vmath(nodes, "NORMALIZE", normal, links=links, loc=(x0, 200))
    sep = nodes.new("ShaderNodeSeparateXYZ")
    sep.location = (x0 + 150, 200)
    links.new(nn, sep.inputs[0])
    x, y, z = sep.outputs
    sq = _combine(nodes, links, (_math(nodes, "MULTIPLY", x, x, links, (x0 + 300, 300)),
                                 _math(nodes, "MULTIPLY", y, y, links, (x0 + 300, 250)), 0.0), (x0 + 450, 300))
    cross = _combine(nodes, links, (_math(nodes, "MULTIPLY", x, y, links, (x0 + 300, 150)),
                                    _math(nodes, "MULTIPLY", x, z, links, (x0 + 300, 100)),
                                    _math(nodes, "MULTIPLY", y, z, links, (x0 + 300, 50))), (x0 + 450, 150))
    return sq, cross, nn


def _shade_terms(nodes, links, terms, w, loc):
    """``dot(sq, w.sq) + dot(xy, w.xy) + dot(n, w.n) + w.1`` → a Float socket."""
    sq, cross, nn = terms
    x, y = loc
    d1 = _vmath(nodes, "DOT_PRODUCT", sq, w[0], links, (x, y), out="Value")
    d2 = _vmath(nodes, "DOT_PRODUCT", cross, w[1], links, (x, y - 40), out="Value")
    d3 = _vmath(nodes, "DOT_PRODUCT", nn, w[2], links, (x, y - 80), out="Value")
    s = _math(nodes, "ADD", d1, d2, links, (x + 150, y))
    s = _math(nodes, "ADD", s, d3, links, (x + 300, y))
    return _math(nodes, "ADD", s, w[3], links, (x + 450, y))


def _finish(nodes, links, gin, gout, rgb, loc):
    """Clamp at zero, combine into a colour, multiply by the Albedo input, to ``Radiance``."""
    x, y = loc
    parts = [_math(nodes, "MAXIMUM", s, 0.0, links, (x, y - 60 * i)) for i, s in enumerate(rgb)]
    comb = nodes.new("ShaderNodeCombineColor")
    comb.mode = "RGB"
    comb.location = (x + 200, y)
    for i, p in enumerate(parts):
        links.new(p, comb.inputs[i])
    mul = _vmath(nodes, "MULTIPLY", comb.outputs[0], gin.outputs["Albedo"], links, (x + 400, y))
    links.new(mul, gout.inputs["Radiance"])


def _new_group(bpy, name):
    ng = bpy.data.node_groups.get(name)
    if ng is None or ng.bl_idname != "ShaderNodeTree":
        ng = bpy.data.node_groups.new(name, "ShaderNodeTree")
    ng.nodes.clear()
    ng.interface.clear()
    return ng


def _albedo_socket(ng):
    s = ng.interface.new_socket("Albedo", in_out="INPUT", socket_type="NodeSocketColor")
    s.default_value = (0.8, 0.8, 0.8, 1.0)
    return s


# ---------------------------------------------------------------- the per-object group
class ProbeLitGroup:
    """:data:`addon.products.GROUPS` entry of ``volume_sh``: the per-object "PRT Probe Lit" group.

    Unlike the surface products' groups it previews *other* objects than the baked one (the
    dynamic objects a volume lights), reads no vertex attributes and takes the probe SH at the
    object's origin (:func:`object_inputs`) instead of the bare lighting.
    """

    kind = "volume_sh"
    previews_baked_object = False  # preview.product_of skips it for the volume object itself

    @staticmethod
    def attribute_count(order: int) -> int:
        return 0

    @staticmethod
    def group_name(order: int | None = None) -> str:
        return GROUP_NAME

    @staticmethod
    def inputs() -> list[tuple[str, str]]:
        """``[(socket name, socket type)]`` of the weight inputs."""
        out = []
        for A in TERMS:
            for c in CHANNELS:
                out += [(f"{A} {c} sq", "NodeSocketVector"), (f"{A} {c} xy", "NodeSocketVector"),
                        (f"{A} {c} n", "NodeSocketVector"), (f"{A} {c} 1", "NodeSocketFloat")]
        return out

    @classmethod
    def build(cls, writer=None, order: int | None = None):
        """The shared per-object group (built once, rebuilt when outdated)."""
        ng = bpy.data.node_groups.get(GROUP_NAME)
        if ng is not None and ng.bl_idname == "ShaderNodeTree" and ng.get("prt_version") == GROUP_VERSION \
                and ng.get("prt_probe_lit") == "object":
            return ng
        ng = _new_group(bpy, GROUP_NAME)
        iface = ng.interface
        iface.new_socket("Radiance", in_out="OUTPUT", socket_type="NodeSocketColor")
        _albedo_socket(ng)
        iface.new_socket("Origin", in_out="INPUT", socket_type="NodeSocketVector")
        for name, st in cls.inputs():
            iface.new_socket(name, in_out="INPUT", socket_type=st)
        nodes, links = ng.nodes, ng.links
        gin = nodes.new("NodeGroupInput")
        gin.location = (-1400, 0)
        gout = nodes.new("NodeGroupOutput")
        gout.location = (1400, 0)
        geo = nodes.new("ShaderNodeNewGeometry")
        geo.location = (-1200, 400)
        terms = _normal_terms(nodes, links, geo.outputs["Normal"])
        d = _vmath(nodes, "SUBTRACT", geo.outputs["Position"], gin.outputs["Origin"], links, (-600, 500))
        rgb = []
        for ci, c in enumerate(CHANNELS):
            vals = {}
            for ai, A in enumerate(TERMS):
                w = [gin.outputs[f"{A} {c} {s}"] for s in ("sq", "xy", "n", "1")]
                vals[A] = _shade_terms(nodes, links, terms, w, (-400, -(ci * 4 + ai) * 180))
            grad = _combine(nodes, links, (vals["EX"], vals["EY"], vals["EZ"]), (300, -ci * 720))
            dd = _vmath(nodes, "DOT_PRODUCT", d, grad, links, (450, -ci * 720), out="Value")
            rgb.append(_math(nodes, "ADD", vals["E0"], dd, links, (600, -ci * 720)))
        _finish(nodes, links, gin, gout, rgb, (800, 0))
        ng["prt_version"] = GROUP_VERSION
        ng["prt_probe_lit"] = "object"
        return ng

    @classmethod
    def write_inputs(cls, mat, values, order: int | None = None, origin=None):
        """Write :func:`object_inputs` values (and the ``Origin``) into ``mat``'s group node.
        ``values``: that dict, or the radiance ``(R0, G)`` pair to convert."""
        node = mat.node_tree.nodes.get(GROUP_NODE) if mat.node_tree else None
        if node is None:
            return False
        if not isinstance(values, dict):
            values = object_inputs(*values)
        changed = False
        if origin is not None:
            values = {**values, "Origin": tuple(float(v) for v in origin)}
        for name, v in values.items():
            sock = node.inputs.get(name)
            if sock is None:
                continue
            old = sock.default_value
            if isinstance(v, tuple):
                if any(abs(a - b) > 0.0 for a, b in zip(old, v)):
                    sock.default_value = v
                    changed = True
            elif old != v:
                sock.default_value = v
                changed = True
        return changed


# ---------------------------------------------------------------- the per-pixel group
def _mix(nodes, links, fac, a, b, loc):
    """``a + fac · (b − a)`` of two colour sockets (unclamped)."""
    mix = nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "MIX"
    mix.clamp_factor = False
    mix.location = loc
    links.new(fac, mix.inputs["Factor"])
    links.new(a, mix.inputs[6])
    links.new(b, mix.inputs[7])
    return mix.outputs[2]


FILTERINGS = ("EXACT", "HARDWARE")


def build_pixel(volume_name: str, image, bounds, resolution, normal_bias: float = NORMAL_BIAS,
                filtering: str = "EXACT"):
    """The per-pixel group of one volume, sampling ``image`` (:func:`atlas_pixels`).

    filtering : ``"EXACT"`` (default) blends the four texel centres of each slice with the exact
    bilinear weights (Closest taps: 8 per layer); ``"HARDWARE"`` lets the texture unit filter
    in-plane (Linear taps: 2 per layer). Measured with EEVEE on Mesa llvmpipe, Linear sampling
    errs up to 16 % of the data range next to texel centres, and Blender mipmaps Linear images,
    so tiles would bleed into each other where the grid is finer than a pixel; exact is the
    default (``docs/volumes.md``, "Per pixel")."""
    if filtering not in FILTERINGS:
        raise ValueError(f"filtering must be one of {FILTERINGS}, got {filtering!r}")

    name = PIXEL_PREFIX + volume_name
    lo = np.array(bounds[:3], dtype=np.float64)
    hi = np.array(bounds[3:], dtype=np.float64)
    res = np.array(resolution, dtype=np.int64)
    h = (hi - lo) / (res - 1)
    key = repr((GROUP_VERSION, image.name, [round(v, 9) for v in bounds], res.tolist(), normal_bias, filtering))
    ng = bpy.data.node_groups.get(name)
    if ng is not None and ng.bl_idname == "ShaderNodeTree" and ng.get("prt_key") == key:
        return ng
    ng = _new_group(bpy, name)
    iface = ng.interface
    iface.new_socket("Radiance", in_out="OUTPUT", socket_type="NodeSocketColor")
    _albedo_socket(ng)
    nodes, links = ng.nodes, ng.links
    gin = nodes.new("NodeGroupInput")
    gin.location = (-1800, 0)
    gout = nodes.new("NodeGroupOutput")
    gout.location = (1800, 0)
    geo = nodes.new("ShaderNodeNewGeometry")
    geo.location = (-1600, 400)
    terms = _normal_terms(nodes, links, geo.outputs["Normal"], x0=-1400)
    lay = atlas_layout(res)
    W, H = lay["width"], lay["height"]
    nx, ny, nz = (int(v) for v in res)
    # grid coordinate g = (P - lo)/h + bias * normalize(N / h), clamped into [0, N-1]
    g = _vmath(nodes, "SUBTRACT", geo.outputs["Position"], tuple(lo), links, (-1400, 700))
    g = _vmath(nodes, "DIVIDE", g, tuple(h), links, (-1250, 700))
    if normal_bias:
        nb = _vmath(nodes, "DIVIDE", geo.outputs["Normal"], tuple(h), links, (-1400, 600))
        nb = _vmath(nodes, "NORMALIZE", nb, None, links, (-1250, 600))
        sc = _vmath(nodes, "SCALE", nb, None, links, (-1100, 600))
        sc.inputs["Scale"].default_value = float(normal_bias)
        g = _vmath(nodes, "ADD", g, sc.outputs["Vector"], links, (-950, 700))
    g = _vmath(nodes, "MAXIMUM", g, (0.0, 0.0, 0.0), links, (-800, 700))
    g = _vmath(nodes, "MINIMUM", g, (float(nx - 1), float(ny - 1), float(nz - 1)), links, (-650, 700))
    sep = nodes.new("ShaderNodeSeparateXYZ")
    sep.location = (-500, 700)
    links.new(g, sep.inputs[0])
    gx, gy, gz = sep.outputs
    k0 = _math(nodes, "MINIMUM", _math(nodes, "FLOOR", gz, None, links, (-350, 600)), float(nz - 2), links,
               (-200, 600))
    fz = _math(nodes, "SUBTRACT", gz, k0, links, (-50, 600))
    f_terms = _monomial_sockets(nodes, links, terms, (-200, -1200))
    if filtering == "HARDWARE":
        # u = (k·NX + gx + 0.5)/W for k = k0, k0+1; v = (t·NY + gy + 0.5)/H per layer t
        ux = _math(nodes, "MULTIPLY_ADD", k0, float(nx), links, (-50, 800), c=gx)
        u0 = _math(nodes, "MULTIPLY", _math(nodes, "ADD", ux, 0.5, links, (100, 800)), 1.0 / W, links, (250, 800))
        taps_u = [[u0], [_math(nodes, "ADD", u0, float(nx) / W, links, (400, 800))]]
        taps_v = [_math(nodes, "MULTIPLY", _math(nodes, "ADD", gy, 0.5, links, (100, 700)), 1.0 / H, links,
                        (250, 700))]
        fx = fy = None
    else:
        # texel centres of the cell's corners: ix0 = min(floor(gx), NX-2), likewise y; exact weights
        ix0 = _math(nodes, "MINIMUM", _math(nodes, "FLOOR", gx, None, links, (-350, 900)), float(nx - 2), links,
                    (-200, 900))
        iy0 = _math(nodes, "MINIMUM", _math(nodes, "FLOOR", gy, None, links, (-350, 1000)), float(ny - 2), links,
                    (-200, 1000))
        fx = _math(nodes, "SUBTRACT", gx, ix0, links, (-50, 900))
        fy = _math(nodes, "SUBTRACT", gy, iy0, links, (-50, 1000))
        taps_u = []
        for dk in (0, 1):
            base = _math(nodes, "MULTIPLY_ADD", k0, float(nx), links, (100, 900 + 60 * dk), c=ix0)
            base = _math(nodes, "MULTIPLY", base, 1.0 / W, links, (250, 900 + 60 * dk))
            taps_u.append([_math(nodes, "ADD", base, (dk * nx + dx + 0.5) / W, links, (400, 900 + 60 * dk + 20 * dx))
                           for dx in (0, 1)])
        taps_v = [_math(nodes, "MULTIPLY", _math(nodes, "ADD", iy0, dy + 0.5, links, (100, 1100 + 40 * dy)),
                        1.0 / H, links, (250, 1100 + 40 * dy)) for dy in (0, 1)]
    acc = None
    for t in range(len(MONOMIALS)):
        y = -t * 600
        slices = []
        for dk in (0, 1):
            rows = []
            for dy, vb in enumerate(taps_v):
                v = _math(nodes, "ADD", vb, float(t * ny) / H, links, (400, y - 200 * dk - 60 * dy))
                cols = []
                for dx, u in enumerate(taps_u[dk]):
                    uv = _combine(nodes, links, (u, v, 0.0), (550, y - 200 * dk - 60 * dy - 20 * dx))
                    tex = nodes.new("ShaderNodeTexImage")
                    tex.image = image
                    tex.interpolation = "Linear" if filtering == "HARDWARE" else "Closest"
                    tex.extension = "EXTEND"
                    tex.location = (700 + 250 * dx, y - 200 * dk - 100 * dy)
                    links.new(uv, tex.inputs["Vector"])
                    cols.append(tex.outputs["Color"])
                rows.append(cols[0] if fx is None else _mix(nodes, links, fx, cols[0], cols[1], (1200, y - 200 * dk
                                                                                                   - 100 * dy)))
            slices.append(rows[0] if fy is None else _mix(nodes, links, fy, rows[0], rows[1], (1400, y - 200 * dk)))
        col = _mix(nodes, links, fz, slices[0], slices[1], (1600, y))
        sc = _vmath(nodes, "SCALE", col, None, links, (1800, y))
        if isinstance(f_terms[t], float):
            sc.inputs["Scale"].default_value = f_terms[t]
        else:
            links.new(f_terms[t], sc.inputs["Scale"])
        acc = sc.outputs["Vector"] if acc is None else _vmath(nodes, "ADD", acc, sc.outputs["Vector"], links,
                                                               (1950, y))
    sep2 = nodes.new("ShaderNodeSeparateXYZ")
    sep2.location = (1400, 0)
    links.new(acc, sep2.inputs[0])
    _finish(nodes, links, gin, gout, list(sep2.outputs), (1450, 0))
    ng["prt_key"] = key
    ng["prt_version"] = GROUP_VERSION
    ng["prt_probe_lit"] = "pixel"
    return ng


def _monomial_sockets(nodes, links, terms, loc):
    """Float sockets of the nine monomials in :data:`MONOMIALS` order."""
    sq, cross, nn = terms
    x, y = loc
    out = []
    for vec, k in ((sq, 2), (cross, 3), (nn, 3)):
        sep = nodes.new("ShaderNodeSeparateXYZ")
        sep.location = (x, y)
        y -= 150
        links.new(vec, sep.inputs[0])
        out.extend(list(sep.outputs)[:k])
    out.append(1.0)
    return out
