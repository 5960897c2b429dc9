"""The page in headless Chromium against the contract stub (tests/service/stub_api.py): fast, no simulator.

What a pilot sees and does: the status bar, a dry-run tune with its live view and result, the event stream cut
mid-run (the page reconnects and catches up), a reload mid-run (the page re-attaches), Stop from the keyboard,
the Start button refused with its reason while a run goes, a restore with its confirmation (Cancel first).
The same page against the real service and the simulator: tests/service/test_browser.py.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest

from tests.service import stub_api
from tests.service.browser import chromium_page, require_browser, restore_backup, start_tune, wait_progress, wait_result


def stub_golden_kp() -> float:
    """IPD_YAW_KP as the golden report the stub serves has it written."""
    report = json.loads(stub_api.GOLDEN.read_text())
    return float(report["params_planned"]["IPD_YAW_KP"])


pytestmark = pytest.mark.integration  # starts a browser process


@pytest.fixture
def stub() -> Iterator[stub_api.StubServer]:
    require_browser()
    # 10 s: the checks made while the first run goes must see it going on a loaded machine (load 20 on 2 cores
    # ended a 3 s run before them)
    server = stub_api.start(run_s=10.0)
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()


def test_page_against_stub(stub: stub_api.StubServer, request: pytest.FixtureRequest) -> None:
    with chromium_page(stub.url, request.node.name) as page:
        page.wait("the status bar", lambda: "link up" in page.text("st-link"))
        assert "MANUAL" in page.text("st-mode") and "ATTITUDE 199.8 Hz" in page.text("st-rate")
        assert page.text("st-armed") == "ARMED" and page.by_id("start-button").is_enabled()
        page.shot("idle")

        run_id = start_tune(page, "yaw", dry_run=True, verify=False)
        wait_progress(page)
        # While it runs: Start is refused with the reason, Stop is there; X_m in the display unit the event names
        assert not page.by_id("start-button").is_enabled()
        assert "a run is going" in page.text("start-reason")
        assert page.by_id("stop-button").is_enabled() and "13.8°" in page.text("pg-xm")
        page.shot("running")
        stub.drop_streams.set()  # the next batch closes the stream: EventSource reconnects, the page catches up
        verdict = wait_result(page, run_id, timeout_s=40)
        assert verdict.startswith("Dry run"), verdict
        page.wait("Stop gone with the run", lambda: not page.visible("stop-button"))
        assert "linear model" in page.text("result-model")
        assert "Stable by condition (23)" in page.text("result-stability")
        # before (from the run's backup file) → new (written) → read back
        # the new KP is the golden report's that the stub serves (tests/unit/golden/yaw-falcon-verify.json)
        kp = f"{stub_golden_kp():.4g}"
        page.wait("the values before", lambda: f"IPD_YAW_KP 0.5 {kp} {kp}" in page.text("result-params"))
        page.wait("the run's plot", lambda: page.by_id("result-png").get_attribute("naturalWidth") == "64")
        page.shot("result")
        page.wait("downloads in the history", lambda: {a.text for a in page.css("td.downloads a")} >=
                  {"JSON", "PNG", "PARM"})

        stub.service.run_s = 60.0
        second = start_tune(page, "depth", dry_run=True, verify=False)
        wait_progress(page)
        page.driver.refresh()  # a reload mid-run re-attaches to the run /api/status names
        page.wait("re-attached", lambda: page.visible("live-panel") and page.text("live-id") == second)
        wait_progress(page)
        page.shot("reloaded-mid-run")
        from selenium.webdriver.common.keys import Keys

        page.css("body")[0].send_keys(Keys.ESCAPE)  # Stop from the keyboard
        assert "Stopped" in wait_result(page, second, timeout_s=10)
        page.shot("stopped")

        message = restore_backup(page)
        assert message.startswith("Restored 0000/backup-falcon-yaw-"), message
        assert stub.service.restored == [f"0000/{stub_api.BACKUP_NAME}"]  # one restore: the Cancel sent nothing
        page.shot("restored")
        assert page.severe_console_errors() == []


def test_refusals_are_shown(stub: stub_api.StubServer, request: pytest.FixtureRequest) -> None:
    """Start is off with the reason while the link is down; a refused start shows the service's reason (here
    the 409 of a run started elsewhere), and the page then follows that run."""
    with chromium_page(stub.url, request.node.name) as page:
        page.wait("Start enabled", lambda: page.by_id("start-button").is_enabled())
        stub.service.connected = False
        page.wait("Start off: link down", lambda: not page.by_id("start-button").is_enabled() and
                  "link is down (no heartbeat for 12 s)" in page.text("start-reason"))
        assert page.text("st-link").startswith("link DOWN") and "reconnects 1" in page.text("st-link")
        page.shot("link-down")
        stub.service.connected = True
        page.wait("Start enabled", lambda: page.by_id("start-button").is_enabled())
        stub.service.run_s = 30.0
        code, _ = stub.service.start({"axis": "yaw", "options": {}})  # another browser starts a run
        assert code == 202
        page.by_id("start-button").click()  # before the page's next status poll disables it
        page.wait("the refusal or the re-attach", lambda: page.text("start-error") or page.text("live-id"))
        if page.text("start-error"):
            assert "HTTP 409" in page.text("start-error")
        page.wait("re-attached to the other browser's run", lambda: page.text("live-id") == "0001")
        page.shot("attached-to-other-run")
        page.by_id("stop-button").click()
        assert "Stopped" in wait_result(page, "0001", timeout_s=10)
        assert page.severe_console_errors() == []
