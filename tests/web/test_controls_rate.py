"""The page's rate pad is a dead man's handle held by the page that moved it (controller.web.controls),
in a real browser on the simulated rig (wall clock): a stop, home or point from another source wins
and the pad does not turn the rig again by itself (its slider goes back to 0); a frozen page's rate
expires as any other rate command does; the rate stops when its page leaves, even while another
page stays; and a page that holds a slider keeps the rig turning. Seen through the JSON-lines
status (or the Python RigController's), the same controller calls."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from .conftest import CONNECTED, open_page
from .test_live_page import _freeze, _slider_box, serve_page

ROOT = Path(__file__).resolve().parents[2]
GIMBAL = str(Path(sys.executable).with_name("gimbal"))
PAN = "about z (pan) [deg/s]"
WAIT_S = 60.0                      # generous: a busy machine slows the browser, never the assertions
HOLD_S = 2.0                       # ten of the pad's refresh periods, four rate lifetimes


@pytest.fixture(scope="module")
def served():
    """`gimbal --port sim --clock wall serve --listen 127.0.0.1:0 --web 0`: (page url, JSON-lines client)."""
    yield from serve_page("--port", "sim", "--clock", "wall")


def _until(status, check, what: str) -> dict:
    deadline = time.monotonic() + WAIT_S
    st = None
    while time.monotonic() < deadline:
        st = status()
        if check(st):
            return st
        time.sleep(0.1)
    raise AssertionError(f"{what}: not seen within {WAIT_S:g} s; last status {st}")


def _turning_at(dps: float):
    return lambda s: (s["mode"] == "rate" and s["moving"] and s["rate_dps"] is not None
                      and abs(s["rate_dps"][2] - dps) < 1e-6)


def _at_rest(s) -> bool:
    return s["mode"] != "rate" and not s["moving"]


def _start(status, page, dps: float = 20.0) -> dict:
    """Push the page's pan slider to `dps` and wait for the rig to turn at it."""
    _freeze(page, True)
    _slider_box(page, PAN).fill(f"{dps:g}")
    return _until(status, _turning_at(dps), f"the rate pad's pan at {dps:g} deg/s")


def _stays_put(status, what: str) -> dict:
    """The rig, at rest, is still where it was HOLD_S later: no new target, not turned, not a rate.
    (On a loaded machine the loop skips ticks and a hold's last correction may show as `moving`
    for a status or two: rest is waited for, and what is asserted is what a turn would change.)"""
    before = _until(status, _at_rest, f"{what}: at rest")
    time.sleep(HOLD_S)
    after = status()
    assert after["mode"] != "rate", f"{what}: the rig turns again: {after}"
    assert after["target_seq"] == before["target_seq"], f"{what}: a new target was sent: {before} -> {after}"
    assert max(abs(a - b) for a, b in zip(after["theta_deg"], before["theta_deg"])) < 0.5, f"{what}: it moved"
    return after


def _slider_reads(page, value: str, what: str) -> None:
    box = _slider_box(page, PAN)
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        if box.input_value() == value:
            return
        time.sleep(0.1)
    raise AssertionError(f"{what}: the pan slider reads {box.input_value()!r}, not {value!r}")


def _home(client) -> None:
    client.ask(cmd="home")
    client.until(lambda s: s["mode"] == "home" and not s["moving"], "home")


COMMANDS = {
    "stop": ({"cmd": "stop"}, lambda s: s["mode"] == "stopped" and not s["moving"]),
    "home": ({"cmd": "home"}, lambda s: s["mode"] == "home" and not s["moving"]
             and max(abs(a) for a in s["theta_deg"]) < 1.0),
    "point": ({"cmd": "point", "hpr": [0.0, -30.0, 0.0], "degrees": True},
              lambda s: s["mode"] == "hold" and not s["moving"] and s["error_deg"] < 1.0),
}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_json_lines_target_wins_over_the_rate_pad(browser, served, name):
    url, client = served
    _home(client)
    page = open_page(browser, url)
    try:
        _start(client.status, page)
        msg, done = COMMANDS[name]
        reply = client.ask(**msg)
        assert reply["ok"], reply
        client.until(done, f"the JSON-lines {name}")
        _stays_put(client.status, f"after the JSON-lines {name}")
        _slider_reads(page, "0", f"after the JSON-lines {name}")      # the page shows what the rig does
        _until(client.status, _at_rest, f"after the JSON-lines {name}: at rest")
    finally:
        page.close()


def test_a_frozen_page_lets_its_rate_expire_and_does_not_resume(browser, served):
    url, client = served
    _home(client)
    page = open_page(browser, url)
    try:
        _start(client.status, page)
        cdp = page.context.new_cdp_session(page)
        cdp.send("Debugger.enable")
        cdp.send("Debugger.pause")              # the page's JavaScript stops: a hung tab (its socket stays open)
        try:
            st = _until(client.status, _at_rest, "the frozen page's rate, expired")
            assert st["mode"] != "rate"
            _stays_put(client.status, "while the page is frozen")
        finally:
            cdp.send("Debugger.resume")
        _slider_reads(page, "0", "after the page thaws")
        _stays_put(client.status, "after the page thaws")
    finally:
        page.close()


def test_the_rate_stops_when_its_page_leaves_while_another_page_stays(browser, served):
    url, client = served
    _home(client)
    watcher = open_page(browser, url)
    try:
        page = open_page(browser, url)
        try:
            _start(client.status, page)
        finally:
            page.close()
        _until(client.status, _at_rest, "the rate of the page that left, stopped")
        _stays_put(client.status, "after its page left")
        assert watcher.locator(CONNECTED).count() == 1                # the other page is still there
        _slider_reads(watcher, "0", "on the page that stayed")
    finally:
        watcher.close()


def test_a_page_that_holds_the_slider_keeps_the_rig_turning(browser, served):
    url, client = served
    _home(client)
    page = open_page(browser, url)
    try:
        first = _start(client.status, page, 10.0)
        time.sleep(HOLD_S)                                             # four rate lifetimes: refreshed meanwhile
        st = client.status()
        assert _turning_at(10.0)(st), st
        assert st["target_seq"] > first["target_seq"]                   # by the pad, on the page's behalf
        _slider_box(page, PAN).fill("0")                                # let go: the pad stops the rig
        _until(client.status, lambda s: s["mode"] == "stopped" and not s["moving"], "the pad at 0")
    finally:
        page.close()


@pytest.fixture
def python_served():
    """A LiveView in this process on a RigController (simulated rig, wall clock), both closed after."""
    from controller.live import RigController
    from controller.web.live import LiveView

    controller = RigController.open(ROOT / "config" / "camera_gimbal.toml", port="sim", clock="wall")
    try:
        view = LiveView(controller, host="127.0.0.1", port=0, frames=None)
        try:
            yield view.url, controller
        finally:
            view.close()
    finally:
        controller.close()


def test_a_python_stop_wins_over_the_rate_pad(browser, python_served):
    url, controller = python_served
    status = lambda: controller.status().to_dict()                    # noqa: E731
    page = open_page(browser, url)
    try:
        _start(status, page)
        controller.stop()
        _until(status, lambda s: s["mode"] == "stopped" and not s["moving"], "the Python stop")
        _stays_put(status, "after the Python stop")
        _slider_reads(page, "0", "after the Python stop")
    finally:
        page.close()
