"""The import graph between the top-level packages of ``pipeline/`` and ``exporters/``.

Every module is parsed with `ast` (nothing is imported); module-level, function-level and
``TYPE_CHECKING`` imports all count, relative imports are resolved. A node is ``exporters`` or
``pipeline.<first part>`` (``pipeline.runner``, ``pipeline.config`` …); an edge ``a -> b  n``
says that ``n`` distinct (module of a, module of b) pairs exist. Torch is shown as a node too.

    python tools/import_graph.py [ROOT]        # ROOT: a checkout (default: this repository)

`tests/test_layers.py` checks these edges against the layers; this script only prints them, so
two checkouts can be compared (``diff <(python tools/import_graph.py A) <(... B)``).
"""

from __future__ import annotations

import ast
import sys
from collections import Counter
from pathlib import Path

SOURCES = ("pipeline", "exporters")


def modules(root: Path) -> dict[str, Path]:
    """Dotted module name → file, for every ``.py`` under `SOURCES`."""
    out = {}
    for top in SOURCES:
        for path in sorted((root / top).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ours (and ``torch``) that module ``name`` imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
                module = ".".join(base[: len(base) - node.level + 1] + ([module] if module else []))
            targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in known else module for a in node.names]
        else:
            continue
        found |= {t for t in targets if t.split(".")[0] in (*SOURCES, "torch")}
    return found


def package(module: str) -> str:
    """The graph node of a module: ``exporters``, ``torch`` or ``pipeline.<first part>``."""
    parts = module.split(".")
    return parts[0] if parts[0] != "pipeline" or len(parts) == 1 else ".".join(parts[:2])


def edges(root: Path) -> Counter:
    """(package, package) → distinct module pairs, without a package's imports of itself."""
    files = modules(root)
    pairs = {(name, target) for name, path in files.items() for target in imports(name, path, set(files))}
    return Counter((package(a), package(b)) for a, b in pairs if package(a) != package(b))


def main(argv: list[str]) -> int:
    root = Path(argv[0]) if argv else Path(__file__).resolve().parents[1]
    graph = edges(root)
    for (a, b), n in sorted(graph.items()):
        print(f"{a} -> {b}  {n}")
    nodes = {p for edge in graph for p in edge}
    print(f"{len(nodes)} packages, {len(graph)} edges, {sum(graph.values())} module pairs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
