"""A real browser for the page tests: the distribution's headless Chromium driven by playwright's
Python API (`executable_path`: playwright cannot download its own browser here). Without a browser
the tests fail under CI=true (.ci/run installs one) and skip elsewhere with a one-line reason.

Chromium takes the whole machine while a scene animates: each test opens one page, does its few
checks and closes it; the browser is shared by the module's tests."""
from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]
CONNECTED = "svg.tabler-icon-cloud-check"          # viser's green cloud: the websocket is up
DISCONNECTED = ".mantine-Loader-root"              # its red spinner: no server
CANVAS = 'canvas[data-engine^="three.js"]'
TIMEOUT_MS = 90_000                                # generous: the machine may be busy


def find_chromium() -> str | None:
    """The system Chromium's real binary (Debian's /usr/bin/chromium is a shell wrapper)."""
    for candidate in ("/usr/lib/chromium/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return candidate
    return None


@pytest.fixture(scope="module")
def browser():
    path = find_chromium()
    if path is None:
        message = "no Chromium found (apt-get install chromium; .ci/run installs it)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, headless=True, args=ARGS)
        yield b
        b.close()


def open_page(browser, url: str, width: int = 800, height: int = 540):
    """A page at `url`, once viser says it is connected, with the software-WebGL toast closed."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(url, wait_until="domcontentloaded")
    page.locator(CONNECTED).wait_for()
    close = page.locator(".mantine-Notification-closeButton")
    if close.count():
        close.first.click()
    return page


def canvas_image(page) -> np.ndarray:
    """The 3D canvas as an (H, W, 3) uint8 array."""
    from PIL import Image

    png = page.locator(CANVAS).screenshot(timeout=TIMEOUT_MS)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def not_blank(image: np.ndarray) -> bool:
    """Many colours, and no single colour over most of the picture: something is drawn."""
    flat = image.reshape(-1, 3)
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    return len(colours) > 500 and counts.max() < 0.8 * len(flat)
