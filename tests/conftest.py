"""Suite-wide: the shipped simulator fixture (registered once) and the ``integration`` marker, given by fixture use.

A test is an integration test when it starts the bundled simulator as a process (through the one simulator
fixture, ``selfosc_sim``, directly or through a fixture built on it) or lives under ``tests/integration``;
``-m "not integration"`` is then the fast in-process run. New tests get the marker by what they use, nothing
to remember.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import sim.pytest_plugin

#: The name of the package's pytest11 entry point (pyproject.toml), which registers sim.pytest_plugin.
PLUGIN_NAME = "selfosc_sim"
#: The fixtures that start the simulator process (sim/pytest_plugin.py); every simulator fixture builds on them.
SIM_FIXTURES = frozenset({"selfosc_sim", "selfosc_sim_module"})
INTEGRATION_DIR = Path(__file__).parent / "integration"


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


@pytest.hookimpl(tryfirst=True)  # before -m deselects by marker
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if starts_the_simulator(item):
            item.add_marker(pytest.mark.integration)
