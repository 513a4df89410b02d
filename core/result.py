"""What every bake product returns: :class:`ProductResult`.

``arrays[target][name]`` holds the product's arrays per target (a mesh name for vertex and
texel products, the volume's name for grid products); each product module's docstring
states the names, shapes, dtypes and frame. ``metadata`` is JSON-ready and always carries
``product`` (the registry kind), ``domain``, ``convention`` (:func:`core.sh.convention`) and
``prt_baker_version``; the rest are the product's own keys.
"""
from __future__ import annotations

import dataclasses

DOMAINS = ("vertex", "texel", "grid", "field")


@dataclasses.dataclass
class ProductResult:
    kind: str
    domain: str
    arrays: dict  # target -> {array name -> ndarray}
    metadata: dict

    def __post_init__(self):
        if self.domain not in DOMAINS:
            raise ValueError(f"unknown domain {self.domain!r}; use one of {', '.join(DOMAINS)}")

    def targets(self) -> list[str]:
        return list(self.arrays)

    def array(self, name: str) -> dict:
        """``{target: arrays[target][name]}`` for one array name."""
        return {t: a[name] for t, a in self.arrays.items() if name in a}
