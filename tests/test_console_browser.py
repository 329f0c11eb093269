"""The operator console driven in a real browser (headless Chromium, Selenium), against --sim.

Open the page, switch the power on, enable, start the seed sine program, check that the scope
receives data at >= 20 display updates per second and that the amplitude meter reads 30 kN
+- 2 %, inject a specimen break, see the interlock lamp with the right first-out, reset once the
cause has gone, stop. A screenshot of each step goes to out/console-test/ (a test artefact).
Skipped, with the reason, where Chromium, its driver or the plotting library is not installed
(`make test` installs them: Debian's chromium and chromium-driver, npm's uplot).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ARTEFACTS = ROOT / "out" / "console-test"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
UPLOT = ROOT / "hil" / "console" / "static" / "node_modules" / "uplot" / "dist" / "uPlot.iife.min.js"

_missing = [what for what, path in (("chromium", CHROMIUM), ("chromedriver", CHROMEDRIVER), ("uplot (npm)", UPLOT))
            if not Path(path).exists()]
pytestmark = [pytest.mark.slow, pytest.mark.skipif(bool(_missing), reason=f"not installed: {', '.join(_missing)} "
                                                                            "(make test installs them)")]


@pytest.fixture
def console():
    proc = subprocess.Popen([sys.executable, "-m", "hil", "console", "--sim", "--port", "0", "--out-dir",
                             str(ARTEFACTS)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            found = re.search(r"http://127\.0\.0\.1:\d+/", line)
            url = found.group(0) if found else None
        assert url, f"the console did not start: {proc.stderr.read() if proc.poll() is not None else ''}"
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert proc.returncode == 0, proc.stderr.read()


@pytest.fixture
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,1300"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    try:
        yield driver
    finally:
        driver.quit()


def _wait(driver, what: str, condition, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    view = driver.execute_script("return window.consoleStats && window.consoleStats.lastView")
    raise AssertionError(f"timed out waiting for {what}; the station: {view}")


def _text(driver, element_id: str) -> str:
    return driver.find_element("id", element_id).text


def test_an_operator_runs_the_seed_sine_sees_a_specimen_break_trip_resets_and_stops(console, browser):
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    step = iter(range(1, 100))

    began = time.monotonic()

    def shot(name: str) -> None:
        browser.save_screenshot(str(ARTEFACTS / f"{next(step):02d}-{name}.png"))
        print(f"{time.monotonic() - began:6.1f} s: {name}")

    def click(element_id: str) -> None:
        browser.find_element("id", element_id).click()

    browser.get(console)
    _wait(browser, "the station to report the controller", lambda: _text(browser, "state") in ("disabled", "init"))
    shot("opened")

    from selenium.webdriver.support.ui import Select

    Select(browser.find_element("id", "law")).select_by_value("ff")  # the project's best law (29 N)
    _wait(browser, "the law chosen", lambda: browser.execute_script("return window.consoleStats.lastView.law") == "ff")
    click("power-high")
    _wait(browser, "hydraulics high", lambda: _text(browser, "hydraulics") == "high")
    _wait(browser, "the supply at pressure", lambda: _text(browser, "supply").endswith("bar")
          and float(_text(browser, "supply").split()[0]) > 240.0)

    def enabled() -> bool:  # an operator presses Enable again while the firmware refuses it
        if _text(browser, "state") == "hold":
            return True
        if "on" not in browser.find_element("id", "enable").get_attribute("class"):
            click("enable")
        return False

    _wait(browser, "the loop closed, holding", enabled)
    shot("enabled")

    Select(browser.find_element("id", "program")).select_by_value("1")  # programs/seed-sine.toml
    click("start")
    _wait(browser, "ACTIVE", lambda: _text(browser, "state") == "active")
    _wait(browser, "two cycles on the meter", lambda: int(_text(browser, "m-cycles")) >= 2, timeout=120)
    shot("sine-running")
    amplitude_kn = float(_text(browser, "m-amplitude"))
    assert amplitude_kn == pytest.approx(30.0, rel=0.02)
    stats = browser.execute_script("return window.consoleStats")
    assert stats["scopePoints"] > 100 and stats["buckets"] > 50  # the scope receives every update's bucket
    assert stats["rate"] >= 20, f"{stats['rate']} display updates per second"
    assert int(_text(browser, "cycles")) >= 1  # the firmware's program cycle counter (ProgramStatus)

    Select(browser.find_element("id", "sim-fault")).select_by_value("specimen_break")
    click("inject")
    _wait(browser, "the interlock lamp", lambda: "lit" in browser.find_element("id", "interlock").get_attribute("class"))
    assert _text(browser, "first-out") == "specimen_break"
    assert _text(browser, "state").startswith("fault")
    shot("tripped")

    click("power-off")  # the specimen is gone: take the power away, then reset once no cause is present
    _wait(browser, "Reset enabled (the cause gone)", lambda: browser.find_element("id", "reset").is_enabled())
    click("reset")
    _wait(browser, "the fault reset", lambda: _text(browser, "state") == "disabled")
    assert "lit" not in browser.find_element("id", "interlock").get_attribute("class")
    shot("reset")
    click("disable")
    shot("stopped")
    assert not browser.execute_script("return window.consoleStats.errors").__len__()
