"""RigController used as a script would use it, on the simulated rig: closed from another thread
while it sleeps, Ctrl-C while it opens or closes, calls after close, many short sleeps on the
virtual clock, and bad durations, arrival times and arguments (one-line ValueErrors, nothing
moves). No timed assertions."""
from __future__ import annotations

import math
import os
import sys
import threading
import warnings

import numpy as np
import pytest

from controller.config import load_rig
from controller.live import RigController, RigFault
from controller.live.loop import LiveLoop

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")


@pytest.fixture
def gimbal():
    with RigController.open(CAMERA, port="sim", clock="virtual") as g:
        yield g


def new_threads(before):
    """The threads started since `before` (a set of threads) that are still alive after a join."""
    left = [t for t in threading.enumerate() if t not in before]
    for t in left:
        t.join(10.0)
    return [t.name for t in left if t.is_alive()]


def interrupt_at(code):
    """A trace function raising KeyboardInterrupt (a Ctrl-C) when `code` is entered, once."""
    def trace(frame, event, arg):
        if event == "call" and frame.f_code is code:
            sys.settrace(None)
            raise KeyboardInterrupt
        return None
    return trace


@pytest.mark.parametrize("clock, seconds", [("virtual", 1000.0), ("wall", 5.0), ("wall", 1e300)])
def test_a_sleep_ended_by_a_close_from_another_thread_raises_rigfault(clock, seconds):
    before = set(threading.enumerate())
    g = RigController.open(CAMERA, port="sim", clock=clock)
    g.point(hpr=(90, 0, 0), degrees=True)
    closer = threading.Timer(0.3, g.close)
    closer.start()
    try:
        with pytest.raises(RigFault) as err:       # the time asked for did not pass: no silent return
            g.sleep(seconds)
        assert "closed" in err.value.reason
    finally:
        closer.join()
        g.close()
    assert new_threads(before) == []


def test_many_short_sleeps_on_the_virtual_clock_add_up(gimbal):
    period = 1.0 / gimbal.config.rate_hz
    t0 = gimbal.status().t
    for _ in range(20):
        gimbal.sleep(0.4 * period)                 # each less than half a tick
    assert gimbal.status().t - t0 == pytest.approx(8 * period, abs=1e-9)
    gimbal.sleep(0.2 * period)                     # the carried 0.0 + 0.2 of a tick
    gimbal.sleep(0.8 * period)
    assert gimbal.status().t - t0 == pytest.approx(9 * period, abs=1e-9)


def test_ctrl_c_while_open_starts_the_loop_leaves_nothing_running():
    before = set(threading.enumerate())
    old = sys.gettrace()
    sys.settrace(interrupt_at(LiveLoop.advance.__code__))   # the first tick of the virtual clock
    try:
        with pytest.raises(KeyboardInterrupt):
            RigController.open(CAMERA, port="sim", clock="virtual")
    finally:
        sys.settrace(old)
    assert new_threads(before) == []


def test_a_close_cut_short_by_ctrl_c_is_finished_by_the_next_close():
    before = set(threading.enumerate())
    g = RigController.open(CAMERA, port="sim", clock="virtual")
    g.point(hpr=(90, 0, 0), degrees=True)
    g.sleep(0.1)
    old = sys.gettrace()
    sys.settrace(interrupt_at(threading.Thread.join.__code__))   # Ctrl-C while close waits for the stop
    try:
        with pytest.raises(KeyboardInterrupt):
            g.close()
    finally:
        sys.settrace(old)
    final = g.close()
    assert final is not None and final.mode == "stopped"
    assert g.session.backend is None and g.session.rig is None     # the bus and the simulator closed
    assert new_threads(before) == []


def test_after_close_wait_raises_and_a_subscription_ends_at_once(gimbal):
    gimbal.point(hpr=(30, 0, 0), degrees=True)
    gimbal.sleep(0.1)
    final = gimbal.close()
    with pytest.raises(RigFault, match="closed"):
        gimbal.wait()                               # not the final stop passed off as the target reached
    sub = gimbal.subscribe()
    assert sub.get(timeout=5) is final
    assert sub.get(timeout=5) is None and sub.closed   # ended: a get(None) would never return


def test_a_huge_quaternion_is_pointed_at_without_overflow_warnings(gimbal):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gimbal.point(quat=[1e300, 0, 0, 1e300])
    st = gimbal.point(quat=[1e300, 0, 0, 1e300], wait=True, timeout=10)
    assert st.requested == pytest.approx([math.sqrt(0.5), 0, 0, math.sqrt(0.5)])


@pytest.mark.parametrize("call, needle", [
    (lambda g: g.sleep("1"), "sleep"),
    (lambda g: g.sleep(None), "sleep"),
    (lambda g: g.sleep(True), "sleep"),
    (lambda g: g.point(hpr=(30, 0, 0), degrees=True, wait=True, timeout="5"), "timeout"),
    (lambda g: g.point(hpr=(30, 0, 0), degrees=True, wait=True, timeout=math.nan), "timeout"),
    (lambda g: g.point(hpr=(30, 0, 0), degrees=True, wait="yes"), "wait"),
    (lambda g: g.home(wait=True, timeout=-1), "timeout"),
    (lambda g: g.stop(wait=1), "wait"),
    (lambda g: g.wait(timeout="x"), "timeout"),
    (lambda g: g.wait_stopped("x"), "timeout"),
    (lambda g: g.rate((0, 0, 0.1), received_ns="x"), "received_ns"),
    (lambda g: g.point(hpr=(0, 0, 0), received_ns=float("nan")), "received_ns"),
    (lambda g: g.point(matrix=np.full((3, 3), np.nan)), "matrix"),
    (lambda g: g.subscribe(True), "maxsize"),
    (lambda g: RigController.open(CAMERA, port="sim", clock="virtual", record=5), "record"),
])
def test_bad_arguments_raise_one_line_value_errors_naming_them_and_move_nothing(gimbal, call, needle):
    before = gimbal.status()
    with pytest.raises(ValueError) as err:
        call(gimbal)
    assert needle in str(err.value) and "\n" not in str(err.value)
    gimbal.sleep(0.1)
    after = gimbal.status()
    assert after.target_seq == before.target_seq == 0 and gimbal.target_seq == 0
    assert np.array_equal(after.theta_cmd, before.theta_cmd)


def test_changing_a_status_in_place_does_not_change_what_the_rig_holds(gimbal):
    q0 = np.array([math.cos(0.2), 0.0, 0.0, math.sin(0.2)])          # 23 deg of yaw
    gimbal.point(quat=q0, omega=(0.0, 0.0, 0.2))                      # a moving target, not refreshed
    gimbal.sleep(0.1)
    st = gimbal.status()
    for name in ("requested", "target", "theta_cmd"):
        try:
            getattr(st, name)[:] = np.roll(getattr(st, name), 1)      # a script "normalising" its copy
        except ValueError:
            pass
    gimbal.sleep(1.5)                                                 # expired: at rest at the last target
    end = gimbal.status()
    assert "at rest at the last target" in " ".join(end.notes)
    assert end.requested == pytest.approx(q0) and end.target == pytest.approx(q0)
    assert end.error_deg < 1.0


def test_a_fault_ends_every_subscription_after_its_final_status():
    cfg = load_rig(CAMERA).with_sim_faults(["unplug@0.2"])
    with RigController.open(cfg, port="sim", clock="virtual") as g:
        sub = g.subscribe(maxsize=1000)
        g.point(hpr=(60, 0, 0), degrees=True)
        with pytest.raises(RigFault):
            g.sleep(2.0)
        seen = []
        while (st := sub.get(timeout=5)) is not None:     # a get() without a timeout must return too
            seen.append(st)
        assert seen and seen[-1].mode == "fault" and sub.closed
        late = g.subscribe()                               # subscribing after the fault: its final status
        assert late.get(timeout=5).mode == "fault" and late.get(timeout=5) is None
