"""The Blender side of the product registry mirrors ``core.products``: every core product has
a storage writer, a preview node group and an exporter (``addon/products/__init__.py``, the
registry, and each product's folder ``addon/products/<kind>/``), and the products' attribute
layouts never collide (so they coexist on one object). Core products whose Blender side is
still to come are listed in ``addon/products/__init__.py: PENDING``; the test
expects exactly those to lack one (strict xfail), so the list cannot go stale."""
import importlib
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _mods(addon):
    base = addon.__name__
    return {n: importlib.import_module(f"{base}.{n}")
            for n in ("core.products", "addon.products")}


def _core_kinds():
    from core import products  # the bpy-free registry, from the checkout

    return products.kinds()


def _pending():
    # PENDING is a plain dict literal in the registry; read it without importing bpy
    import ast

    tree = ast.parse((ROOT / "addon" / "products" / "__init__.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "PENDING" for t in node.targets):
            return ast.literal_eval(node.value)
    return {}


@pytest.mark.parametrize("kind", [
    pytest.param(k, marks=pytest.mark.xfail(strict=True, reason=f"Blender side pending: {_pending()[k]}"))
    if k in _pending() else k for k in _core_kinds()])
def test_core_product_has_a_writer_preview_and_exporter(addon, kind):
    m = _mods(addon)
    blender = m["addon.products"]
    assert kind in blender.PRODUCTS, f"core product {kind!r} has no Blender entry in addon/products/__init__.py"
    p = blender.PRODUCTS[kind]
    assert p.kind == kind and p.core is m["core.products"].get(kind)
    w = p.writer
    assert w.kind == kind and w.array in p.core.ARRAYS
    for name in ("write", "read", "clear", "stale_reason", "is_baked", "metadata", "names"):
        assert callable(getattr(w, name)), (kind, name)
    assert blender.GROUPS.get(kind) is p.preview, f"{kind}: no preview group in products.GROUPS"
    for name in ("build", "write_inputs", "attribute_count"):
        assert callable(getattr(p.preview, name)), (kind, name)
    assert blender.EXPORTERS.get(kind) is p.exporter, f"{kind}: no exporter in products.EXPORTERS"
    assert p.exporter.kind == kind
    if p.exporter.section_of is None:        # its own files
        assert callable(p.exporter.export)
    else:                                    # a section of another product's export (LDPRT)
        assert p.exporter.section_of in blender.PRODUCTS and callable(p.exporter.add_section)
    assert callable(p.make_job) and callable(p.entry) and callable(p.summary)
    docs = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert f"\n### {kind}\n" in docs, f"docs/architecture.md has no '### {kind}' section"


def test_registries_agree(addon):
    m = _mods(addon)
    blender, core = m["addon.products"], m["core.products"]
    assert set(blender.PRODUCTS) <= set(core.kinds()), "a Blender entry for a product core does not register"
    assert set(blender.PENDING) <= set(core.kinds()) and not set(blender.PENDING) & set(blender.PRODUCTS)
    assert blender.PENDING == _pending()


def test_layouts_and_modifiers_do_not_collide(addon):
    writers = [p.writer for p in _mods(addon)["addon.products"].PRODUCTS.values()]
    assert len({w.modifier_name for w in writers}) == len(writers)
    assert len({w.order_key for w in writers}) == len(writers)
    for w in writers:
        names = {n for order in range(1, 9) for n in w.names(order)}
        assert all(w.owns_name(n) for n in names)
        assert not w.owns_name("_prt_radiance")           # the preview's colour is no product's
        for other in writers:
            if other is not w:
                assert not any(other.owns_name(n) for n in names), (w.kind, other.kind)


def test_every_writer_follows_the_one_write_signature(addon):
    """``write(obj, inp, data, entry, **options)`` (``addon/storage/writer.py``): four positional
    parameters, every further one a keyword with a default, so the shared code can call any
    product's writer the same way."""
    import inspect

    for kind, p in _mods(addon)["addon.products"].PRODUCTS.items():
        params = list(inspect.signature(p.writer.write).parameters.values())
        assert [q.name for q in params[:2]] == ["obj", "inp"], (kind, params)
        assert len(params) >= 4 and all(q.default is inspect.Parameter.empty for q in params[:4]), (kind, params)
        assert all(q.default is not inspect.Parameter.empty or q.kind is q.VAR_KEYWORD   # **options: as the protocol
                   for q in params[4:]), (kind, params)
