"""`gimbal serve --web` in a real browser, on the simulated rig: the page connects and draws the
rig; a target set from the page moves the rig, and Stop from the page stops it (both seen through
the JSON-lines status, the same controller calls); the payload camera panel shows a real frame."""
from __future__ import annotations

import io
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from controller.rotation import angle_between, quat_from_hpr

from .conftest import canvas_image, not_blank, open_page

ROOT = Path(__file__).resolve().parents[2]
GIMBAL = str(Path(sys.executable).with_name("gimbal"))
WAIT_S = 120.0                     # generous: a busy machine slows the browser, never the assertions


class JsonClient:
    """A JSON-lines client of `gimbal serve` (controller.live.jsonlines)."""

    def __init__(self, host, port):
        self.sock = socket.create_connection((host, port), timeout=30)
        self.file = self.sock.makefile("rw", encoding="utf-8", newline="\n")

    def ask(self, **msg) -> dict:
        self.file.write(json.dumps(msg) + "\n")
        self.file.flush()
        while True:
            reply = json.loads(self.file.readline())
            if "event" not in reply:
                return reply

    def status(self) -> dict:
        return self.ask(cmd="status")["status"]

    def until(self, check, what: str) -> dict:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            st = self.status()
            if check(st):
                return st
            time.sleep(0.1)
        raise AssertionError(f"{what}: not seen within {WAIT_S:g} s; last status {st}")

    def close(self):
        self.sock.close()


@pytest.fixture(scope="module")
def served():
    """`gimbal serve --listen 127.0.0.1:0 --web 0` on the simulated camera gimbal (wall clock)."""
    yield from serve_page()


def serve_page(*options):
    """Run `gimbal [OPTIONS] serve --listen 127.0.0.1:0 --web 0`: yields (page url, JSONLines
    client), then ends it with Ctrl-C (exit 130)."""
    proc = subprocess.Popen([GIMBAL, *options, "serve", "--listen", "127.0.0.1:0", "--web", "0"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = {}
        while len(lines) < 2:
            line = proc.stdout.readline()
            assert line, f"gimbal serve ended: {proc.stderr.read()}"
            kind, _, value = line.strip().partition(" ")
            lines[kind] = value
        host, port = lines["listen"].rsplit(":", 1)
        assert lines["web"].startswith("http://127.0.0.1:")
        client = JsonClient(host, int(port))
        yield lines["web"], client
        client.close()
        proc.send_signal(2)
        assert proc.wait(timeout=60) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _freeze(page, on: bool):
    """The page's "Freeze view": the rig goes on, the picture holds (keeps DOM work quick)."""
    box = page.get_by_label("Freeze view")
    if box.is_checked() != on:
        box.click()


GUI_SEND_S = 0.5  # ten times viser's GUI message throttle (50 ms), for a busy machine


def _fill(page, label: str, value: str):
    """Type `value` into the page's field `label`, then let the page send it. viser's client sends
    GUI updates through one throttled sender (ControlPanel/Generated.tsx, 50 ms) that holds a single
    pending message, so an update typed into another field within 50 ms replaces one not yet sent,
    and a button click may overtake it: two fields typed back to back, faster than a person can,
    lost the first (seen once in CI: the heading never reached the server, the pitch did)."""
    page.get_by_label(label).fill(value)
    page.wait_for_timeout(1000 * GUI_SEND_S)


def test_a_target_set_from_the_page_moves_the_rig(browser, served):
    url, client = served
    client.ask(cmd="home")
    client.until(lambda s: not s["moving"] and max(abs(a) for a in s["theta_deg"]) < 1.0, "home")
    page = open_page(browser, url)
    try:
        before = canvas_image(page)
        assert not_blank(before)
        _freeze(page, True)
        _fill(page, "heading [deg]", "90")
        _fill(page, "pitch [deg]", "-30")
        page.get_by_role("button", name="Point at HPR").click()
        want = quat_from_hpr(90.0, -30.0, 0.0, degrees=True)

        def reached(s):
            return (s["mode"] == "hold" and s["requested"] is not None and not s["moving"]
                    and float(angle_between(s["requested"], want)) < 1e-6 and s["error_deg"] < 1.0)

        st = client.until(reached, "the page's heading-pitch-bank target, reached")
        assert max(abs(a) for a in st["theta_deg"]) > 20.0
        _freeze(page, False)
        time.sleep(1.0)
        after = canvas_image(page)
        assert np.abs(after.astype(int) - before.astype(int)).mean() > 2.0      # the 3D rig turned with it
    finally:
        page.close()


def _slider_box(page, label: str):
    """The number box of a viser slider row (its label points at a div, so get_by_label misses it)."""
    return page.locator(f'xpath=//label[normalize-space()="{label}"]/ancestor::div[.//input][1]//input').last


def test_the_rate_pad_turns_the_rig_and_stop_from_the_page_stops_it(browser, served):
    url, client = served
    page = open_page(browser, url)
    try:
        _freeze(page, True)
        _slider_box(page, "about z (pan) [deg/s]").fill("40")
        st = client.until(lambda s: s["mode"] == "rate" and s["moving"] and s["rate_dps"] is not None
                          and abs(s["rate_dps"][2] - 40.0) < 1e-6, "the rate pad's pan")
        page.get_by_role("button", name="Stop").click()
        st = client.until(lambda s: s["mode"] == "stopped" and not s["moving"], "the stop")
        yaw = st["theta_deg"][0]
        time.sleep(1.0)                                                   # longer than a rate refresh
        after = client.status()
        assert after["mode"] == "stopped" and abs(after["theta_deg"][0] - yaw) < 0.5   # it holds there
    finally:
        page.close()


def test_the_camera_panel_shows_the_payload_cameras_view(browser, served):
    from PIL import Image

    url, _ = served
    page = open_page(browser, url)
    try:
        image = page.locator("img").filter(has_not=page.locator("svg"))
        deadline = time.monotonic() + WAIT_S
        frame = None
        while time.monotonic() < deadline:
            for k in range(image.count()):
                candidate = image.nth(k)
                if candidate.evaluate("e => e.naturalWidth") == 320:
                    png = candidate.screenshot()
                    frame = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
                    if not_blank(frame):
                        break
                    frame = None
            if frame is not None:
                break
            time.sleep(0.5)
        assert frame is not None, "no non-blank 320 px camera image in the page"
    finally:
        page.close()
