"""Module boundaries of docs/contracts.md and design.md, checked by parsing imports (no execution)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# ident/ and design/ are pure: numerics in, result objects out.
PURE_ALLOWED = {"numpy", "scipy", "pydantic", "math", "cmath", "dataclasses", "typing", "enum",
                "functools", "itertools", "collections", "__future__", "selfosc_mav"}
PURE_FORBIDDEN_SELF = {"selfosc_mav.link", "selfosc_mav.experiment", "selfosc_mav.tune",
                       "selfosc_mav.cli", "selfosc_mav.report"}


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import: resolve against the file's package
                package = path.relative_to(ROOT).with_suffix("").parts[:-node.level]
                base = ".".join(package)
                names.append(f"{base}.{node.module}" if node.module else base)
            elif node.module:
                names.append(node.module)
    return names


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def test_sim_never_imports_the_companion() -> None:
    offenders = [(f.name, n) for f in _files("sim") for n in _imports(f) if n.split(".")[0] == "selfosc_mav"]
    assert offenders == []


def test_pymavlink_only_inside_link() -> None:
    offenders = [
        str(f.relative_to(ROOT))
        for f in _files("selfosc_mav")
        if "link" not in f.relative_to(ROOT).parts and any(n.startswith("pymavlink") for n in _imports(f))
    ]
    assert offenders == []


@pytest.mark.parametrize("package", ["selfosc_mav/ident", "selfosc_mav/design"])
def test_pure_packages_import_only_numerics(package: str) -> None:
    bad: list[tuple[str, str]] = []
    for f in _files(package):
        for name in _imports(f):
            top = name.split(".")[0]
            if top not in PURE_ALLOWED or any(name.startswith(p) for p in PURE_FORBIDDEN_SELF):
                bad.append((f.name, name))
    assert bad == []
