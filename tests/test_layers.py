"""The layering of ``ssr/`` and ``analysis/`` (docs/architecture.md): read every import with ast, the
ones inside functions included, and fail when a lower layer imports a higher one."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import REPO

# package -> the project packages its modules may import (itself always). Entry points (ssr/*.py)
# and ssr/bench/ sit on top and may import anything.
ALLOWED = {
    "ssr.core": set(),
    "ssr.world": {"ssr.core"},
    "ssr.records": {"ssr.core"},
    "ssr.methods": {"ssr.core", "ssr.world", "ssr.records"},
    "ssr.harness": {"ssr.core", "ssr.world", "ssr.records", "ssr.methods"},
    "ssr.viz": {"ssr.core", "ssr.records"},
    "analysis": {"ssr.core", "ssr.records"},
}
PROJECT = ("ssr", "analysis", "baselines")
THIRD_PARTY_BANNED = {"ssr.core": {"torch", "pybullet"}}   # at import time; a late import in a function is fine


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, here: str | None = None) -> set[str]:
    """Every module ``path`` (module ``here``) imports, absolute (``from . import x`` resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    here = here or module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # from ssr import harness -> ssr.harness
    return out


def top_level_imports(path: Path) -> set[str]:
    """The modules imported when ``path`` is imported (not those imported late, inside functions)."""
    out, todo = set(), list(ast.parse(path.read_text(), str(path)).body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level:
            out.add(node.module or "")
        elif isinstance(node, (ast.If, ast.Try)):
            todo.extend(node.body + node.orelse + getattr(node, "finalbody", []) +
                        [b for h in getattr(node, "handlers", []) for b in h.body])
    return out


def layer_of(module: str) -> str | None:
    for layer in sorted(ALLOWED, key=len, reverse=True):
        if module == layer or module.startswith(layer + "."):
            return layer
    return None


def project_files() -> list[Path]:
    return sorted(p for pkg in ("ssr", "analysis") for p in (REPO / pkg).rglob("*.py"))


@pytest.mark.parametrize("path", project_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_no_module_imports_a_higher_layer(path):
    layer = layer_of(module_name(path))
    if layer is None:
        return  # entry points and benchmarks
    allowed = ALLOWED[layer] | {layer}
    bad = sorted(m for m in imports(path) if m.split(".")[0] in PROJECT and layer_of(m) not in allowed
                 and m not in ("ssr", "analysis"))
    banned = sorted(m for m in top_level_imports(path) if m.split(".")[0] in THIRD_PARTY_BANNED.get(layer, ()))
    assert not bad, f"{path.relative_to(REPO)} ({layer}) imports {bad}; {layer} may import only {sorted(allowed)}"
    assert not banned, f"{path.relative_to(REPO)} ({layer}) imports {banned}"


def test_the_layer_table_covers_every_package():
    packages = {module_name(p) for p in (REPO / "ssr").rglob("__init__.py")} - {"ssr"}
    top = {p for p in packages if p.count(".") == 1}
    assert top - set(ALLOWED) == {"ssr.bench"}, "a new ssr/ package needs a row in ALLOWED (and docs/architecture.md)"


def test_the_checker_sees_a_violation(tmp_path):
    """The checker itself: an import inside a function and a relative import are both read."""
    f = tmp_path / "probe.py"
    f.write_text("def f():\n    from ssr.harness import trial\n")
    assert "ssr.harness.trial" in imports(f, "ssr.core.probe")
    f.write_text("from ..methods import scripted\n")
    assert "ssr.methods.scripted" in imports(f, "ssr.records.probe")
    assert layer_of("ssr.methods.scripted") not in ALLOWED["ssr.records"] | {"ssr.records"}
