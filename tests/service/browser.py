"""Debian's headless Chromium through selenium, for the page's browser tests (tests/service/test_browser*.py).

``make setup`` installs ``chromium`` and ``chromium-driver`` (apt-get, as root) and selenium (the ``dev`` extra);
nothing is downloaded at run time: the driver is started from its path, so Selenium Manager never runs. A test
calls :func:`require_browser` first, which skips it with the reason when one of the three is missing.

Screenshots go to ``tests/artifacts/browser/<test name>/NN-<state>.png`` (git-ignored; the folder is printed,
so ``pytest -s`` or the ``-ra`` summary shows where they are). ``SELFOSC_ARTIFACTS`` moves the root.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("SELFOSC_ARTIFACTS", ROOT / "tests" / "artifacts")) / "browser"
CHROMIUM_NAMES = ("chromium", "chromium-browser")
DRIVER_NAMES = ("chromedriver", "chromium-driver")


def _which(names: tuple[str, ...]) -> str | None:
    return next((path for name in names if (path := shutil.which(name))), None)


def require_browser() -> tuple[str, str]:
    """The paths of chromium and chromedriver; skips the test (with what to install) when one is missing."""
    pytest.importorskip("selenium", reason="selenium is not installed: run `make setup` (pip extra 'dev')")
    chromium, driver = _which(CHROMIUM_NAMES), _which(DRIVER_NAMES)
    if chromium is None or driver is None:
        missing = " and ".join(n for n, p in (("chromium", chromium), ("chromium-driver", driver)) if p is None)
        pytest.skip(f"{missing} not found: `make setup` as root installs them (apt-get install chromium "
                    "chromium-driver)")
    return chromium, driver


class Page:
    """A headless Chromium on one page, with waits and numbered screenshots."""

    def __init__(self, driver: Any, shots: Path) -> None:
        self.driver = driver
        self.shots = shots
        self.count = 0

    def by_id(self, element_id: str) -> Any:
        from selenium.webdriver.common.by import By

        return self.driver.find_element(By.ID, element_id)

    def css(self, selector: str) -> list[Any]:
        from selenium.webdriver.common.by import By

        return list(self.driver.find_elements(By.CSS_SELECTOR, selector))

    def text(self, element_id: str) -> str:
        return str(self.by_id(element_id).text)

    def visible(self, element_id: str) -> bool:
        return bool(self.by_id(element_id).is_displayed())

    def wait(self, what: str, check: Callable[[], object], timeout_s: float = 20.0) -> Any:
        """Poll ``check`` until it returns something truthy; fail with ``what`` and a screenshot otherwise."""
        deadline = time.monotonic() + timeout_s
        last_error: Exception | None = None
        while time.monotonic() < deadline:
            try:
                value = check()
                if value:
                    return value
            except Exception as exc:  # an element not there yet, a stale one: poll again
                last_error = exc
            time.sleep(0.1)
        shot = self.shot(f"timeout-{what.replace(' ', '-')[:40]}")
        pytest.fail(f"waited {timeout_s:g} s for {what} (last error: {last_error!r}); screenshot {shot}")

    def inked(self, canvas_id: str, rgb: tuple[int, int, int], tolerance: int = 40) -> int:
        """How many pixels of the canvas are near the colour ``rgb`` (a drawn line, not an empty plot)."""
        script = """const [id, r, g, b, tol] = arguments; const c = document.getElementById(id);
            const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data; let n = 0;
            for (let i = 0; i < d.length; i += 4) {
              if (Math.abs(d[i] - r) < tol && Math.abs(d[i + 1] - g) < tol && Math.abs(d[i + 2] - b) < tol) n++;
            }
            return n;"""
        return int(self.driver.execute_script(script, canvas_id, *rgb, tolerance))

    def shot(self, name: str) -> Path:
        self.count += 1
        path = self.shots / f"{self.count:02d}-{name}.png"
        height = int(self.driver.execute_script("return document.documentElement.scrollHeight"))
        self.driver.set_window_size(1200, max(900, min(height + 120, 6000)))  # the whole page in one shot
        self.driver.save_screenshot(str(path))
        return path

    def severe_console_errors(self) -> list[str]:
        """The page's JavaScript errors (console level SEVERE) since the last call. HTTP answers other than 2xx
        are left out: the tests provoke refusals (409, 4xx) and cut the event stream on purpose."""
        entries = self.driver.get_log("browser")
        return [e["message"] for e in entries
                if e.get("level") == "SEVERE" and "Failed to load resource" not in e["message"]]


@contextmanager
def chromium_page(url: str, test_name: str) -> Iterator[Page]:
    """A headless Chromium on ``url``; screenshots under ARTIFACTS/<test_name>; quit at exit."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, driver_path = require_browser()
    shots = ARTIFACTS / test_name
    shutil.rmtree(shots, ignore_errors=True)
    shots.mkdir(parents=True)
    print(f"screenshots: {shots}")
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1200,1800", "--no-first-run", "--disable-extensions"):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
    try:
        driver.set_page_load_timeout(20)
        driver.get(url)
        yield Page(driver, shots)
    finally:
        driver.quit()


# -- what a pilot does on the page (shared by the stub test and the end-to-end one) --------------------------


def set_checkbox(page: Page, element_id: str, on: bool) -> None:
    box = page.by_id(element_id)
    if bool(box.is_selected()) != on:
        box.click()


def start_tune(page: Page, axis: str, *, dry_run: bool, verify: bool, arm: bool = True) -> str:
    """Fill the Tune panel, press Start, wait until the live view shows the new run; returns its id."""
    page.css(f'input[name="axis"][value="{axis}"]')[0].click()
    set_checkbox(page, "opt-dry-run", dry_run)
    set_checkbox(page, "opt-verify", verify)
    set_checkbox(page, "opt-arm", arm)
    page.wait("Start enabled", lambda: page.by_id("start-button").is_enabled())
    before = page.text("live-id") if page.visible("live-panel") else ""
    page.by_id("start-button").click()
    page.wait("the live view of the new run", lambda: page.visible("live-panel") and page.text("live-id") not in
              ("", before))
    return page.text("live-id")


#: The colours of the live plot's lines (static/app.js): the measurement x and the relay command u.
X_BLUE, U_ORANGE = (0x0B, 0x63, 0xC5), (0xD9, 0x48, 0x0F)


def wait_progress(page: Page, timeout_s: float = 30.0) -> None:
    """Until a cycle is counted, the oscillation amplitude is shown, and the live plot has both of its lines."""
    page.wait("relay cycles", lambda: page.text("pg-cycles") not in ("", "—", "0") and page.text("pg-xm") != "—",
              timeout_s)
    page.wait("the live plot's x and u", lambda: page.inked("live-plot", X_BLUE) > 200
              and page.inked("live-plot", U_ORANGE) > 200)


def wait_result(page: Page, run_id: str, timeout_s: float) -> str:
    """Until the result panel shows run ``run_id``; returns its verdict."""
    page.wait(f"the result of run {run_id}", lambda: page.visible("result-panel") and page.text("result-id") == run_id
              and page.text("result-verdict"), timeout_s)
    return page.text("result-verdict")


def restore_backup(page: Page, name: str | None = None) -> str:
    """Restore… on a backup (the first, or the one whose name ends with ``name``), cancel once, then confirm;
    returns the page's message."""
    selector = f'tr[data-backup$="{name}"] button.restore' if name else "#backup-table button.restore"
    page.wait("a backup to restore", lambda: page.css(selector))
    page.css(selector)[0].click()
    page.wait("the confirmation dialog", lambda: page.visible("restore-dialog"))
    page.by_id("restore-cancel").click()
    page.wait("the dialog closed", lambda: not page.visible("restore-dialog"))
    assert "Restor" not in page.text("restore-message"), "Cancel must restore nothing"
    page.css(selector)[0].click()
    page.wait("the confirmation dialog", lambda: page.visible("restore-dialog"))
    page.wait("the backup's values in the dialog", lambda: "_" in page.text("restore-params"))
    page.shot("restore-confirmation")
    page.by_id("restore-confirm").click()
    return str(page.wait("the restore outcome", lambda: (m := page.text("restore-message")) and "…" not in m and m))
