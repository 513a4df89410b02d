"""EEVEE previews of baked products: the shared, product-free pieces (``docs/preview.md``).

- :mod:`.cpu`: the 14-attribute budget check and the CPU fallback (relit colour in
  ``_prt_radiance``);
- :mod:`.materials`: per-object preview materials (slot swap, mix with the original, restore);
- :mod:`.rotation`, :mod:`.sh_image`: world-frame lighting in a shared image, rotated per object
  in the shader;
- :mod:`.props` (``scene.prt_preview`` / ``object.prt_preview``), :mod:`.ui` (the controls);
- :mod:`.objects`: :func:`~.objects.setup` / :func:`~.objects.remove` / :func:`~.objects.apply`
  a preview; it asks the registry (:mod:`addon.products`) which product an object previews, so
  it sits above the registry and product folders never import it.

Each product's node group is in its folder (``addon/products/<kind>/preview.py``). This package
imports nothing itself: importing one of its modules from a product folder runs no registry code.
"""
