"""`gimbal view RECORDING` in a real browser: the page loads and connects, draws the rig (not a
blank canvas), follows the time slider, and survives a server restart with a clear disconnected
state; `replay --web` shows a replay as it plays. The README's screenshot comes from here (`make
screenshot`); the README's commands, `gimbal view` among them, are run by test_readme_web.py."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from controller.config import load_rig
from controller.web import Playback, RigPage, Sample

from .conftest import CONNECTED, DISCONNECTED, TIMEOUT_MS, canvas_image, not_blank, open_page

ROOT = Path(__file__).resolve().parents[2]
CAMERA = ROOT / "config" / "camera_gimbal.toml"
GIMBAL = str(Path(sys.executable).with_name("gimbal"))      # the installed console script


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A real recording (MCAP) of a short move on the simulated rig, virtual clock."""
    path = tmp_path_factory.mktemp("view") / "move.mcap"
    out = subprocess.run([GIMBAL, "--config", str(CAMERA), "--clock", "virtual",
                          "--json", "point", "--hpr", "120", "-30", "0", "--record", str(path)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    return path


def test_view_page_connects_draws_the_rig_and_follows_the_slider(browser, recording, tmp_path):
    cfg = load_rig(CAMERA)
    with Playback(cfg, recording, port=0) as playback:
        page = open_page(browser, playback.url, width=1280, height=720)
        try:
            assert page.get_by_text("lock margin").first.is_visible()
            start = canvas_image(page)
            assert not_blank(start)
            playback.seek(playback.duration)          # what the slider does: the rig has turned 120 deg
            time.sleep(1.0)
            end = canvas_image(page)
            assert np.abs(end.astype(int) - start.astype(int)).mean() > 2.0
            assert "hold" in page.locator("body").inner_text() or "point" in page.locator("body").inner_text()
            # the README's picture: mid-move, where the ghost (target) leads the measured rig
            error = playback.columns["error_deg"]
            playback.seek(float(playback.t[int(np.nanargmax(error))] - playback.t[0]))
            time.sleep(1.0)
            shot = os.environ.get("GIMBAL_SCREENSHOT")
            page.screenshot(path=str(tmp_path / "view.png"))
            if shot:
                shutil.copy(tmp_path / "view.png", shot)
        finally:
            page.close()


def test_view_of_a_file_that_is_not_a_recording_is_bad_input(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"nothing")
    out = subprocess.run([GIMBAL, "view", str(bad), "--web", "0"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and "x.mcap" in out.stderr


def test_page_survives_a_server_restart_with_a_clear_disconnected_state(browser):
    cfg = load_rig(CAMERA)
    first = RigPage(cfg, port=0)
    port = first.port
    page = open_page(browser, first.url)
    try:
        first.show(Sample(t=1.0, theta=np.radians([30.0, 0.0, 10.0]), mode="first server"))
        page.get_by_text("first server").wait_for()
        first.close()
        page.locator(CONNECTED).wait_for(state="detached")     # the green cloud goes ...
        page.locator(DISCONNECTED).first.wait_for()            # ... and the red spinner says so
        second = RigPage(cfg, port=port)
        try:
            second.show(Sample(t=2.0, theta=np.radians([-60.0, 10.0, 40.0]), mode="second server"))
            page.locator(CONNECTED).wait_for(timeout=TIMEOUT_MS)
            page.get_by_text("second server").wait_for()       # rebuilt from the new server's state
            assert not_blank(canvas_image(page))
        finally:
            second.close()
    finally:
        page.close()


def test_replay_web_shows_the_replay_while_it_plays(browser, tmp_path):
    """`gimbal replay LOG --web 0` on the wall clock: the page is up while the log plays, showing
    the replay's phase; the command ends when the log does."""
    t = np.linspace(0.0, 8.0, 401)
    from controller.rotation import quat_from_euler
    q = quat_from_euler(np.column_stack((90 * np.sin(t), 20 * np.sin(0.5 * t), 0 * t)), "ZYX", degrees=True)
    log = tmp_path / "log.csv"
    np.savetxt(log, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    proc = subprocess.Popen([GIMBAL, "--config", str(CAMERA), "--json", "replay", str(log), "--web", "0"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        kind, _, url = proc.stdout.readline().strip().partition(" ")
        assert kind == "web" and url.startswith("http://127.0.0.1:")
        page = open_page(browser, url)
        try:
            page.get_by_text("replay").first.wait_for()
            assert not_blank(canvas_image(page))
        finally:
            page.close()
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
        import json
        assert json.loads(out.strip().splitlines()[-1])["web"] == url
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
