"""The package's import graph, built from the source with `ast`: one direction, no cycles,
no private names across modules, function-local imports only with a reason.

Layers, lowest first (a module may import its own layer and the layers below it):

    core -> integrators, effects -> methods -> analysis -> study, scenes, plotting -> cli

`guard`, `progress`, `compilation_cache` and `float64` are utilities that any layer may import;
they import only each other. The package's `__init__` (the lazy top-level names) sits above
`cli`: it may import anything, and nothing may import from it but its `__version__`.

Every import statement counts, the function-local ones included: an import hidden in a
function body is still a dependency. Run this file as a script for the counts
(`python tests/test_layers.py`).
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

PACKAGE = "tumbler_ode"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

UTILITIES = frozenset({"guard", "progress", "compilation_cache", "float64"})
LAYER = {
    "core": 0,
    "integrators": 1,
    "effects": 1,
    "methods": 2,
    "analysis": 3,
    "study": 4,
    "scenes": 4,
    "plotting": 4,
    "cli": 5,
    "__init__": 6,
}
# Top-level names anyone may import from the package itself.
PACKAGE_PUBLIC = frozenset({"__version__"})
# A function-local import needs a comment, on its line or on the line above, that says why it
# is deferred; the reason must name one of these (an optional or heavy dependency, or the
# start-up cost that the command line's `--help` must not pay).
LOCAL_IMPORT_REASONS = ("optional", "heavy", "lazy", "--help", "start-up", "startup")


@dataclass(frozen=True)
class Import:
    source: str  # importing module, dotted
    target: str  # imported module, dotted (a submodule where the name is one)
    names: tuple[str, ...]  # names taken with `from X import ...` ("" for `import X`)
    line: int
    local: bool  # inside a function body
    reason: str  # the comment beside it ("" if none)
    attribute: bool = False  # `mod._name` on an imported module, not an import statement


@dataclass
class Graph:
    modules: dict[str, Path] = field(default_factory=dict)
    imports: list[Import] = field(default_factory=list)


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_package(name: str, modules: dict[str, Path]) -> bool:
    return modules[name].name == "__init__.py"


def _resolve(node: ast.ImportFrom, source: str, modules: dict[str, Path]) -> str:
    if node.level == 0:
        return node.module or ""
    base = source.split(".")
    if not _is_package(source, modules):
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _comment(lines: list[str], lineno: int, end: int) -> str:
    """The comment on the import's lines or on the comment lines just above it; a block of
    consecutive imports shares the comment above its first line."""
    out = []
    for text in lines[lineno - 1 : end]:
        if "#" in text:
            out.append(text.split("#", 1)[1].strip())
    k = lineno - 2
    while k >= 0:
        s = lines[k].strip()
        if s.startswith("#"):
            out.append(s.lstrip("#").strip())
        elif not (s.startswith(("import ", "from ")) or s == ""):
            break
        elif s == "" and not (k > 0 and lines[k - 1].strip().startswith(("import ", "from "))):
            break
        k -= 1
    return " ".join(out)


class _Visitor(ast.NodeVisitor):
    def __init__(self, source: str, lines: list[str], graph: Graph) -> None:
        self.source, self.lines, self.graph = source, lines, graph
        self.depth = 0
        # names bound to a module of the package (`from X import mod as m`, `import X.mod`)
        self.aliases: dict[str, str] = {}

    def _function(self, node: ast.AST) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def _add(self, node: ast.stmt, target: str, names: tuple[str, ...]) -> None:
        end = node.end_lineno or node.lineno
        self.graph.imports.append(Import(
            self.source, target, names, node.lineno, self.depth > 0,
            _comment(self.lines, node.lineno, end)))

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(node, alias.name, ("",))
            if alias.asname and alias.name in self.graph.modules:
                self.aliases[alias.asname] = alias.name
            elif alias.name in self.graph.modules:
                self.aliases[alias.name] = alias.name

    def visit_Attribute(self, node: ast.Attribute) -> None:
        """`mod._name` on a module of the package counts as `from mod import _name`."""
        dotted = []
        value: ast.expr = node
        while isinstance(value, ast.Attribute):
            dotted.append(value.attr)
            value = value.value
        if isinstance(value, ast.Name):
            chain = [value.id, *reversed(dotted)]
            for k in range(len(chain) - 1, 0, -1):
                head = ".".join(chain[:k])
                target = self.aliases.get(head)
                if target is not None:
                    name = chain[k]
                    if name.startswith("_") and not name.startswith("__"):
                        self.graph.imports.append(Import(
                            self.source, target, (name,), node.lineno, self.depth > 0,
                            "", attribute=True))
                    break
        self.generic_visit(node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        target = _resolve(node, self.source, self.graph.modules)
        if target != PACKAGE and not target.startswith(PACKAGE + "."):
            self._add(node, target, tuple(a.name for a in node.names))
            return
        # `from pkg import submodule` is an import of the submodule; names are split so
        # that each edge points at the module that defines them.
        plain = []
        for alias in node.names:
            sub = f"{target}.{alias.name}"
            if sub in self.graph.modules:
                self._add(node, sub, ("",))
                self.aliases[alias.asname or alias.name] = sub
            else:
                plain.append(alias.name)
        if plain:
            self._add(node, target, tuple(plain))


def build(root: Path = ROOT) -> Graph:
    graph = Graph()
    for path in sorted(root.rglob("*.py")):
        graph.modules[module_name(path, root)] = path
    for name, path in graph.modules.items():
        text = path.read_text()
        _Visitor(name, text.splitlines(), graph).visit(ast.parse(text, str(path)))
    return graph


def internal(graph: Graph) -> list[Import]:
    return [i for i in graph.imports if i.target in graph.modules and i.target != i.source]


def group(module: str) -> str:
    """The layer key of a module: its subpackage, a top-level module name, or `__init__`."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def cycles(graph: Graph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    edges: dict[str, set[str]] = {m: set() for m in graph.modules}
    for imp in internal(graph):
        # The package `__init__` runs before any submodule, but a submodule that imports the
        # package's public names is a real edge; an edge *into* a parent package from its own
        # submodule only exists where names are taken from it.
        edges[imp.source].add(imp.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                strong(w)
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
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(edges)))
    for v in edges:
        if v not in index:
            strong(v)
    return sorted(out)


def upward(graph: Graph) -> list[Import]:
    """Imports from a module to one of a higher layer (utilities: only other utilities)."""
    bad = []
    for imp in internal(graph):
        src, dst = group(imp.source), group(imp.target)
        if dst == "__init__" and set(imp.names) <= PACKAGE_PUBLIC:
            continue
        if src in UTILITIES:
            if dst not in UTILITIES:
                bad.append(imp)
        elif dst in UTILITIES:
            continue
        elif LAYER[dst] > LAYER[src]:
            bad.append(imp)
    return bad


def private(graph: Graph) -> list[tuple[Import, str]]:
    """`from X import _name` where X is another module of the package."""
    bad = []
    for imp in internal(graph):
        for name in imp.names:
            if name.startswith("_") and not (name.startswith("__") and name.endswith("__")):
                bad.append((imp, name))
    return bad


def local_imports(graph: Graph) -> list[Import]:
    return [i for i in graph.imports if i.local and not i.attribute]


def unexplained_local(graph: Graph) -> list[Import]:
    return [i for i in local_imports(graph)
            if not any(r in i.reason.lower() for r in LOCAL_IMPORT_REASONS)]


def _where(imp: Import) -> str:
    return f"{imp.source}:{imp.line} -> {imp.target}"


@pytest.fixture(scope="module")
def graph() -> Graph:
    return build()


def test_graph_sees_every_kind_of_import(tmp_path: Path) -> None:
    """The walk finds relative, function-local and `from pkg import submodule` imports, a
    cycle, an upward import, a private cross import and an unexplained local import."""
    pkg = tmp_path / PACKAGE
    for sub in ("core", "analysis", "cli"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("__version__ = '0'\n")
    (pkg / "guard.py").write_text("")
    (pkg / "core" / "a.py").write_text(
        "def f():\n    from ..analysis import b\n    return b\n")
    (pkg / "analysis" / "b.py").write_text(
        "from tumbler_ode.core.a import _hidden\nfrom . import c\nfrom tumbler_ode import guard\n")
    (pkg / "analysis" / "c.py").write_text(
        "from tumbler_ode.core import a\n"
        "def g():\n    # lazy: matplotlib is an optional heavy dependency\n"
        "    import matplotlib\n    return matplotlib\n")
    (pkg / "cli" / "d.py").write_text(
        "from tumbler_ode import __version__\nfrom tumbler_ode.analysis import c as cc\n"
        "x = cc._inner + cc.public\n")
    g = build(pkg)
    assert cycles(g) == [["tumbler_ode.analysis.b", "tumbler_ode.analysis.c",
                          "tumbler_ode.core.a"]]
    assert [_where(i) for i in upward(g)] == [
        "tumbler_ode.core.a:2 -> tumbler_ode.analysis.b"]
    assert [(i.source, n) for i, n in private(g)] == [
        ("tumbler_ode.analysis.b", "_hidden"), ("tumbler_ode.cli.d", "_inner")]
    assert len(local_imports(g)) == 2
    assert [_where(i) for i in unexplained_local(g)] == [
        "tumbler_ode.core.a:2 -> tumbler_ode.analysis.b"]


def test_every_module_has_a_layer(graph: Graph) -> None:
    unknown = sorted({group(m) for m in graph.modules} - set(LAYER) - UTILITIES)
    assert not unknown, f"modules outside every layer (add them to LAYER): {unknown}"


def test_no_import_cycles(graph: Graph) -> None:
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_imports_go_one_way(graph: Graph) -> None:
    bad = upward(graph)
    assert not bad, "imports from a lower layer to a higher one:\n" + "\n".join(
        _where(i) for i in bad)


def test_no_private_names_across_modules(graph: Graph) -> None:
    bad = private(graph)
    assert not bad, "private names imported from another module:\n" + "\n".join(
        f"{_where(i)}: {n}" for i, n in bad)


def test_function_local_imports_say_why(graph: Graph) -> None:
    bad = unexplained_local(graph)
    assert not bad, (
        f"function-local imports without a reason comment (one of {LOCAL_IMPORT_REASONS}), "
        "move them to the top of the module or say why they are deferred:\n"
        + "\n".join(_where(i) for i in bad))


def _summary(graph: Graph) -> str:
    loc = local_imports(graph)
    lines = [
        f"modules {len(graph.modules)}, internal imports {len(internal(graph))}",
        f"cycles {len(cycles(graph))}: {cycles(graph)}",
        f"upward imports {len(upward(graph))}",
        *("  " + _where(i) for i in upward(graph)),
        f"private cross imports {len(private(graph))}",
        *(f"  {_where(i)}: {n}" for i, n in private(graph)),
        f"function-local imports {len(loc)}, without a reason {len(unexplained_local(graph))}",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    print(_summary(build()))
