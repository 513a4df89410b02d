"""vec4 attribute layouts: a per-point array ``(V, n, C)`` stored as ``C · ceil(n / 4)``
four-component attributes (Blender ``FLOAT_COLOR`` POINT attributes, glTF ``VEC4`` vertex
attributes).

A :class:`Layout` is a name pattern with the fields ``{c}`` (channel name) and ``{k}`` (vec4
index), the number of coefficients ``n`` per channel and the channel names. Coefficient ``i``
of channel ``c`` is component ``i % 4`` (x/r, y/g, z/b, w/a) of attribute
``pattern.format(c=c, k=i // 4)``; the last attribute of each channel is zero padded. Names
run channel-major, ``k`` ascending: for the transfer pattern ``"_prt_t{c}_{k}"`` and order 3
(9 coefficients) that is ``_prt_tr_0 .. _prt_tr_2, _prt_tg_0 .., _prt_tb_0 ..``.

:func:`vec4_count` is the one place of the ``ceil(n / 4)`` rule; :func:`attributes_count`
applies it to an SH order (the preview's attribute-budget check uses it too).
Coefficient order and sign convention are :mod:`core.sh`'s. Kept bpy-free.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import re

import numpy as np

from . import sh

CHANNELS = ("r", "g", "b")
COMPONENTS = 4  # a vec4 attribute


def vec4_count(coefficients: int) -> int:
    """``ceil(n / 4)``: the four-component attributes that hold ``n`` coefficients of a channel."""
    n = int(coefficients)
    if n < 1:
        raise ValueError(f"a layout needs at least one coefficient, got {coefficients!r}")
    return math.ceil(n / COMPONENTS)


def attributes_count(order: int, channels: int = len(CHANNELS)) -> int:
    """Attributes a bake of SH ``order`` needs: ``channels · ceil(order² / 4)``."""
    return channels * vec4_count(sh.num_coeffs(order))


def order_for_vec4_count(per_channel: int) -> int | None:
    """The largest SH order whose ``order²`` coefficients fill ``per_channel`` attributes
    (orders 1 and 2 both fill one: 2 is returned), or None when no order does."""
    for order in range(sh.MAX_ORDER, sh.MIN_ORDER - 1, -1):
        if vec4_count(order * order) == per_channel:
            return order
    return None


@functools.lru_cache(maxsize=64)
def pattern_regex(pattern: str, channels=CHANNELS) -> re.Pattern:
    """A regex matching every name of ``pattern`` (any channel of ``channels``, any ``k``).
    Cached: staleness checks ask it for every attribute of every mesh."""
    if "{c}" not in pattern or "{k}" not in pattern:
        raise ValueError(f"a layout pattern needs the fields {{c}} and {{k}}, got {pattern!r}")
    chan = "|".join(re.escape(c) for c in channels)
    parts = re.split(r"(\{c\}|\{k\})", pattern)
    body = "".join(f"(?:{chan})" if p == "{c}" else r"\d+" if p == "{k}" else re.escape(p) for p in parts)
    return re.compile(f"^{body}$")


@dataclasses.dataclass(frozen=True)
class Layout:
    """How ``coefficients`` values per channel are packed into vec4 attributes named ``pattern``."""

    pattern: str
    coefficients: int
    channels: tuple = CHANNELS

    def __post_init__(self):
        pattern_regex(self.pattern, tuple(self.channels))  # validates the pattern
        vec4_count(self.coefficients)

    @classmethod
    def for_order(cls, pattern: str, order: int, channels=CHANNELS) -> "Layout":
        """The layout of an SH expansion of ``order`` (``order²`` coefficients per channel)."""
        return cls(pattern, sh.num_coeffs(order), tuple(channels))

    @property
    def per_channel(self) -> int:
        """Attributes per channel, ``ceil(n / 4)``."""
        return vec4_count(self.coefficients)

    @property
    def count(self) -> int:
        """All attributes of the layout."""
        return len(self.channels) * self.per_channel

    def name(self, channel, k: int) -> str:
        """Name of attribute ``k`` of ``channel`` (a channel name or its index)."""
        if isinstance(channel, (int, np.integer)):
            channel = self.channels[int(channel)]
        if channel not in self.channels:
            raise ValueError(f"channel must be one of {self.channels}, got {channel!r}")
        return self.pattern.format(c=channel, k=int(k))

    def names(self) -> list[str]:
        """Every attribute name: channel-major, ``k`` ascending."""
        return [self.name(c, k) for c in self.channels for k in range(self.per_channel)]

    def owns(self, name: str) -> bool:
        """Whether ``name`` is a name of this pattern (any coefficient count)."""
        return pattern_regex(self.pattern, tuple(self.channels)).match(name) is not None

    def pack(self, array) -> dict[str, np.ndarray]:
        """``(V, n, C)`` → ``{name: (V*4,) float32 C-contiguous}`` (ready for ``foreach_set``)."""
        a = np.asarray(array, dtype=np.float32)
        c = len(self.channels)
        if a.ndim != 3 or a.shape[1] != self.coefficients or a.shape[2] != c:
            raise ValueError(f"array must have shape (V, {self.coefficients}, {c}), got {a.shape}")
        v, k = a.shape[0], self.per_channel
        padded = np.zeros((v, COMPONENTS * k, c), dtype=np.float32)
        padded[:, : self.coefficients, :] = a
        out = {}
        for ci, ch in enumerate(self.channels):
            per = padded[:, :, ci].reshape(v, k, COMPONENTS)
            for i in range(k):
                out[self.name(ch, i)] = np.ascontiguousarray(per[:, i, :]).reshape(-1)
        return out

    def unpack(self, arrays: dict, vertex_count: int) -> np.ndarray:
        """Inverse of :meth:`pack`: ``{name: (V*4,)}`` → ``(V, n, C) float32``.

        Raises ``ValueError`` naming the first missing attribute or a wrong size."""
        v, k, c = int(vertex_count), self.per_channel, len(self.channels)
        padded = np.zeros((v, COMPONENTS * k, c), dtype=np.float32)
        for ci, ch in enumerate(self.channels):
            for i in range(k):
                name = self.name(ch, i)
                if name not in arrays:
                    raise ValueError(f"attribute {name!r} is missing")
                a = np.asarray(arrays[name], dtype=np.float32).reshape(-1)
                if a.size != v * COMPONENTS:
                    raise ValueError(f"attribute {name!r} has {a.size} values, expected {v * COMPONENTS}")
                padded[:, COMPONENTS * i: COMPONENTS * i + COMPONENTS, ci] = a.reshape(v, COMPONENTS)
        return np.ascontiguousarray(padded[:, : self.coefficients, :])
