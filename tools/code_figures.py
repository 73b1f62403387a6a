"""Structure figures of the code: the longest functions outside tests/ and blender/,
which project subpackages each subpackage imports, and the import cycles between the
project's modules.

    .venv/bin/python tools/code_figures.py [--top 15] [--root .]

Function length = lines from the ``def`` to the function's last line (docstring and
comments included), as ``ast`` reports them.  The subpackages are the folders of
pyproject.toml ``[tool.setuptools.package-dir]`` (``rig/`` is ``prs_mocap.rig``, ...),
blender/ left out (it runs inside Blender and imports its siblings top-level).
Import cycles: strongly connected components of the graph "module A imports module
B", counting every import that can run (also those inside functions: a cycle
through a late import is still a cycle), not those under ``if TYPE_CHECKING:``
(annotations only, never executed).  Stdlib only.
"""

from __future__ import annotations

import argparse
import ast
import tomllib
from pathlib import Path

SKIP = ("prs_mocap.blender",)  # runs inside Blender: not part of the import table


def subpackages(root: Path) -> dict[str, str]:
    """{import name: folder} of the project's subpackages, from pyproject.toml."""
    cfg = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))
    dirs = cfg["tool"]["setuptools"]["package-dir"]
    return {name: folder for name, folder in dirs.items() if name not in SKIP}


def _modules(root: Path) -> dict[str, Path]:
    """{module import name: file} of every module of the subpackages."""
    out = {}
    for name, folder in subpackages(root).items():
        base = root / folder
        for p in sorted(base.rglob("*.py")) if base.is_dir() else ():
            mod = ".".join([name, *p.relative_to(base).with_suffix("").parts])
            out.setdefault(mod.removesuffix(".__init__"), p)
    return out


def owner(mod: str, names: list[str]) -> str:
    """The subpackage (longest import-name prefix) a module belongs to."""
    return max((n for n in names if mod == n or mod.startswith(n + ".")), key=len)


def longest_functions(root: Path, top: int) -> list[tuple[int, str]]:
    rows = []
    for p in sorted(root.rglob("*.py")):
        rel = p.relative_to(root)
        if rel.parts[0] in ("tests", "blender", ".venv") or rel.parts[0].startswith("."):
            continue
        tree = ast.parse(p.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                rows.append((node.end_lineno - node.lineno + 1, f"{rel}:{node.lineno} {node.name}"))
    return sorted(rows, key=lambda r: (-r[0], r[1]))[:top]


def import_graph(root: Path) -> dict[str, set[str]]:
    mods = _modules(root)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, p in mods.items():
        pkg = mod if p.name == "__init__.py" else mod.rpartition(".")[0]
        tree = ast.parse(p.read_text(encoding="utf-8"))
        typing_only = {
            id(n)
            for t in ast.walk(tree)
            if isinstance(t, ast.If)
            and getattr(t.test, "id", getattr(t.test, "attr", None)) == "TYPE_CHECKING"
            for b in t.body
            for n in ast.walk(b)
        }
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            for n in names:
                while n and n not in mods:
                    n = n.rpartition(".")[0]
                if n and n != mod:
                    graph[mod].add(n)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def import_table(graph: dict[str, set[str]], names: list[str]) -> dict[str, list[str]]:
    """{subpackage: the other subpackages its modules import}."""
    return {
        pkg: sorted(
            {owner(d, names) for m, ds in graph.items() if owner(m, names) == pkg for d in ds}
            - {pkg}
        )
        for pkg in names
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--root", default=".")
    a = ap.parse_args()
    root = Path(a.root).resolve()
    print(f"longest functions outside tests/ and blender/ (top {a.top}):")
    for n, where in longest_functions(root, a.top):
        print(f"  {n:4d}  {where}")
    graph = import_graph(root)
    folders = subpackages(root)
    print("project subpackages (by folder) each subpackage imports (the import table):")
    for pkg, deps in import_table(graph, list(folders)).items():
        print(f"  {folders[pkg]:<15} {', '.join(folders[d] for d in deps) or '-'}")
    cyc = cycles(graph)
    print(f"import cycles between project modules: {len(cyc)}")
    for c in cyc:
        print("  " + " <-> ".join(c))


if __name__ == "__main__":
    main()
