"""SH lighting rotated into an object's frame *in the shader* (numpy only; no ``bpy``).

The shader-node preview reads the **world-frame** lighting (the same values for every
material: one write per lighting change, whatever the object count) and rotates it per
pixel into the frame of the object being drawn, from the object's own matrix
(Vector Transform, Object → World). A collection instance, a Geometry Nodes instance or a
linked duplicate is therefore lit in its own frame, not in its source object's.

Math, per band ``l ≥ 1`` (band 0 does not rotate). With ``Q`` the object's rotation (the
normalised columns ``q_a`` of its matrix: the polar rotation for any matrix without shear,
mirrors included), the lighting in the object frame is ``L_obj(d) = L_world(Q d)``
(:func:`core.frames.sh_to_frame`). Pick ``2l+1`` object-frame directions ``d_k`` whose basis
matrix ``A[k, m] = Y_lm(d_k)`` is invertible; then

    L_obj_lm = Σ_k A⁻¹[m, k] · g_l(Q d_k),     g_l(w) = Σ_m L_lm Y_lm(w)   (band l of L_world)

and ``g_l`` is a homogeneous polynomial of degree ``l``: ``g_l(w) = Σ_μ Λ_μ w^μ`` over the
degree-``l`` monomials ``w^μ = x^a y^b z^c`` with ``Λ = Cᵀ L_l`` (``C`` from the SH basis).
The directions are small integer combinations of the object's axes (``d'_k = Σ_a n_ka e_a``,
so ``Q d'_k = Σ_a n_ka q_a`` costs at most two additions); their length is folded into
:attr:`BandPlan.W` (``g`` is homogeneous). The shader thus needs, per band, the ``Λ_μ``
(computed from the lighting by :func:`shader_values`, RGB each), the monomials of each
``w'_k`` and two small constant matrices' worth of multiply-adds.

:func:`evaluate` is the numpy mirror of the node network (tests compare it with
``frames.sh_to_frame``); :mod:`.groups` builds the nodes from the same :func:`plan`.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools

import numpy as np
from ...core import sh

MAX_ORDER = 4   # the shader preview's limit (EEVEE's attribute budget: order 4 = 12 attributes)
_ZERO = 1e-12


@dataclasses.dataclass(frozen=True)
class BandPlan:
    l: int
    dirs: tuple          # K integer triples n_k: w'_k = Σ_a n_ka q_a
    monomials: tuple     # M exponent triples (a, b, c), a+b+c = l
    C: np.ndarray        # (2l+1, M): Y_lm(w) = Σ_μ C[m, μ] w^μ on the unit sphere
    W: np.ndarray        # (2l+1, K): L_obj_lm = Σ_k W[m, k] Σ_μ Λ_μ (w'_k)^μ

    @property
    def first(self) -> int:
        """Flat index of coefficient (l, -l)."""
        return self.l * self.l


def monomials(l: int) -> tuple:
    """Exponent triples of the degree-``l`` monomials, in a fixed order (x-heavy first)."""
    return tuple((a, b, l - a - b) for a in range(l, -1, -1) for b in range(l - a, -1, -1))


def mono_values(w: np.ndarray, mons) -> np.ndarray:
    """``(N, M)`` values ``w^μ`` of ``(N, 3)`` vectors."""
    w = np.asarray(w, dtype=np.float64)
    return np.stack([w[:, 0] ** a * w[:, 1] ** b * w[:, 2] ** c for a, b, c in mons], axis=1)


def _basis(l: int, dirs: np.ndarray) -> np.ndarray:
    return sh.eval_basis(dirs, l + 1)[:, l * l:(l + 1) ** 2]


@functools.lru_cache(maxsize=None)
def _fit_C(l: int) -> np.ndarray:
    """``C`` with ``Y_l(w) = C · w^μ`` for unit ``w`` (exact: a homogeneous polynomial is
    determined by its values on the sphere)."""
    rng = np.random.default_rng(1234 + l)
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    mons = monomials(l)
    X = mono_values(d, mons)
    C, *_ = np.linalg.lstsq(X, _basis(l, d), rcond=None)
    C = C.T
    C[np.abs(C) < 1e-9] = 0.0
    return C


def _candidates():
    """Integer direction combinations, cheapest first (axes; sums/differences of two axes;
    of three)."""
    out = [(1, 0, 0), (0, 1, 0), (0, 0, 1)]
    for a, b in itertools.combinations(range(3), 2):
        for s in (1, -1):
            v = [0, 0, 0]
            v[a], v[b] = 1, s
            out.append(tuple(v))
    for s1, s2 in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        out.append((1, s1, s2))
    return out


def _cost(n) -> int:
    return sum(1 for v in n if v) - 1   # additions to form w'


# The directions per band, as :func:`search_dirs` finds them (kept here: the search takes
# seconds; tests check the two agree and that each set is well conditioned).
DIRS = {
    1: ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    2: ((1, 0, 0), (0, 1, 0), (1, 1, 1), (1, 1, -1), (1, -1, 1)),
    3: ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1), (0, 1, -1), (1, 1, 1)),
}


def search_dirs(l: int) -> tuple:
    """The best-conditioned direction set of band ``l`` among :func:`_candidates` (ties: the
    cheapest to form in the shader)."""
    cands = _candidates()
    size = 2 * l + 1
    best = None
    for combo in itertools.combinations(range(len(cands)), size):
        n = np.array([cands[i] for i in combo], dtype=np.float64)
        d = n / np.linalg.norm(n, axis=1, keepdims=True)
        s = np.linalg.svd(_basis(l, d), compute_uv=False)
        cond = s[0] / max(s[-1], 1e-300)
        if cond > 1e6:
            continue
        key = (round(float(np.log(cond)), 1), sum(_cost(cands[i]) for i in combo))
        if best is None or key < best[0]:
            best = (key, combo)
    if best is None:
        raise ValueError(f"no invertible direction set for band {l}")
    return tuple(cands[i] for i in best[1])


@functools.lru_cache(maxsize=None)
def band_plan(l: int) -> BandPlan:
    """Band ``l``'s directions (:data:`DIRS`) and matrices."""
    dirs = DIRS[l] if l in DIRS else search_dirs(l)
    n = np.array(dirs, dtype=np.float64)
    lengths = np.linalg.norm(n, axis=1)
    A = _basis(l, n / lengths[:, None])
    W = np.linalg.inv(A) / lengths[None, :] ** l
    W[np.abs(W) < _ZERO] = 0.0
    return BandPlan(l=l, dirs=dirs, monomials=monomials(l), C=_fit_C(l), W=W)


def plan(order: int) -> list[BandPlan]:
    """Band plans for bands ``1 .. order-1`` (order ≤ :data:`MAX_ORDER`)."""
    if not 1 <= order <= MAX_ORDER:
        raise ValueError(f"the shader preview rotates orders 1..{MAX_ORDER}, not {order}")
    return [band_plan(l) for l in range(1, order)]


def value_count(order: int) -> int:
    """RGB values the shader reads for ``order``: the DC term plus every band's ``Λ_μ``."""
    return 1 + sum(len(b.monomials) for b in plan(order))


def shader_values(L_world, order: int) -> np.ndarray:
    """``(value_count(order), 3)``: what the shader reads: ``[L_00, Λ(band 1)…, Λ(band 2)…]``
    (world frame; ``L_world`` of any order, truncated or zero-padded)."""
    L = np.zeros((order * order, 3))
    src = np.asarray(L_world, dtype=np.float64).reshape(-1, 3)
    k = min(L.shape[0], src.shape[0])
    L[:k] = src[:k]
    out = [L[0]]
    for b in plan(order):
        out.extend(b.C.T @ L[b.first:b.first + 2 * b.l + 1])
    return np.array(out, dtype=np.float64)


def object_axes(matrix_world) -> np.ndarray:
    """``(3, 3)`` columns ``q_a``: the object's axes in world space, normalised (what the
    shader derives with Vector Transform + Normalize)."""
    m = np.asarray(matrix_world, dtype=np.float64)[:3, :3]
    return m / np.linalg.norm(m, axis=0, keepdims=True)


def evaluate(values: np.ndarray, order: int, Q: np.ndarray) -> np.ndarray:
    """Numpy mirror of the node network: object-frame lighting ``(n², 3)`` from the
    :func:`shader_values` and the object axes ``Q`` (columns)."""
    Q = np.asarray(Q, dtype=np.float64)
    out = np.zeros((order * order, 3))
    out[0] = values[0]
    i = 1
    for b in plan(order):
        lam = values[i:i + len(b.monomials)]
        i += len(b.monomials)
        w = np.array(b.dirs, dtype=np.float64) @ Q.T          # w'_k = Σ_a n_ka q_a
        g = mono_values(w, b.monomials) @ lam                   # (K, 3)
        out[b.first:b.first + 2 * b.l + 1] = b.W @ g
    return out
