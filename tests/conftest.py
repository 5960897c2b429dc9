"""Suite-wide: the shipped simulator fixture (registered once) and the ``integration`` marker, given by fixture use.

A test is an integration test when it starts the bundled simulator as a process (through the one simulator
fixture, ``selfosc_sim``, directly or through a fixture built on it) or lives under ``tests/integration``;
``-m "not integration"`` is then the fast in-process run. New tests get the marker by what they use, nothing
to remember.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import sim.pytest_plugin

#: The name of the package's pytest11 entry point (pyproject.toml), which registers sim.pytest_plugin.
PLUGIN_NAME = "selfosc_sim"
#: The fixtures that start the simulator process (sim/pytest_plugin.py); every simulator fixture builds on them.
SIM_FIXTURES = frozenset({"selfosc_sim", "selfosc_sim_module"})
INTEGRATION_DIR = Path(__file__).parent / "integration"

# One BLAS thread in the processes the run starts: xdist's workers (started after this file is read) and the
# simulator and CLI processes the tests start inherit the environment. The suite's matrices are tiny and three
# workers already share two cores: OpenBLAS's own threads only spin against them. Measured on this 2-core
# machine: the FALCON yaw ArduSub dry run (tests/unit/test_report_golden.py) 19.2 s with the default threads,
# 13.2 s with one (L-BFGS-B's setulb in design.ardusub_search.nearest_cascade: 2.3 ms a call, 0.1 ms with one).
# The results are the same (the goldens pass either way). setdefault: a developer's own setting stands.
for _blas_threads in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_blas_threads, "1")


def pytest_configure(config: pytest.Config) -> None:
    # The package's pytest11 entry point registers the plugin where the package is installed; a checkout run
    # without it (PYTHONPATH=.) gets it here. Never both: pluggy refuses a module registered twice.
    manager = config.pluginmanager
    if manager.get_plugin(PLUGIN_NAME) is None and not manager.is_registered(sim.pytest_plugin):
        manager.register(sim.pytest_plugin, PLUGIN_NAME)


def starts_the_simulator(item: pytest.Item) -> bool:
    """Whether ``item`` is an integration test: it lives in tests/integration, or its fixture closure (the
    fixtures it uses, and theirs) starts the simulator process."""
    if INTEGRATION_DIR in Path(item.path).parents:
        return True
    used = set(getattr(item, "fixturenames", ()))
    return bool(used & SIM_FIXTURES)


#: The default per-test budget (pyproject.toml [tool.pytest.ini_options] timeout); a test that declares a larger
#: one is known to be long.
DEFAULT_TIMEOUT_S = 120.0


def declared_timeout_s(item: pytest.Item) -> float:
    """The test's own ``@pytest.mark.timeout(S)`` (the closest one), else the default budget."""
    mark = item.get_closest_marker("timeout")
    if mark is not None and mark.args and isinstance(mark.args[0], (int, float)):
        return float(mark.args[0])
    return DEFAULT_TIMEOUT_S


def long_modules_first(items: list[pytest.Item]) -> None:
    """Reorder ``items`` in place: whole modules holding a test that declares a budget beyond the default first
    (longest first), every other module after them, each in collection order.

    With ``-n 3`` (pytest-xdist's load scheduling hands out tests in this order) one such test, started late,
    was the suite's tail: the recorded-run fit tests alone take minutes on a loaded 2-core machine, so started
    last they ran on one worker while the others idled. Modules stay whole so a module-scoped fixture is still
    built once; the order is the same on every worker (xdist requires it)."""
    longest: dict[str, float] = {}
    for item in items:
        module = item.nodeid.split("::", 1)[0]
        longest[module] = max(longest.get(module, 0.0), declared_timeout_s(item))
    first_seen = {m: i for i, m in enumerate(dict.fromkeys(item.nodeid.split("::", 1)[0] for item in items))}

    def key(item: pytest.Item) -> tuple[float, int]:
        module = item.nodeid.split("::", 1)[0]
        budget = longest[module]
        return (-budget if budget > DEFAULT_TIMEOUT_S else 0.0, first_seen[module])

    items.sort(key=key)  # stable: collection order within a module


@pytest.hookimpl(tryfirst=True)  # before -m deselects by marker
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if starts_the_simulator(item):
            item.add_marker(pytest.mark.integration)
    long_modules_first(items)
