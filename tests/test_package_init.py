"""The package's lazy public names (compassgait/__init__.py): every name of ``__all__`` resolves
to the object its defining module holds, and the ``TYPE_CHECKING`` imports that static tools
(type checkers, the API docs) read name the same modules as the run-time table."""

import ast
import importlib
from pathlib import Path

import compassgait as cg

INIT = Path(cg.__file__)


def _type_checking_imports() -> dict:
    tree = ast.parse(INIT.read_text())
    block = next(n for n in tree.body if isinstance(n, ast.If)
                 and getattr(n.test, "id", None) == "TYPE_CHECKING")
    out = {}
    for node in block.body:
        for alias in node.names:
            mod = node.module if node.module != "compassgait" else f"compassgait.{alias.name}"
            out[alias.asname or alias.name] = mod
    return out


def test_static_imports_match_the_lazy_table():
    assert _type_checking_imports() == cg._EXPORTS


def test_every_public_name_resolves_to_its_module_object():
    for name in cg.__all__:
        value = getattr(cg, name)
        if name == "__version__":
            continue
        mod = importlib.import_module(cg._EXPORTS[name])
        assert value is (mod if name in cg._MODULES else getattr(mod, name)), name
    import compassgait.step  # noqa: F401  (the submodule binding must not replace the function)

    assert callable(cg.step) and cg.step is importlib.import_module("compassgait.step").step
    assert set(cg.__all__) - {"__version__"} == set(cg._EXPORTS)


def test_every_public_module_declares_a_sorted_all():
    """Each module of the package outside ``_private`` ones lists its public names in a sorted
    ``__all__`` literal (read from the source, so nothing is imported)."""
    import ast
    from pathlib import Path

    root = Path(cg.__file__).resolve().parent
    bad = []
    for f in sorted(root.rglob("*.py")):
        if f.name.startswith("_") and f.name != "__init__.py":
            continue
        tree = ast.parse(f.read_text())
        decl = [n.value for n in tree.body if isinstance(n, ast.Assign)
                and any(getattr(t, "id", None) == "__all__" for t in n.targets)]
        if not decl:
            bad.append((str(f.relative_to(root)), "no __all__"))
            continue
        names = ast.literal_eval(decl[0])
        if list(names) != sorted(names):
            bad.append((str(f.relative_to(root)), "not sorted"))
    assert not bad, bad
