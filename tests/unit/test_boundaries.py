"""Module boundaries of docs/contracts.md and design.md, checked by parsing imports (no execution)."""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]

# ident/ and design/ are pure: numerics in, result objects out.
PURE_ALLOWED = {"numpy", "scipy", "pydantic", "math", "cmath", "dataclasses", "typing", "enum",
                "functools", "itertools", "collections", "__future__", "selfosc_mav"}
PURE_FORBIDDEN_SELF = {"selfosc_mav.link", "selfosc_mav.experiment", "selfosc_mav.tune",
                       "selfosc_mav.cli", "selfosc_mav.report"}


def _imports(path: Path, root: Path = ROOT) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import: resolve against the file's package
                package = path.relative_to(root).with_suffix("").parts[:-node.level]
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


# ---------------------------------------------------------------- layering inside the package (design.md)
# A module's group is its first name under selfosc_mav/ (``link`` for selfosc_mav/link/*, ``tune`` for tune.py);
# every cli*.py (and __main__) is the group ``cli``. Imports inside one's own group, and of the package root
# (``from selfosc_mav import __version__``), are always allowed. ``errors`` is allowed to every group but the
# foundations: a module may raise our errors wherever it may raise at all.


@dataclass(frozen=True)
class Layer:
    """One row: what a group of modules may import of ours (None: anything)."""

    group: str
    allowed: frozenset[str] | None
    pure: bool = False
    """Also nothing outside numerics and PURE_ALLOWED's stdlib (no I/O, no clocks, no pymavlink)."""
    pending: str = ""
    """The tree breaks this row until that change is merged: expected to fail (strictly) until then."""


FOUNDATIONS = frozenset({"axes", "enums", "errors"})


def _layer(group: str, *allowed: str, **kw: Any) -> Layer:
    return Layer(group, frozenset(allowed) | ({"errors"} if group not in FOUNDATIONS else set()), **kw)


# The table (design.md: cli -> tune -> {transaction, policy, analysis, experiment, link, ident, design, report,
# config}; report a view of results and records; ident/design/policy pure). A row with ``pending=`` is one the
# tree breaks until a change lands (a strict xfail: once it passes, the run fails until the marker goes). A group
# with no module is skipped; a module with no row fails test_every_module_has_a_row.
LAYERS: list[Layer] = [
    Layer("cli", None),
    # the web service (issue 14): an application beside the CLI, on the same pipeline; it takes the CLI's option
    # bounds (cli_options) so the page and the command line accept the same values
    _layer("service", "cli", "tune", "transaction", "restore", "backup", "analysis", "experiment", "link", "design",
           "report", "results", "config", "files", "axes", "enums"),
    _layer("tune", "transaction", "policy", "analysis", "experiment", "link", "ident", "design", "report",
           "results", "config", "axes", "enums", "files", "paramfile", "backup", "writeback", "verify"),
    # the gain-writing transaction: backup -> write -> read back -> verify -> keep the better or revert
    _layer("transaction", "link", "design", "results", "config", "files", "paramfile", "backup", "writeback",
           "verify", "experiment", "axes", "enums"),
    _layer("policy", "ident", "design", "results", "config", "axes", "enums", pure=True),
    # per-record analysis: reads records (experiment), asks the pure layers, logs
    _layer("analysis", "experiment", "ident", "design", "results", "config", "link", "axes", "enums"),
    # a view: of the results, and of the records for the plot; never link, tune or the transaction
    _layer("report", "results", "experiment", "files", "axes", "enums"),
    _layer("results", "ident", "design", "axes", "enums"),
    _layer("verify", "verify_guard", "experiment", "link", "ident", "design", "results", "config", "files", "axes",
           "enums"),
    # the guarded closed-loop step (pilot, mode, heartbeat, rate, envelope) the verification step and the depth
    # approach before an experiment share
    _layer("verify_guard", "link", "config", "axes", "enums"),
    _layer("experiment", "verify_guard", "link", "ident", "axes", "enums", "files", "config"),
    _layer("backup", "link", "design", "results", "files", "paramfile", "writeback", "axes", "enums"),
    _layer("restore", "link", "design", "backup", "writeback", "files", "paramfile", "axes", "enums"),
    _layer("writeback", "link", "results", "files", "paramfile", "axes", "enums"),
    _layer("link", "axes", "enums", "files"),
    _layer("config", "axes", "enums", "files"),
    _layer("paramfile", "files", "axes", "enums"),
    _layer("files"),
    _layer("ident", "axes", "enums", pure=True),
    _layer("design", "ident", "axes", "enums", pure=True),  # ident.actuator: the thruster map (issue 13)
    _layer("axes", pure=True),
    _layer("enums", pure=True),
    _layer("errors", pure=True),
]
LAYER_OF = {layer.group: layer for layer in LAYERS}


def _group(top: str) -> str:
    return "cli" if top.startswith("cli") or top == "__main__" else top


def _module_group(package: Path, path: Path) -> str:
    """The group of a module file in ``package`` (the selfosc_mav folder); "" for the package's __init__."""
    parts = path.relative_to(package).with_suffix("").parts
    return "" if parts == ("__init__",) else _group(parts[0])


def _imports_of_ours(package: Path, path: Path) -> list[tuple[str, str]]:
    """(full name, group) of every import of ``package`` in ``path``; ``from selfosc_mav import x`` counts as
    x's group when x is a module of the package, else as the package root ("")."""
    name = package.name
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[tuple[str, str]] = []
    for node in ast.walk(tree):
        modules: list[str] = []
        if isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = (name, *path.relative_to(package).with_suffix("").parts)[: -node.level]
                base = ".".join([*pkg, *([node.module] if node.module else [])])
            modules = [base]
            if base == name:
                modules = [f"{name}.{alias.name}" for alias in node.names]
        for module in modules:
            parts = module.split(".")
            if parts[0] != name:
                continue
            is_module = len(parts) > 1 and (
                (package / f"{parts[1]}.py").exists() or (package / parts[1] / "__init__.py").exists()
            )
            out.append((module, _group(parts[1]) if is_module else ""))
    return out


def layer_violations(package: Path, layer: Layer) -> list[str]:
    """``file: import`` for every import in ``layer``'s modules that the row does not allow."""
    bad: list[str] = []
    for path in sorted(package.rglob("*.py")):
        if _module_group(package, path) != layer.group:
            continue
        where = path.relative_to(package.parent)
        for module, group in _imports_of_ours(package, path):
            if group in ("", layer.group) or layer.allowed is None or group in layer.allowed:
                continue
            bad.append(f"{where}: {module}")
        if layer.pure:
            bad += [f"{where}: {n}" for n in _imports(path, package.parent)
                    if n.split(".")[0] not in PURE_ALLOWED and n.split(".")[0] != package.name]
    return bad


def _present(package: Path, group: str) -> bool:
    return any(_module_group(package, p) == group for p in package.rglob("*.py"))


def _row_param(layer: Layer) -> Any:
    marks = [pytest.mark.xfail(strict=True, reason=layer.pending)] if layer.pending else []
    return pytest.param(layer, id=layer.group, marks=marks)


@pytest.mark.parametrize("layer", [_row_param(layer) for layer in LAYERS])
def test_each_group_imports_only_what_its_row_allows(layer: Layer) -> None:
    package = ROOT / "selfosc_mav"
    if not _present(package, layer.group):
        pytest.skip(f"no module of group {layer.group!r} yet")
    assert layer_violations(package, layer) == []


def test_every_module_has_a_row() -> None:
    package = ROOT / "selfosc_mav"
    groups = {_module_group(package, p) for p in package.rglob("*.py")} - {""}
    assert sorted(groups - set(LAYER_OF)) == []


# Each row must be able to fail: a synthetic package where that group imports something its row forbids.
def _forbidden_for(layer: Layer) -> str | None:
    if layer.allowed is None:
        return None
    return next((g for g in ["cli", "tune", "link", "report", "experiment", "files", "axes"]
                 if g != layer.group and g not in layer.allowed), None)


@pytest.mark.parametrize("layer", [pytest.param(layer, id=layer.group) for layer in LAYERS])
def test_each_row_bites_on_a_synthetic_violation(layer: Layer, tmp_path: Path) -> None:
    target = _forbidden_for(layer)
    if target is None:
        pytest.skip(f"{layer.group} may import anything of ours")
    package = tmp_path / "selfosc_mav"
    package.mkdir()
    (package / "__init__.py").write_text("__version__ = '0'\n")
    (package / f"{target}.py").write_text("X = 1\n")
    (package / layer.group).mkdir()
    (package / layer.group / "__init__.py").write_text("")
    (package / layer.group / "ok.py").write_text(
        "import math\nfrom selfosc_mav import __version__\nfrom . import ok\n"
        + "".join(f"from selfosc_mav.{g} import X\n" for g in sorted(layer.allowed or ()) if g != target)
    )
    assert layer_violations(package, layer) == []
    (package / layer.group / "bad.py").write_text(f"from ..{target} import X\nfrom selfosc_mav import {target}\n")
    assert layer_violations(package, layer) == [f"selfosc_mav/{layer.group}/bad.py: selfosc_mav.{target}"] * 2
    if layer.pure:
        (package / layer.group / "bad.py").write_text("import time\n")
        assert layer_violations(package, layer) == [f"selfosc_mav/{layer.group}/bad.py: time"]
