"""The package's import structure, parsed from its sources (ast): no cycle, every import in the
layer order written in docs/architecture.md, no function-local package import outside the
command line's parse-time modules, no private name imported from another module."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "compassgait"
LAZY_OK = ("compassgait.cli", "compassgait.commands", "compassgait.experiment",
           "compassgait.reproduce")
"""Modules read while the command line parses its arguments: their package imports stay
inside functions so that --help, --version and argument errors never import JAX."""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _layers() -> list[tuple[int, list[str]]]:
    text = (ROOT / "docs" / "architecture.md").read_text()
    m = re.search(r"<!-- layers \(tests/test_layers.py\) -->\s*```text\n(.*?)```", text, re.S)
    assert m, "docs/architecture.md: the layers block is missing"
    out = []
    for line in m.group(1).splitlines():
        r = re.match(r"\s*(\d+)\.\s+(.*)", line)
        if r:
            out.append((int(r.group(1)), r.group(2).split()))
    return out


LAYERS = _layers()


def rank(module: str) -> int | None:
    """The layer of a module: its most specific pattern (exact name, or ``pkg.*``)."""
    best = None
    for r, pats in LAYERS:
        for p in pats:
            hit = module == p or (p.endswith(".*") and module.startswith(p[:-1]))
            if hit and (best is None or len(p) > best[1]):
                best = (r, len(p))
    return None if best is None else best[0]


def _imports(path: Path):
    """(node, targets, module_level) for every package import of a module: targets are module
    names (a ``from pkg import submodule`` targets the submodule); module_level: not inside a
    function."""
    tree = ast.parse(path.read_text())
    in_function = {id(n) for f in ast.walk(tree)
                   if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef)
                   for n in ast.walk(f)}  # module level includes `if TYPE_CHECKING:` blocks
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and (
                node.module == "compassgait" or node.module.startswith("compassgait.")):
            subs = [f"{node.module}.{a.name}" for a in node.names
                    if f"{node.module}.{a.name}" in MODULES]
            targets = subs if len(subs) == len(node.names) else [node.module, *subs]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names if a.name.split(".")[0] == "compassgait"]
            if not targets:
                continue
        else:
            continue
        yield node, targets, id(node) not in in_function


GRAPH = {m: {t for _, ts, top in _imports(p) if top for t in ts if t in MODULES and t != m}
         for m, p in MODULES.items()}


def test_every_module_has_a_layer():
    missing = [m for m in MODULES if rank(m) is None]
    assert not missing, f"modules missing from docs/architecture.md's layers: {missing}"


def test_imports_follow_the_layer_order():
    bad = [(m, rank(m), t, rank(t)) for m, ts in GRAPH.items() for t in ts
           if rank(t) is not None and rank(m) is not None and rank(t) > rank(m)]
    assert not bad, f"imports from a higher layer (module, layer, imported, layer): {bad}"


def cycles(graph: dict) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index, low, stack, on, sccs = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return sccs


def test_no_import_cycle():
    assert not cycles(GRAPH), f"import cycles: {cycles(GRAPH)}"


def _lazy_ok(module: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in LAZY_OK)


def test_no_function_local_package_imports_outside_the_cli():
    bad = [f"{m}:{node.lineno}" for m, p in MODULES.items() if not _lazy_ok(m)
           for node, _, top in _imports(p) if not top]
    assert not bad, f"function-local compassgait imports (move them to module level): {bad}"


def test_no_private_name_crosses_a_module():
    bad = []
    for m, p in MODULES.items():
        for node, _, _ in _imports(p):
            if isinstance(node, ast.ImportFrom):
                bad += [f"{m}: {node.module}.{a.name}" for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
    assert not bad, f"private names imported from another module: {bad}"


def test_the_checks_can_fail():
    """The checks on made-up inputs: each must catch its defect."""
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    assert rank("compassgait.step") < rank("compassgait.mdp.table")  # an upward import
    assert rank("compassgait.no_such_module") is None
    assert rank("compassgait.mdp.chain") == rank("compassgait.mdp.costs")  # most specific
    assert not _lazy_ok("compassgait.commandsx") and _lazy_ok("compassgait.commands.walk")
