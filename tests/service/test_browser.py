"""End to end in a real browser: the simulator, `selfosc-mav serve` on it, and the page in headless Chromium.

A pilot's session on the FALCON simulator (lock-step, 20× speed-up): the status bar shows the link; a dry-run
depth tune shows its live progress, survives a reload of the page and shows its result (nothing written); a
depth tune with the verification step writes, verifies and shows the parameters before → new with the run's
plot; its backup is restored through the confirmation dialog (Cancel first, which must restore nothing).
Screenshots of every state: tests/artifacts/browser/test_pilot_session_on_the_simulator/ (tests/service/
browser.py). The fast page-only variant against the contract stub: tests/service/test_browser_stub.py.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from sim.pytest_plugin import SimFactory
from tests.service.browser import chromium_page, require_browser, restore_backup, start_tune, wait_progress, wait_result
from tests.service.test_serve_sim import serve

pytestmark = pytest.mark.integration


@pytest.fixture
def service(selfosc_sim: SimFactory, tmp_path: Path) -> Iterator[str]:
    """The simulator and `selfosc-mav serve --http 127.0.0.1:0` on it (started and stopped by PID as in
    tests/service/test_serve_sim.py); yields the page's URL, read from the service's "serving on" line."""
    require_browser()  # skip before anything starts when there is no browser
    sim = selfosc_sim("--profile", "falcon", lockstep=True, speedup=20, params_file=True)
    log = tmp_path / "serve.log"
    print(f"service log: {log}")
    with serve(f"udpout:{sim.address}", tmp_path / "runs", "falcon", log) as served:
        yield served.url


@pytest.mark.timeout(900)  # a depth tune is ~4 min of vehicle time; at load 20 on 2 cores the 20x sim runs ~1x
def test_pilot_session_on_the_simulator(service: str, request: pytest.FixtureRequest) -> None:
    with chromium_page(service, request.node.name) as page:
        page.wait("the link up", lambda: "link up" in page.text("st-link"), timeout_s=30)
        page.wait("the depth shown", lambda: page.text("st-depth") != "depth —")
        page.shot("idle")

        # depth, not the shorter yaw: a yaw run leaves FALCON's depth unheld (it drifted to 58 m), and the depth
        # run after it then spent its progress wait in the ALT_HOLD approach
        dry = start_tune(page, "depth", dry_run=True, verify=False)
        wait_progress(page, timeout_s=180)  # the depth approach (ALT_HOLD) comes first; slow at load 20
        assert not page.by_id("start-button").is_enabled() and "a run is going" in page.text("start-reason")
        page.shot("dry-run-running")
        page.driver.refresh()  # a reload mid-run: the page finds the run again from /api/status, replay and all
        page.wait("re-attached after the reload", lambda: page.visible("live-panel") and page.text("live-id") == dry)
        wait_progress(page, timeout_s=180)  # the depth approach (ALT_HOLD) comes first; slow at load 20
        verdict = wait_result(page, dry, timeout_s=240)
        assert verdict.startswith("Dry run"), verdict
        assert "Stable by condition" in page.text("result-stability")
        page.shot("dry-run-result")

        real = start_tune(page, "depth", dry_run=False, verify=True)
        wait_progress(page, timeout_s=180)  # the depth approach (ALT_HOLD) comes first; slow at load 20
        page.shot("verify-run-running")
        verdict = wait_result(page, real, timeout_s=480)
        assert verdict.startswith(("New gains written", "The new gains missed")), verdict
        params = page.text("result-params")
        assert params.startswith("Parameters written (before → new)"), params
        page.wait("the run's plot", lambda: int(page.by_id("result-png").get_attribute("naturalWidth") or 0) > 100)
        assert "NISE" in page.text("result-verification")
        page.shot("verify-run-result")
        backup = re.search(r"Backup of the previous values: (\S+\.parm)", params)
        assert backup, params
        page.wait("downloads in the history", lambda: {"JSON", "PNG", "PARM"} <= {a.text for a in
                                                                                 page.css("td.downloads a")})

        message = restore_backup(page, backup.group(1))
        assert message.startswith("Restored ") and backup.group(1) in message, message
        page.shot("restored")
        assert page.severe_console_errors() == []
