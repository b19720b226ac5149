"""The annotation page in a real browser: Debian's chromium driven by selenium.

Uses /usr/bin/chromium and /usr/bin/chromedriver (``apt-get install chromium chromium-driver``),
never a downloaded browser; skips when either, or selenium, is missing.

Also a script: ``python tests/test_annotate_browser.py OUT.png [IMAGE]`` saves a screenshot of
the page on a photo (default: one of ../shared/data/photos, auto-initialised when MediaPipe is
installed) — how docs/annotate_screenshot.png is made.
"""
from __future__ import annotations

import json
import shutil
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchtrack.annotate_app import AnnotateApp, make_server, url_of  # noqa: E402
from torchtrack.skeleton import JOINTS  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
W, H = 320, 240


def start_browser(width: int = 1200, height: int = 800):
    """A headless chromium from Debian's package, driven through its own chromedriver."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-extensions", f"--window-size={width},{height}"):
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


def serve(app: AnnotateApp):
    server = make_server(app, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def wait_for(predicate, timeout: float = 20.0, what: str = "the page"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def browser():
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.skip("Debian's chromium and chromium-driver are not installed")
    pytest.importorskip("selenium")
    driver = start_browser()
    yield driver
    driver.quit()


def make_video(folder: Path) -> Path:
    """Two generated frames: a grey background with a dark figure-like bar."""
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(2):
        img = np.full((H, W, 3), 90 + 40 * k, np.uint8)
        cv2.rectangle(img, (145, 30), (175, 215), (30, 30, 120), -1)
        cv2.imwrite(str(folder / f"{k:03d}.png"), img)
    return folder


def test_drag_a_handle_and_save(browser, tmp_path):
    annotation = pytest.importorskip("torchtrack.annotation")
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    out = tmp_path / "INIT.json"
    app = AnnotateApp(make_video(tmp_path / "video"), out, frame=0)
    server = serve(app)
    try:
        browser.get(url_of(server))
        wait_for(lambda: browser.execute_script("return document.body.dataset.ready === '1'"))
        before = browser.execute_script("return window.annotate.currentInit()")
        assert before["joints"] == app.initial["joints"]
        scale = browser.execute_script("return window.annotate.S.scale")

        handle = browser.find_element(By.ID, "joint-r_wrist")
        dx, dy = 24, 30  # screen pixels
        ActionChains(browser).click_and_hold(handle).pause(0.1).move_by_offset(dx // 2, dy // 2) \
            .pause(0.1).move_by_offset(dx - dx // 2, dy - dy // 2).pause(0.1).release().perform()
        browser.find_element(By.ID, "save").click()
        message = wait_for(lambda: (browser.find_element(By.ID, "message").text or None)
                           if "Saved" in browser.find_element(By.ID, "message").text
                           or "Not saved" in browser.find_element(By.ID, "message").text
                           else None, what="the save message")
        assert message.startswith("Saved"), message
        if browser.find_elements(By.CSS_SELECTOR, "#warnings li"):
            assert browser.find_element(By.ID, "warnings").text

        saved = json.loads(out.read_text())
        annotation.parse_init(saved, image_size=(W, H))
        moved = np.subtract(saved["joints"]["r_wrist"], before["joints"]["r_wrist"])
        np.testing.assert_allclose(moved, [dx / scale, dy / scale], atol=1.0)
        for name in JOINTS:
            if name != "r_wrist":
                np.testing.assert_allclose(saved["joints"][name], before["joints"][name],
                                           atol=1e-6, err_msg=name)
        assert saved["frame"] == 0

        # A value the server refuses: the page shows why, and the file stays as it was.
        written = out.read_text()
        field = browser.find_element(By.ID, "height-m")
        field.clear()
        field.send_keys("0.1")
        browser.find_element(By.ID, "save").click()
        error = wait_for(lambda: (browser.find_element(By.ID, "message").text
                                  if "Not saved" in browser.find_element(By.ID, "message").text
                                  else None), what="the error message")
        assert "height" in error.lower()
        assert out.read_text() == written
        browser.save_screenshot(str(tmp_path / "page.png"))
        assert (tmp_path / "page.png").stat().st_size > 0
    finally:
        server.shutdown()
        server.server_close()


def screenshot(out_png: Path, image: Path) -> None:
    """Serve ``image`` (auto-initialised when MediaPipe is there) and screenshot the page."""
    import tempfile

    from torchtrack import autoinit

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "video"
        folder.mkdir()
        shutil.copy(image, folder / image.name)
        initial, guess = None, "template"
        if autoinit.available():
            initial = autoinit.detect_init(cv2.imread(str(image)), strict=False)
            guess = "auto-init"
        app = AnnotateApp(folder, Path(tmp) / "INIT.json", initial=initial, guess=guess)
        server = serve(app)
        driver = start_browser(1400, 860)
        try:
            driver.get(url_of(server))
            wait_for(lambda: driver.execute_script("return document.body.dataset.ready === '1'"))
            driver.execute_script("window.annotate.check()")
            time.sleep(1.0)
            out_png.parent.mkdir(parents=True, exist_ok=True)
            driver.save_screenshot(str(out_png))
        finally:
            driver.quit()
            server.shutdown()
            server.server_close()


if __name__ == "__main__":
    default = ROOT.parent / "shared" / "data" / "photos" / "mpii" / "060754485.jpg"
    screenshot(Path(sys.argv[1]), Path(sys.argv[2]) if len(sys.argv) > 2 else default)
