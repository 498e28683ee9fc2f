"""Dependencies point one way (services → echo_model → protocol), read from the import statements.

Why a test: a zenoh import in echo_model/ or a services import in protocol/ runs fine until someone
uses the package alone (training on a cluster without zenoh, another language binding the wire
contract), so nothing else would catch it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "protocol": {"echo_model", "services", "zenoh"},
    "echo_model": {"services", "zenoh"},
}


def imported_roots(path: Path) -> set[str]:
    """Top-level package of every import in a file, lazy (in-function) imports included."""
    roots = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_what_lies_below_it(package: str) -> None:
    bad = {str(p.relative_to(REPO)): sorted(imported_roots(p) & FORBIDDEN[package])
           for p in sorted((REPO / package).rglob("*.py"))}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_check_sees_lazy_imports(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from services.runtime import Service\n    import zenoh.ext\n")
    assert imported_roots(f) == {"services", "zenoh"}
