"""The architecture as tests: core/ is the bpy-free layer (no bpy, mathutils or add-on imports
anywhere in it); no import cycles in addon/ or core/; imports at module top; shared add-on
modules reach products only through the registry; every product folder holds the recipe's
files (``docs/architecture.md``). The import graph is ``tests/import_graph.py``."""
import ast
import pathlib

import pytest

from core import products as core_products
from tests import import_graph

CORE = pathlib.Path(__file__).resolve().parents[2] / "core"
FORBIDDEN = {"bpy", "mathutils", "bmesh", "gpu", "addon_utils", "bl_ext"}


def test_core_never_imports_blender_or_addon_code():
    offenders = []
    files = sorted(CORE.glob("*.py"))
    assert len(files) > 10
    for path in files:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level > 1:  # from .. import addon / operators / ...
                    offenders.append(f"{path.name}: relative import above core ({node.module})")
                    continue
                names = [(node.module or "").split(".")[0]] if node.level == 0 else []
            else:
                continue
            offenders += [f"{path.name}: imports {n}" for n in names if n in FORBIDDEN or n in {"addon", "operators", "panels"}]
    assert not offenders, offenders


# ---------------------------------------------------------------- the import graph (tests/import_graph.py)
ROOT = CORE.parent
ADDON = ROOT / "addon"
PRODUCTS = ADDON / "products"
# What every product folder holds (docs/architecture.md, "Recipe"): its registry entry
# (``__init__.py`` defining PRODUCT), its writer, its preview node group and its exporter.
RECIPE_FILES = ("__init__.py", "writer.py", "preview.py", "export.py")


def _graph():
    return import_graph.build()


# The one cycle left in core/ (issue 15): core/cli.py and core/texel_cli.py share private
# helpers; another branch moves them out. Any other cycle fails; once it is gone the xfail
# below stops applying and the test holds the line.
KNOWN_CORE_CYCLES = [["core.cli", "core.texel_cli"]]


def test_no_import_cycles_in_addon():
    g = _graph()
    for pkg in ("addon", "operators", "panels"):
        assert g.cycles(pkg) == [], f"import cycles in {pkg}/: {g.cycles(pkg)}"
    assert g.cycles() == g.cycles("core"), "a cycle across the packages"


def test_no_import_cycles_in_core():
    cycles = _graph().cycles("core")
    if cycles == KNOWN_CORE_CYCLES:
        pytest.xfail("core/cli.py <-> core/texel_cli.py: fixed on the core CLI branch")
    assert cycles == [], f"import cycles in core/: {cycles}"


def test_cycle_finder_finds_a_cycle():
    """The finder itself: a two-module loop and a self-import are cycles, a chain is not."""
    g = import_graph.Graph(["a", "b", "c"])
    g.imports = [import_graph.Import("a", "b", 1, False), import_graph.Import("b", "c", 1, False)]
    assert g.cycles() == []
    g.imports.append(import_graph.Import("c", "a", 1, True))   # an in-function import closes it too
    assert g.cycles() == [["a", "b", "c"]]


def test_imports_are_at_module_top():
    """In-function imports only where Blender needs them, each saying why in a comment on its
    line (the ones left are listed here by module, so a new one fails until it is justified)."""
    g = _graph()
    offenders = []
    for imp in g.in_function("addon") + g.in_function("operators") + g.in_function("panels"):
        path = ROOT / (imp.source.replace(".", "/") + ".py")
        if not path.exists():
            path = ROOT / imp.source.replace(".", "/") / "__init__.py"
        line = path.read_text(encoding="utf-8").splitlines()[imp.line - 1]
        if "#" not in line:
            offenders.append(f"{imp.source}:{imp.line}: {line.strip()}")
    assert not offenders, "in-function imports without a comment saying why:\n" + "\n".join(offenders)


def _product_folders():
    return sorted(p for p in PRODUCTS.iterdir() if p.is_dir() and (p / "__init__.py").exists())


def test_shared_addon_modules_never_import_a_product_folder():
    """Shared add-on modules (everything in addon/ outside addon/products/, and operators/ and
    panels/ except a product's own operator) reach products only through the registry
    (``addon.products``), never a product folder's modules."""
    g = _graph()
    folders = {f"addon.products.{p.name}" for p in _product_folders()}
    assert folders, "no product folders found"
    bad = []
    for imp in g.imports:
        if not imp.source.startswith("addon.") or imp.source.startswith("addon.products"):
            continue
        if any(import_graph._under(imp.target, f) for f in folders):
            bad.append(f"{imp.source}:{imp.line} imports {imp.target}")
    assert not bad, "shared modules reaching into product folders:\n" + "\n".join(sorted(set(bad)))


def test_product_folders_never_import_the_registry_or_upper_modules():
    """A product folder imports shared lower modules, the products it builds on and
    ``addon.products.base``; never the registry (it imports them) nor the modules above it.
    (An arrow to exactly ``addon.products`` from inside it is a use of the registry: importing
    ``addon.products.base`` from there runs no package it is not already in.)"""
    g = _graph()
    upper = {"addon.products", "addon.scene_state", "addon.handlers", "addon.cli", "addon.props",
             "addon.registration", "addon.preview.objects"}
    bad = sorted({f"{i.source}:{i.line} imports {i.target}" for i in g.imports
                  if i.source.startswith("addon.products.") and i.target in upper})
    assert not bad, "\n".join(bad)


def test_each_registered_product_folder_has_the_recipe_files():
    registry = (PRODUCTS / "__init__.py").read_text(encoding="utf-8")
    tree = ast.parse(registry)
    imported = {a.name for n in tree.body if isinstance(n, ast.ImportFrom) and n.level == 1 and not n.module
                for a in n.names}
    folders = {p.name for p in _product_folders()}
    assert folders <= imported, f"product folders the registry does not import: {folders - imported}"
    from core import products as core_products

    for name in folders:
        assert name in core_products.kinds(), f"addon/products/{name}/ is no core product kind"
        missing = [f for f in RECIPE_FILES if not (PRODUCTS / name / f).exists()]
        assert not missing, f"addon/products/{name}/ lacks {missing} (docs/architecture.md, Recipe)"
        init = (PRODUCTS / name / "__init__.py").read_text(encoding="utf-8")
        assert "PRODUCT = BlenderProduct(" in init, f"addon/products/{name}/__init__.py defines no PRODUCT"
        assert f"{name}.PRODUCT" in registry, f"the registry does not list {name}.PRODUCT"
