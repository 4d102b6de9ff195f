"""The online planner (controller.planner.online) on both rigs: invariants over thousands of seeded
and hypothesis-drawn re-plans (continuity with the start, every limit at 1 kHz, the end reached,
never past a stop), time-optimal end choice against an enumeration with bare ruckig, the lock
(exact and within 1e-12..1e-6 rad), clamping pointing first, rate targets, and bad input.
Its building blocks (per-pose kinematics, profile extrema, clamping without a boresight) are
tested in test_online_pieces.py."""
from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
import ruckig
from hypothesis import HealthCheck, example, given, settings, strategies as st
from scipy.optimize import linprog

from controller.config import load_rig
from controller.kinematics import UnreachableError
from controller.planner import Limits, Planner
from controller.planner.online import JointState, OnlinePlan, OnlinePlanner
from controller.planner.profiles import PLAN_FRACTION
from controller.planner.rates import MAX_PAYLOAD_RATE
from controller.rotation import angle_between, quat_apply, quat_from_axis_angle, quat_from_euler, quat_multiply

RIGS = ("config/camera_gimbal.toml", "config/attitude_rig.toml")
RATE_TOL = 1e-9  # relative: ruckig's profiles are exact, sampled at 1 kHz
JERK_TOL = 1e-6  # relative: jerk by differences of acceleration
POS_TOL = 1e-9  # rad
LOCK_OFFSETS = (0.0, 1e-12, -1e-12, 1e-9, -1e-9, 1e-6, -1e-6)


@pytest.fixture(scope="module", params=RIGS, ids=("camera", "attitude"))
def rig(request, project_root):
    return load_rig(project_root / request.param)


@pytest.fixture(scope="module")
def online(rig):
    return Planner.from_config(rig).online()


@functools.lru_cache(maxsize=None)
def _cached(name):
    """(rig, OnlinePlanner) by rig name, for hypothesis tests (which take no fixtures)."""
    root = Path(__file__).resolve().parents[2]
    rig = next(r for r in (load_rig(root / path) for path in RIGS) if r.name == name)
    return rig, Planner.from_config(rig).online()


# --- drawing states and targets ------------------------------------------------------------------


def _lock_angle(rig, rng, offset=None):
    """A middle-joint angle at (or `offset` rad from) a lock, inside the limits."""
    g, lim = rig.gimbal, rig.limits
    offset = rng.choice(LOCK_OFFSETS) if offset is None else offset
    for base in rng.permutation([0.0, math.pi, -math.pi, 2 * math.pi]):
        x = -g.alpha + base + offset
        if lim.low[1] <= x <= lim.high[1]:
            return float(x)
    return None  # the rig cannot reach its lock (the camera gimbal's roll is limited to +-45°)


def _feasible_rates(rng, lim, scale):
    """Velocity and acceleration a commanded state can have: inside the limits, and an
    acceleration that still lets the velocity level off before its limit."""
    v = rng.uniform(-1, 1, 3) * lim.velocity * scale * PLAN_FRACTION
    a = rng.uniform(-1, 1, 3) * lim.acceleration * scale * PLAN_FRACTION
    room = np.sqrt(2 * lim.jerk * PLAN_FRACTION * np.maximum(lim.velocity * PLAN_FRACTION - np.abs(v), 0.0)) * 0.999
    a = np.where(np.sign(a) == np.sign(v), np.clip(a, -room, room), a)
    return v, a


def _draw_case(rng, rig, online):
    """(label, state, target quaternion | None, omega | None) of every kind the live loop meets."""
    g, lim = rig.gimbal, rig.limits
    lo, hi = np.maximum(lim.low, -2 * np.pi), np.minimum(lim.high, 2 * np.pi)
    kind = rng.choice(["rest", "moving", "from a plan", "lock state", "near a stop", "lock target", "outside", "arrive", "rate",
                       "rate at lock", "rate near a stop"])
    th = rng.uniform(lo, hi)
    v, a = _feasible_rates(rng, lim, 0.0 if kind == "rest" else rng.choice([0.2, 0.6, 1.0]))
    if kind == "from a plan":  # a state the controller really commands
        p = online.to_orientation(JointState(th, np.zeros(3), np.zeros(3)), g.forward(rng.uniform(lo, hi)))
        th, v, a = p.sample(rng.uniform(0, p.duration))
    if kind in ("lock state", "rate at lock"):
        x = _lock_angle(rig, rng)
        if x is not None:
            th[1] = x
    if kind in ("near a stop", "rate near a stop"):
        j = int(rng.integers(0, 3))
        side = rng.choice([-1.0, 1.0])
        th[j] = (lim.high[j] if side > 0 else lim.low[j]) - side * rng.uniform(0.0, 0.3)
        v[j] = side * abs(v[j])
        a[j] = 0.0
    state = JointState(th, v, a)
    target = g.forward(rng.uniform(lo, hi))
    omega = None
    if kind == "lock target":
        t = rng.uniform(lo, hi)
        x = _lock_angle(rig, rng)
        if x is not None:
            t[1] = x
        target = g.forward(t)
    elif kind == "outside":
        target = rng.normal(size=4)
        target /= np.linalg.norm(target)
    elif kind == "arrive":
        omega = rng.normal(size=3) * rng.choice([0.2, 1.0, 5.0])
    elif kind.startswith("rate"):
        target, omega = None, rng.normal(size=3) * rng.choice([0.2, 1.0, 5.0])
    return kind, state, target, omega


def _plan(online, state, target, omega):
    return online.to_rate(state, omega) if target is None else online.to_orientation(state, target, omega)


def _describe(state, target, omega):
    return (f"state=JointState(np.array({state.theta.tolist()}), np.array({state.theta_dot.tolist()}), "
            f"np.array({state.theta_ddot.tolist()})), target={None if target is None else np.asarray(target).tolist()}, "
            f"omega={None if omega is None else np.asarray(omega).tolist()}")


# --- the invariants -------------------------------------------------------------------------------


def _feasible_start(lim, state):
    v, a = np.asarray(state.theta_dot), np.asarray(state.theta_ddot)
    level = np.abs(v) + np.where(np.sign(a) == np.sign(v), a * a / (2 * lim.jerk * PLAN_FRACTION), 0.0)
    return bool(np.all(np.abs(a) <= lim.acceleration * PLAN_FRACTION) and np.all(level <= lim.velocity * PLAN_FRACTION * (1 + 1e-12)))


def check_plan(rig, plan: OnlinePlan, state, target=None, omega=None, label=""):
    """Every invariant of one re-plan, sampled at 1 kHz over the plan and after it."""
    lim, g = rig.limits, rig.gimbal
    why = f"{label}: {_describe(state, target, omega)} -> {plan!r}"
    T = plan.duration
    assert math.isfinite(T) and T >= 0.0, why
    # 1 kHz over the first 3 s and half a second past the end; then coarsely to long after it (a
    # rate plan runs on at its rates, braking at the stops, for as long as the stops allow).
    dense = np.arange(int(math.ceil((min(T, 3.0) + 0.5) * 1000)) + 1) / 1000.0
    t = np.concatenate((dense, np.linspace(dense[-1], T + 30.0, 2000)[1:]))
    n = dense.shape[0]
    th, thd, thdd = plan.sample(t)
    assert np.all(np.isfinite(th)) and np.all(np.isfinite(thd)) and np.all(np.isfinite(thdd)), why
    # Continuity with the start state: position, velocity and acceleration.
    assert np.array_equal(th[0], state.theta) and np.array_equal(thd[0], state.theta_dot), why
    assert np.array_equal(thdd[0], state.theta_ddot), why
    e = 1e-6
    p1, v1, a1 = plan.sample(e)
    assert np.allclose(p1, state.theta + state.theta_dot * e, atol=1e-9), why
    assert np.allclose(v1, state.theta_dot + state.theta_ddot * e, atol=1e-6), why
    assert np.allclose(a1, state.theta_ddot, atol=lim.jerk.max() * e * 1.01), why
    # Rate limits at 1 kHz (jerk by differences of the acceleration).
    if _feasible_start(lim, state):
        assert np.all(np.abs(thd) <= lim.velocity * (1 + RATE_TOL)), (why, np.abs(thd).max(0) / lim.velocity)
        assert np.all(np.abs(thdd) <= lim.acceleration * (1 + RATE_TOL)), (why, np.abs(thdd).max(0) / lim.acceleration)
    jerk = np.diff(thdd[:n], axis=0) / np.diff(dense)[:, None]
    assert np.all(np.abs(jerk) <= lim.jerk * (1 + JERK_TOL)), (why, np.abs(jerk).max(0) / lim.jerk)
    # One motion throughout, across `duration` too: position, velocity and acceleration agree with
    # each other between every two 1 kHz samples (trapezoid rule, whose error a jerk switch inside
    # an interval bounds by jerk dt^3 / 6 and jerk dt^2 / 2).
    dt = np.diff(dense)[:, None]
    assert np.all(np.abs(np.diff(th[:n], axis=0) - 0.5 * (thd[:n - 1] + thd[1:n]) * dt) <= lim.jerk * dt ** 3 / 6), why
    assert np.all(np.abs(np.diff(thd[:n], axis=0) - 0.5 * (thdd[:n - 1] + thdd[1:n]) * dt) <= lim.jerk * dt ** 2 / 2), why
    # Never past a stop (a start outside the limits only moves back in), unless it cannot stop in time.
    lo = np.minimum(lim.low, state.theta) - POS_TOL - plan.overshoot
    hi = np.maximum(lim.high, state.theta) + POS_TOL + plan.overshoot
    assert np.all(th >= lo) and np.all(th <= hi), (why, (lo - th).max(0), (th - hi).max(0))
    if plan.overshoot.any():
        assert any("cannot stop before its stop" in n for n in plan.notes), why
    if plan.kind == "orientation":
        end = plan.sample(T)
        assert np.array_equal(end[0], plan.end_theta), why
        assert np.allclose(end[1], plan.end_theta_dot, atol=1e-9), why
        if omega is None:
            assert not plan.end_theta_dot.any() and np.all(thd[-1] == 0.0), why
        assert angle_between(g.forward(plan.end_theta), plan.target_q) < 1e-9, why
        if target is not None and not plan.clamped:
            assert angle_between(g.forward(plan.end_theta), np.asarray(target)) < 1e-9, why  # the end reached exactly
        if plan.clamped:
            assert len(plan.notes) >= 1 and "outside the limits" in plan.notes[0] and "\n" not in plan.notes[0], why
        assert lim.contains(plan.end_theta, tol=1e-12), why
    return th, thd, thdd


def _own_time(rig, j, state, x, v_end=0.0):
    """One joint's own time-optimal ruckig duration from its state to rest (or v_end) at x."""
    lim = rig.limits
    calc, tr, inp = ruckig.Ruckig(1), ruckig.Trajectory(1), ruckig.InputParameter(1)
    inp.current_position, inp.current_velocity = [float(state.theta[j])], [float(state.theta_dot[j])]
    inp.current_acceleration = [float(state.theta_ddot[j])]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [float(x)], [float(v_end)], [0.0]
    inp.max_velocity = [float(lim.velocity[j] * PLAN_FRACTION)]
    inp.max_acceleration = [float(lim.acceleration[j] * PLAN_FRACTION)]
    inp.max_jerk = [float(lim.jerk[j] * PLAN_FRACTION)]
    calc.calculate(inp, tr)
    return tr.duration


def _synced_time(rig, state, end_theta, end_rates):
    """Bare ruckig's time-synchronised duration from the state to (end_theta, end_rates, 0)."""
    lim = rig.limits
    calc, tr, inp = ruckig.Ruckig(3), ruckig.Trajectory(3), ruckig.InputParameter(3)
    inp.current_position, inp.current_velocity = state.theta.tolist(), state.theta_dot.tolist()
    inp.current_acceleration = state.theta_ddot.tolist()
    inp.target_position, inp.target_velocity = np.asarray(end_theta).tolist(), np.asarray(end_rates).tolist()
    inp.target_acceleration = [0.0, 0.0, 0.0]
    inp.max_velocity = (lim.velocity * PLAN_FRACTION).tolist()
    inp.max_acceleration = (lim.acceleration * PLAN_FRACTION).tolist()
    inp.max_jerk = (lim.jerk * PLAN_FRACTION).tolist()
    calc.calculate(inp, tr)
    return tr.duration


# --- seeded randomised invariants -------------------------------------------------------------------


@pytest.mark.parametrize("seed", [1, 2])
def test_randomised_replans_keep_every_invariant(rig, online, seed):
    rng = np.random.default_rng(seed)
    kinds = {}
    for i in range(1000):
        kind, state, target, omega = _draw_case(rng, rig, online)
        plan = _plan(online, state, target, omega)
        check_plan(rig, plan, state, target, omega, label=f"seed {seed} case {i} ({kind})")
        kinds[kind] = kinds.get(kind, 0) + 1
        if target is not None and omega is None:
            # duration no longer than the slowest joint's own time-optimal time to the chosen end
            own = max(_own_time(rig, j, state, plan.end_theta[j]) for j in range(3))
            assert plan.duration <= own + 1e-9, (f"case {i} ({kind}): {_describe(state, target, omega)}", plan.duration, own)
        elif target is not None:
            # arriving with a rate, the joints must reach the end state together: ruckig's
            # synchronised time to it (which may exceed the slowest joint's own time)
            synced = _synced_time(rig, state, plan.end_theta, plan.end_theta_dot)
            assert plan.duration <= synced + 1e-9, (f"case {i} ({kind}): {_describe(state, target, omega)}", plan.duration, synced)
    assert len(kinds) == 11


def test_replanning_every_tick_along_a_moving_target(rig, online):
    """The live loop: re-plan from the commanded state at every 200 Hz tick to a target that moves;
    the stitched commanded trajectory keeps every limit at 1 kHz and ends on the last target."""
    g, lim = rig.gimbal, rig.limits
    rng = np.random.default_rng(5)
    state = JointState(np.clip(np.zeros(3), lim.low, lim.high), np.zeros(3), np.zeros(3))
    samples = []
    axis = rng.normal(size=3)
    q0 = g.forward(np.array([0.3, 0.2, 0.1]))
    for k in range(300):
        target = quat_multiply(quat_from_axis_angle(axis, 0.6 * math.sin(2 * math.pi * 0.5 * k / 200)), q0)
        plan = online.to_orientation(state, target)
        tick = plan.sample(np.arange(1, 6) / 1000.0)
        samples.append(np.stack(tick, axis=1))
        state = JointState(*(x[-1] for x in tick))
    stitched = np.concatenate(samples)  # (N, 3 quantities, 3 joints) at 1 kHz
    assert np.all(np.abs(stitched[:, 1]) <= lim.velocity * (1 + RATE_TOL))
    assert np.all(np.abs(stitched[:, 2]) <= lim.acceleration * (1 + RATE_TOL))
    assert np.all(np.abs(np.diff(stitched[:, 2], axis=0)) * 1000 <= lim.jerk * (1 + JERK_TOL))
    assert np.all(lim.contains(stitched[:, 0], tol=POS_TOL))
    final = online.to_orientation(state, target)
    assert angle_between(g.forward(final.end_theta), target) < 1e-9


# --- hypothesis -------------------------------------------------------------------------------------

fraction3 = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(["camera-gimbal", "attitude-rig"]), where=fraction3, speed=fraction3, accel=fraction3,
       euler=st.lists(st.floats(-3.2, 3.2, allow_nan=False), min_size=3, max_size=3),
       lock=st.sampled_from([None] + list(LOCK_OFFSETS)), arrive=st.booleans())
@example(name="attitude-rig", where=[0.0, 0.0, -0.9999999999999999], speed=[0.0] * 3, accel=[0.0] * 3, euler=[0.0] * 3,
         lock=None, arrive=False)  # already there, one ulp from -2 pi: a plan of 0 s
def test_orientation_replan_properties(name, where, speed, accel, euler, lock, arrive):
    rig, online = _cached(name)
    lim = rig.limits
    lo, hi = np.maximum(lim.low, -2 * np.pi), np.minimum(lim.high, 2 * np.pi)
    th = lo + (np.array(where) + 1) / 2 * (hi - lo)
    v = np.array(speed) * lim.velocity * PLAN_FRACTION
    room = np.sqrt(2 * lim.jerk * PLAN_FRACTION * (lim.velocity * PLAN_FRACTION - np.abs(v))) * 0.999
    a = np.array(accel) * lim.acceleration * PLAN_FRACTION
    a = np.where(np.sign(a) == np.sign(v), np.clip(a, -room, room), a)
    target = quat_from_euler(np.array(euler), "ZYX")
    if lock is not None:
        x = _lock_angle(rig, np.random.default_rng(0), lock)
        if x is not None:
            th[1] = x
    omega = np.array(euler) / 3.0 if arrive else None
    state = JointState(th, v, a)
    check_plan(rig, online.to_orientation(state, target, omega), state, target, omega, label="hypothesis")


@settings(max_examples=120, deadline=None)
@given(name=st.sampled_from(["camera-gimbal", "attitude-rig"]), where=fraction3, speed=fraction3,
       omega=st.lists(st.floats(-8.0, 8.0, allow_nan=False), min_size=3, max_size=3),
       lock=st.sampled_from([None] + list(LOCK_OFFSETS)))
def test_rate_replan_properties(name, where, speed, omega, lock):
    rig, online = _cached(name)
    lim = rig.limits
    lo, hi = np.maximum(lim.low, -2 * np.pi), np.minimum(lim.high, 2 * np.pi)
    th = lo + (np.array(where) + 1) / 2 * (hi - lo)
    if lock is not None:
        x = _lock_angle(rig, np.random.default_rng(0), lock)
        if x is not None:
            th[1] = x
    state = JointState(th, np.array(speed) * lim.velocity * 0.5, np.zeros(3))
    plan = online.to_rate(state, omega)
    check_plan(rig, plan, state, None, omega, label="hypothesis rate")
    _check_rates_follow(rig, online, th, np.array(omega), plan.target_theta_dot)


@settings(max_examples=150, deadline=None)
@given(name=st.sampled_from(["camera-gimbal", "attitude-rig"]), yaw=st.floats(-1.0, 1.0),
       rate=st.floats(1e-3, MAX_PAYLOAD_RATE), sign=st.sampled_from([-1.0, 1.0]))
def test_a_yaw_rate_up_to_the_largest_allowed_turns_only_the_yaw_joint(name, yaw, rate, sign):
    """With roll and pitch at 0 a payload rate about the base's z axis is the yaw joint's alone,
    however fast (up to MAX_PAYLOAD_RATE): no rounding of it reaches the other joints, and a rate
    past that bound is refused, naming omega (a yaw rate of 1e308 rad/s overflowed the rate solve
    and drove the camera's roll and pitch to their stops; one of 1e18 rad/s turned a rounding
    error into a full-rate roll)."""
    rig, online = _cached(name)
    lim = rig.limits
    lo, hi = max(lim.low[0], -2 * np.pi), min(lim.high[0], 2 * np.pi)
    state = JointState(np.array([lo + (yaw + 1) / 2 * (hi - lo), 0.0, 0.0]), np.zeros(3), np.zeros(3))
    with np.errstate(all="raise"):
        rates = online.to_rate(state, np.array([0.0, 0.0, sign * rate])).target_theta_dot
    assert np.all(np.abs(rates) <= lim.velocity * PLAN_FRACTION * (1 + 1e-12)), rates
    assert np.abs(rates[1:]).max() <= 1e-12 * lim.velocity.max(), rates
    assert rates[0] * sign > 0 or abs(rates[0]) <= 1e-12, rates
    for too_fast in (np.nextafter(MAX_PAYLOAD_RATE, np.inf), 1e18, 1e308):
        with pytest.raises(ValueError, match="omega: at most"):
            online.to_rate(state, np.array([0.0, 0.0, sign * too_fast]))
        with pytest.raises(ValueError, match="omega: at most"):
            online.to_orientation(state, np.array([1.0, 0.0, 0.0, 0.0]), omega=np.array([0.0, sign * too_fast, 0.0]))


# --- rates ----------------------------------------------------------------------------------------


def _check_rates_follow(rig, online, theta, omega, rates):
    """The commanded joint rates follow omega where the joint rates allow (exactly), else keep
    the boresight's rate where that fits (the roll about it as close as an LP oracle finds), and
    never exceed the limits."""
    lim, g = rig.limits, rig.gimbal
    why = f"theta={theta.tolist()} omega={omega.tolist()} rates={rates.tolist()}"
    vmax = lim.velocity * PLAN_FRACTION
    assert np.all(np.isfinite(rates)) and np.all(np.abs(rates) <= vmax * (1 + 1e-12)), why
    J = g.jacobian(theta)
    got = J @ rates
    # Exactly where J^-1 omega fits (checked with a least-squares solve that stays finite).
    exact, *_ = np.linalg.lstsq(J, omega, rcond=None)
    if np.linalg.cond(J) < 1e8 and np.all(np.abs(exact) <= vmax * (1 - 1e-9)):
        assert np.allclose(got, omega, atol=1e-9), why
        return
    b = quat_apply(g.forward(theta), rig.boresight)
    P = np.eye(3) - np.outer(b, b)
    # Oracle: is there u in the box with P J u = P omega? Then the pointing is kept, and the roll
    # error |b.(J u - omega)| is the least the LP finds.
    A = P @ J
    res = linprog(c=np.r_[np.zeros(3), 1.0],
                  A_ub=np.vstack((np.r_[b @ J, -1.0], np.r_[-(b @ J), -1.0])), b_ub=np.array([b @ omega, -(b @ omega)]),
                  A_eq=np.hstack((A, np.zeros((3, 1)))), b_eq=P @ omega,
                  bounds=[(-v, v) for v in vmax] + [(0, None)], method="highs")
    if res.status == 0 and np.linalg.cond(J) < 1e6:
        assert np.allclose(P @ got, P @ omega, atol=1e-7), why  # the boresight's rate kept
        assert abs(b @ (got - omega)) <= res.fun + 1e-7, (why, res.fun)


def test_rate_follows_omega_at_the_current_pose(rig, online):
    rng = np.random.default_rng(3)
    lim, g = rig.limits, rig.gimbal
    exact = 0
    for i in range(300):
        th = rng.uniform(np.maximum(lim.low, -2 * np.pi), np.minimum(lim.high, 2 * np.pi))
        omega = rng.normal(size=3) * rng.choice([0.3, 1.0, 6.0])
        plan = online.to_rate(JointState(th, np.zeros(3), np.zeros(3)), omega)
        _check_rates_follow(rig, online, th, omega, plan.target_theta_dot)
        if np.allclose(g.jacobian(th) @ plan.target_theta_dot, omega, atol=1e-9):
            exact += 1
            assert np.allclose(plan.omega, omega, atol=1e-9)
            if plan.end_theta_dot.any():  # not braking at a stop: the ramp ends on the rates
                assert np.allclose(plan.sample(plan.duration)[1], plan.target_theta_dot, atol=1e-9)
        else:
            assert plan.notes and "rate limited" in plan.notes[0]
    assert exact > 50


def test_rate_at_the_lock_has_no_spike(project_root):
    """On the attitude rig at (and within 1e-12..1e-6 rad of) its lock, any rate is followed as
    far as the joint rates allow: finite, inside the limits, pointing along the pitch direction
    kept, and no rate spike from the ill-conditioned inverse."""
    rig = load_rig(project_root / "config/attitude_rig.toml")
    online = Planner.from_config(rig).online()
    g, lim = rig.gimbal, rig.limits
    rng = np.random.default_rng(4)
    for offset in LOCK_OFFSETS:
        for _ in range(30):
            th = np.array([rng.uniform(-3, 3), -g.alpha + math.pi + offset, rng.uniform(-3, 3)])
            omega = rng.normal(size=3)
            state = JointState(th, np.zeros(3), np.zeros(3))
            plan = online.to_rate(state, omega)
            th_s, thd_s, _ = check_plan(rig, plan, state, None, omega, label=f"lock {offset}")
            assert np.all(np.abs(thd_s) <= lim.velocity * (1 + RATE_TOL))
            # The pitch joint can always turn the boresight: its share of omega is followed.
            c2 = g.jacobian(th)[:, 1]
            wanted = c2 @ omega
            if abs(wanted) < 0.5 * lim.velocity[1]:
                assert abs(c2 @ (g.jacobian(th) @ plan.target_theta_dot) - wanted) < 0.05 * max(abs(wanted), 0.1)
            _check_rates_follow(rig, online, th, omega, plan.target_theta_dot)


def test_a_joint_target_is_reached_at_rest_inside_the_limits(rig, online):
    """to_joints (home, a park pose): from every kind of state the live loop meets, to rest at the
    joint target clipped into the limits, every invariant kept, as soon as its slowest joint can."""
    rng = np.random.default_rng(5)
    lim = rig.limits
    lo, hi = np.maximum(lim.low, -2 * np.pi), np.minimum(lim.high, 2 * np.pi)
    for i in range(300):
        kind, state, _, _ = _draw_case(rng, rig, online)
        goal = rng.uniform(lo - 0.5, hi + 0.5)                  # some beyond a stop
        plan = online.to_joints(state, goal)
        label = f"case {i} ({kind}) to joints {goal.tolist()}"
        check_plan(rig, plan, state, label=label)
        want = np.clip(goal, lim.low, lim.high)
        th, thd, _ = plan.sample(plan.duration + 1.0)
        assert plan.kind == "joints" and not plan.clamped, label
        assert np.allclose(th, want, atol=1e-9) and np.array_equal(plan.end_theta, want) and not thd.any(), label
        if not plan.overshoot.any():
            own = max(_own_time(rig, j, state, want[j]) for j in range(3))
            assert plan.duration <= own + 1e-9, (label, plan.duration, own)
    with pytest.raises(ValueError, match="theta"):
        online.to_joints(JointState(np.zeros(3), np.zeros(3), np.zeros(3)), [0.0, float("nan"), 0.0])


def test_rate_towards_a_stop_brakes_to_rest_at_it(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    online = Planner.from_config(rig).online()
    g, lim = rig.gimbal, rig.limits
    th = np.radians([0.0, 30.0, 0.0])
    omega = g.jacobian(th) @ np.array([0.0, 2.0, 0.0])  # roll at 2 rad/s towards its +45° stop
    state = JointState(th, np.zeros(3), np.zeros(3))
    plan = online.to_rate(state, omega)
    th_s, thd_s, _ = check_plan(rig, plan, state, None, omega, label="rate to a stop")
    assert np.allclose(plan.target_theta_dot, [0.0, 2.0, 0.0], atol=1e-9)
    assert thd_s[:, 1].max() == pytest.approx(2.0, rel=1e-9)  # at the commanded rate until it must brake
    end = plan.sample(plan.duration + 1.0)
    assert end[0][1] == pytest.approx(lim.high[1], abs=1e-12) and np.all(end[1] == 0)
    assert th_s[:, 1].max() <= lim.high[1] + 1e-12


# --- the end the plan chooses ---------------------------------------------------------------------


def _oracle_best(rig, state, target):
    """Bare-ruckig enumeration: every end solution (both branches, whole turns -1..1 about each
    joint's value) inside the limits, timed synchronised, kept only when its motion sampled at
    1 kHz stays 1e-5 rad clear of every stop it comes within a turn of. The shortest duration."""
    g, lim = rig.gimbal, rig.limits
    best = math.inf
    calc, tr, inp = ruckig.Ruckig(3), ruckig.Trajectory(3), ruckig.InputParameter(3)
    inp.max_velocity = (lim.velocity * PLAN_FRACTION).tolist()
    inp.max_acceleration = (lim.acceleration * PLAN_FRACTION).tolist()
    inp.max_jerk = (lim.jerk * PLAN_FRACTION).tolist()
    inp.current_position, inp.current_velocity = state.theta.tolist(), state.theta_dot.tolist()
    inp.current_acceleration = state.theta_ddot.tolist()
    for sol in g.inverse(target):
        per_joint = []
        for j in range(3):
            base = sol[j] + 2 * math.pi * round((state.theta[j] - sol[j]) / (2 * math.pi))
            per_joint.append([base + 2 * math.pi * k for k in range(-1, 2) if lim.low[j] <= base + 2 * math.pi * k <= lim.high[j]])
        near = bool(np.any(state.theta - lim.low < 2 * np.pi) or np.any(lim.high - state.theta < 2 * np.pi))
        for end in (np.array(c) for c in np.array(np.meshgrid(*per_joint, indexing="ij")).reshape(3, -1).T):
            inp.target_position = end.tolist()
            calc.calculate(inp, tr)
            if near:
                ts = np.arange(0.0, tr.duration, 1e-3)
                p = np.array([tr.at_time(t)[0] for t in ts]) if ts.size else np.zeros((0, 3))
                if p.size and (np.any(p < lim.low + 1e-5) or np.any(p > lim.high - 1e-5)):
                    continue
            best = min(best, tr.duration)
    return best


def test_end_choice_is_time_optimal_against_an_enumeration(rig, online):
    """Branch and whole turns that reach the target soonest: never slower than the best end a
    full enumeration with bare ruckig finds (the old retarget's method, used as the oracle)."""
    rng = np.random.default_rng(6)
    g, lim = rig.gimbal, rig.limits
    lo, hi = np.maximum(lim.low, -2 * np.pi), np.minimum(lim.high, 2 * np.pi)
    compared = 0
    for i in range(60):
        th = rng.uniform(lo, hi)
        v, a = _feasible_rates(rng, lim, rng.choice([0.0, 0.5, 1.0]))
        state = JointState(th, v, a)
        target = g.forward(rng.uniform(lo, hi))
        plan = online.to_orientation(state, target)
        best = _oracle_best(rig, state, target)
        if math.isfinite(best):
            compared += 1
            assert plan.duration <= best + 1e-6, (f"case {i}: {_describe(state, target, None)}", plan.duration, best)
    assert compared > 45


def test_synchronised_where_it_costs_nothing(rig, online):
    """From rest to a target away from the stops, every moving joint arrives at the end together."""
    rng = np.random.default_rng(7)
    g, lim = rig.gimbal, rig.limits
    for i in range(60):
        th = rng.uniform(np.maximum(lim.low, -2) * 0.5, np.minimum(lim.high, 2) * 0.5)
        target = g.forward(th + rng.uniform(-0.5, 0.5, 3))
        plan = online.to_orientation(JointState(th, np.zeros(3), np.zeros(3)), target)
        T = plan.duration
        moved = np.abs(plan.end_theta - th) > 1e-3
        before = plan.sample(max(T - 0.002, 0.0))[1]
        assert np.all(np.abs(before[moved]) > 0.0), (i, plan)


# --- the lock -------------------------------------------------------------------------------------


def test_lock_targets_use_the_free_split_for_time(project_root):
    """A target at the attitude rig's lock (exactly and within 1e-12..1e-6 rad): reached within
    1e-9 rad, finite, no slower than the slowest joint's own time to the chosen end, and no slower
    than the same state's plan to the canonical split (t3 = 0, whole turns nearest)."""
    rig = load_rig(project_root / "config/attitude_rig.toml")
    online = Planner.from_config(rig).online()
    g = rig.gimbal
    rng = np.random.default_rng(8)
    faster = 0
    for offset in LOCK_OFFSETS:
        for base in (0.0, math.pi):
            for _ in range(12):
                t = np.array([rng.uniform(-3, 3), -g.alpha + base + offset, rng.uniform(-3, 3)])
                target = g.forward(t)
                v, a = _feasible_rates(rng, rig.limits, rng.choice([0.0, 0.5]))
                th = rng.uniform(-3, 3, 3)
                if rng.random() < 0.3:
                    th[1] = -g.alpha + base + rng.choice(LOCK_OFFSETS)  # starting at the lock too
                state = JointState(th, v, a)
                plan = online.to_orientation(state, target)
                check_plan(rig, plan, state, target, label=f"lock target {offset}")
                own = max(_own_time(rig, j, state, plan.end_theta[j]) for j in range(3))
                assert plan.duration <= own + 1e-9
                if abs(offset) <= 1e-12:
                    # The split is free (moving it by up to pi changes the orientation by < 1e-9 rad):
                    # no slower than the canonical split (t3 = 0, whole turns at their best).
                    canon = g.nearest(target, th)
                    times = [min(_own_time(rig, j, state, canon[j] + 2 * math.pi * k) for k in (-1, 0, 1)) for j in range(3)]
                    assert plan.duration <= max(times) + 1e-6, (offset, _describe(state, target, None), plan.duration, times)
                    faster += plan.duration < max(times) - 1e-3
    assert faster > 10  # the split is really used


def test_lock_states_and_targets_stay_finite_on_both_branches(project_root):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    online = Planner.from_config(rig).online()
    g = rig.gimbal
    for offset in LOCK_OFFSETS:
        for base in (0.0, math.pi, -math.pi):
            th = np.array([0.4, -g.alpha + base + offset, -0.7])
            state = JointState(th, np.array([0.5, -0.3, 0.2]), np.zeros(3))
            for target in (g.forward(th), g.forward(th + [0.5, 0.0, -0.5]), g.forward(th + [0.1, 0.2, 0.3])):
                for omega in (None, np.array([0.2, -0.1, 0.3])):
                    plan = online.to_orientation(state, target, omega)
                    check_plan(rig, plan, state, target, omega, label=f"lock {offset}")
            plan = online.to_rate(state, [0.0, 0.0, 1.0])
            check_plan(rig, plan, state, None, [0.0, 0.0, 1.0], label=f"lock rate {offset}")


# --- stops ----------------------------------------------------------------------------------------


def test_a_state_that_cannot_stop_gets_the_least_overshoot_and_a_note(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    online = Planner.from_config(rig).online()
    g, lim = rig.gimbal, rig.limits
    # roll at 40° moving at 220°/s towards its 45° stop: 220²/2/2400 = 10° to stop
    state = JointState(np.radians([0.0, 40.0, 0.0]), np.radians([0.0, 220.0, 0.0]), np.zeros(3))
    plan = online.to_orientation(state, g.forward(np.radians([0.0, 30.0, 0.0])))
    th, _, _ = check_plan(rig, plan, state, label="cannot stop")
    # The least it can pass the stop by: the turning point of full braking into a reversal (a bare
    # ruckig move to far behind), sampled finely.
    calc, tr, inp = ruckig.Ruckig(1), ruckig.Trajectory(1), ruckig.InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [state.theta[1]], [state.theta_dot[1]], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [lim.low[1]], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration = [lim.velocity[1] * PLAN_FRACTION], [lim.acceleration[1] * PLAN_FRACTION]
    inp.max_jerk = [lim.jerk[1] * PLAN_FRACTION]
    calc.calculate(inp, tr)
    braking = max(tr.at_time(t)[0][0] for t in np.arange(0.0, 0.3, 1e-5)) - lim.high[1]
    assert plan.overshoot[1] == pytest.approx(braking, abs=1e-8) and braking > 0.05
    assert th[:, 1].max() - lim.high[1] == pytest.approx(braking, abs=1e-5)  # at 1 kHz
    assert any("'roll' cannot stop before its stop" in n for n in plan.notes)
    assert np.degrees(plan.end_theta[1]) == pytest.approx(30.0)


def test_moving_into_a_stop_brakes_first_and_turns_the_other_way(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    online = Planner.from_config(rig).online()
    g, lim = rig.gimbal, rig.limits
    # yaw at 300° turning towards its +330° stop at 150°/s; target heading 40° (= 400°, past the stop)
    state = JointState(np.radians([300.0, 0.0, 0.0]), np.radians([150.0, 0.0, 0.0]), np.zeros(3))
    plan = online.to_orientation(state, g.forward(np.radians([40.0, 0.0, 0.0])))
    th, thd, _ = check_plan(rig, plan, state, label="into a stop")
    assert np.degrees(plan.end_theta[0]) == pytest.approx(40.0)  # the other way round, inside the stop
    assert th[:, 0].max() <= lim.high[0] and not plan.overshoot.any()
    assert thd[:, 0].min() < 0  # braked and reversed


def test_a_start_outside_the_limits_moves_back_in(rig, online):
    lim, g = rig.limits, rig.gimbal
    th = np.clip(np.zeros(3), lim.low, lim.high)
    j = int(np.argmin(lim.high - lim.low))
    th[j] = lim.high[j] + 0.03
    state = JointState(th, np.zeros(3), np.zeros(3))
    target = g.forward(np.clip(np.zeros(3), lim.low, lim.high))
    th_s, _, _ = check_plan(rig, online.to_orientation(state, target), state, target, label="outside")
    assert th_s[:, j].max() <= th[j] + POS_TOL


# --- the API ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("call, name", [
    (lambda o: o.to_orientation(JointState(np.zeros(2), np.zeros(3), np.zeros(3)), [1, 0, 0, 0]), "state.theta"),
    (lambda o: o.to_orientation(JointState(np.zeros(3), [0, np.nan, 0], np.zeros(3)), [1, 0, 0, 0]), "state.theta_dot"),
    (lambda o: o.to_orientation(JointState(np.zeros(3), np.zeros(3), [0, 0, np.inf]), [1, 0, 0, 0]), "state.theta_ddot"),
    (lambda o: o.to_orientation((np.zeros(3), np.zeros(3)), [1, 0, 0, 0]), "state"),
    (lambda o: o.to_orientation(JointState(np.zeros(3), np.zeros(3), np.zeros(3)), [0, 0, 0, 0]), "target_q"),
    (lambda o: o.to_orientation(JointState(np.zeros(3), np.zeros(3), np.zeros(3)), [1, 0, 0]), "target_q"),
    (lambda o: o.to_orientation(JointState(np.zeros(3), np.zeros(3), np.zeros(3)), [1, np.nan, 0, 0]), "target_q"),
    (lambda o: o.to_orientation(JointState(np.zeros(3), np.zeros(3), np.zeros(3)), "up"), "target_q"),
    (lambda o: o.to_orientation(JointState(np.zeros(3), np.zeros(3), np.zeros(3)), [1, 0, 0, 0], [0, 1]), "omega"),
    (lambda o: o.to_rate(JointState(np.zeros(3), np.zeros(3), np.zeros(3)), [0, np.nan, 1]), "omega"),
    (lambda o: o.to_rate(JointState(np.zeros(3), np.zeros(3), np.zeros(3)), None), "omega"),
    (lambda o: o.clamp([1, 0, 0, 0], [0, 0]), "reference_theta"),
])
def test_malformed_input_raises_naming_the_argument(online, call, name):
    with pytest.raises(ValueError, match=rf"^{name.replace('.', '[.]')}: "):
        call(online)


def test_plan_samples_scalars_and_arrays(rig, online):
    g, lim = rig.gimbal, rig.limits
    plan = online.to_orientation(JointState(np.zeros(3), np.zeros(3), np.zeros(3)), g.forward(np.clip([0.5, 0.3, -0.2], lim.low, lim.high)))
    one = plan.sample(0.1)
    assert all(x.shape == (3,) for x in one)
    many = plan.sample(np.array([0.0, 0.1, plan.duration, plan.duration + 5.0]))
    assert all(x.shape == (4, 3) for x in many)
    assert np.allclose(many[0][1], one[0]) and np.array_equal(many[0][2], plan.end_theta) and np.array_equal(many[0][3], plan.end_theta)
    assert plan.sample(-1.0)[0].tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="OnlinePlan.sample"):
        plan.sample(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        plan.sample(float("nan"))
    assert isinstance(online, OnlinePlanner) and plan.kind == "orientation" and not plan.clamped and plan.notes == []


def test_arriving_with_an_angular_velocity(project_root):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    online = Planner.from_config(rig).online()
    g = rig.gimbal
    rng = np.random.default_rng(12)
    for i in range(40):
        state = JointState(rng.uniform(-2, 2, 3), np.zeros(3), np.zeros(3))
        end = rng.uniform(-2, 2, 3)
        end[1] = np.clip(end[1], -1.0, 1.0)  # away from the lock, where J^-1 omega is modest
        omega = rng.normal(size=3) * 0.3
        plan = online.to_orientation(state, g.forward(end), omega)
        check_plan(rig, plan, state, g.forward(end), omega, label=f"arrive {i}")
        assert np.allclose(g.jacobian(plan.end_theta) @ plan.end_theta_dot, omega, atol=1e-9)
        assert np.allclose(plan.omega, omega, atol=1e-9)


def test_retarget_is_the_online_plan_at_1_khz(project_root):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    planner = Planner.from_config(rig)
    g = rig.gimbal
    state = (np.array([0.3, -0.2, 1.0]), np.array([1.0, 0.5, -2.0]), np.array([5.0, 0.0, -10.0]))
    target = g.forward(np.array([-1.0, 0.7, 0.2]))
    traj, report = planner.retarget(state, target)
    plan = planner.online().to_orientation(state, target)
    assert traj.duration == pytest.approx(plan.duration, abs=1e-12)
    assert np.allclose(np.diff(traj.t)[:-1], 1e-3)
    th, thd, thdd = plan.sample(traj.t)
    assert np.allclose(traj.theta, th, atol=1e-12) and np.allclose(traj.theta_dot, thd, atol=1e-12)
    assert np.array_equal(traj.theta[0], state[0]) and np.array_equal(traj.theta[-1], plan.end_theta)
    assert report.notes[0].startswith("retarget by ruckig")
    # new limits on the same planner are planned with at once (its online planner is rebuilt)
    lim = rig.limits
    planner.limits = Limits(np.array([[-4.0, 4.0], [-0.5, 0.5], [-4.0, 4.0]]), lim.velocity, lim.acceleration, lim.jerk)
    with pytest.raises(UnreachableError, match="pitch"):
        planner.retarget((np.zeros(3), np.zeros(3), np.zeros(3)), target)
    with pytest.raises(UnreachableError):
        cam = load_rig(project_root / "config/camera_gimbal.toml")
        Planner.from_config(cam).retarget((np.zeros(3), np.zeros(3), np.zeros(3)), quat_from_euler([0, 0, -1.4], "ZYX"))


# --- sampling ---------------------------------------------------------------------------------------


def test_vectorised_sampling_matches_ruckig(rig, online):
    """OnlinePlan.sample on an array (numpy over the profiles' segments) equals the scalar sample
    (ruckig's at_time), over the plan, its governed tail and the times around them."""
    rng = np.random.default_rng(14)
    for i in range(120):
        kind, state, target, omega = _draw_case(rng, rig, online)
        plan = _plan(online, state, target, omega)
        t = np.concatenate((rng.uniform(-0.1, plan.duration + 5.0, 60), [0.0, plan.duration, plan.duration + 1e-9]))
        many = plan.sample(t)
        one = np.array([np.stack(plan.sample(x)) for x in t])  # (n, 3 quantities, 3 joints)
        for k in range(3):
            assert np.allclose(many[k], one[:, k], atol=1e-9, rtol=1e-12), (i, kind, k)
