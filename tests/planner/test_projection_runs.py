"""The nearest reachable attitude chosen along runs of a followed log (projection.Runs): where the
nearest attitude jumps far in the joints (a camera's tilt from one stop to the other, its pan half
a turn round), the projection keeps to a slightly worse candidate while that costs less than the
swing. The cheapest path (a blocked Viterbi pass) is the cheapest of all paths; the chosen path
never costs more than the per-sample nearest ones, and is bit for bit that path where it never
jumps; a long projection goes in parts of whole runs; and on hand-held logs out of the camera's
reach the followed reference swings stop to stop less often and the plan gains on the causal
baseline."""
import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.planner.feasibility import inner_limits
from controller.planner.follow import joint_reference
from controller.planner.projection import CHUNK_ROWS, Runs, cheapest_path, crossing_cost, project_into_limits
from controller.rotation import angle_between
from sim.sensor_logs import sensor_log

DT = 1.0 / 200.0


@pytest.fixture(scope="module")
def camera(rigs):
    rig, planner = rigs["camera_gimbal"]
    return rig, planner, inner_limits(rig.limits)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 6), st.integers(1, 3), st.integers(1, 7), st.integers(0, 2**31 - 1))
def test_the_cheapest_path_costs_the_least_of_all_paths_for_any_block(n, C, block, seed):
    rng = np.random.default_rng(seed)
    step = rng.random((n - 1, C, C)) * (rng.random((n - 1, C, C)) < 0.6) * 3.0
    stay = rng.random((n, C))
    stay[rng.random((n, C)) < 0.2] = np.inf  # candidates that do not exist at a sample
    stay[:, 0] = np.minimum(stay[:, 0], 1.0)  # (one always does)
    first, last = stay[0].copy(), rng.random(C)

    def cost(path):
        return first[path[0]] + sum(step[k - 1][path[k - 1], path[k]] + stay[k][path[k]] for k in range(1, n)) + \
            last[path[-1]]
    best = min(cost(p) for p in itertools.product(range(C), repeat=n))
    total, path = cheapest_path(first, step, stay, last, block)
    assert path.shape == (n,)
    assert total == pytest.approx(best, abs=1e-12)
    assert cost(path) == pytest.approx(best, abs=1e-12)


def test_a_step_the_joints_cover_in_one_sample_costs_nothing_and_a_swing_costs_its_time():
    v = np.radians([240.0, 240.0, 240.0])
    a = np.zeros(3)
    near = np.array([0.9, -0.9, 0.5]) * v * DT
    assert crossing_cost(a, near, 0.3, 0.4, v, DT) == 0.0
    # a half-turn swing of the tilt with the pan: 0.75 s at 240 deg/s, through attitudes up to pi off
    far = np.radians([177.0, 0.0, -180.0])
    cost = crossing_cost(a, far, 0.78, 0.79, v, DT)
    excess = np.pi / v[2] - DT
    assert cost == pytest.approx(excess * (0.79 ** 2 + 0.79 * np.pi + np.pi ** 2) / 3.0)
    assert crossing_cost(a, 0.5 * far, 0.78, 0.79, v, DT) < cost  # a shorter swing costs less


def _model_cost(gimbal, theta, q, v, enter=None, leave=None):
    """What Runs prices a projected run at: squared error angles times dt, plus its crossings."""
    err = angle_between(gimbal.forward(theta), q)
    total = float(np.sum(err * err) * DT + crossing_cost(theta[:-1], theta[1:], err[:-1], err[1:], v, DT).sum())
    if enter is not None:
        total += float(crossing_cost(enter, theta[0], 0.0, err[0], v, DT))
    if leave is not None:
        total += float(crossing_cost(theta[-1], leave, err[-1], 0.0, v, DT))
    return total


@settings(max_examples=60, deadline=None)
@given(st.floats(46.0, 120.0), st.floats(0.0, 40.0), st.floats(0.2, 3.0), st.floats(-150.0, 150.0),
       st.floats(-40.0, 130.0), st.floats(-120.0, 120.0), st.floats(-120.0, 120.0))
def test_along_a_run_out_of_reach_the_projection_never_costs_more_than_the_nearest_attitudes(
        camera, roll_deg, wobble_deg, hz, yaw_deg, pitch_deg, yaw_rate, pitch_rate):
    # the camera rolled past its stop (out of reach) while it pans and tilts: the nearest attitude
    # may jump from one tilt stop to the other; the run's choice costs no more than it, and where
    # it never jumps it is the nearest attitude itself
    rig, _, limits = camera
    gimbal = rig.gimbal
    t = np.arange(0.0, 2.0, DT)
    ref = np.stack((np.radians(yaw_deg + yaw_rate * t),
                    np.radians(-roll_deg + wobble_deg * np.sin(2 * np.pi * hz * t)),
                    np.radians(pitch_deg + pitch_rate * t)), axis=1)
    # (away from the pan's stops: a joint held at a stop is solved again after the pass, which
    # prices it by an upper bound of its error)
    assume(np.abs(ref[:, 0]).max() < limits.high[0] - 0.1)
    q = gimbal.forward(ref)
    v = limits.velocity
    runs = Runs(DT, v, [(0, t.size)], [None], [None])
    nearest = project_into_limits(gimbal, q, ref, limits)
    chosen = project_into_limits(gimbal, q, ref, limits, runs=runs)
    assert limits.contains(chosen, tol=1e-9).all()
    plain = _model_cost(gimbal, nearest, q, v)
    assert _model_cost(gimbal, chosen, q, v) <= plain * (1.0 + 1e-9) + 1e-12
    if crossing_cost(nearest[:-1], nearest[1:], 0.0, 0.0, v, DT).max() == 0.0:
        np.testing.assert_array_equal(chosen, nearest)


@pytest.mark.parametrize("kind,seed", [("mixed", 3), ("mixed", 5), ("mixed", 8), ("winding_gaps", 11),
                                       ("slow_rotation", 3), ("fast_rotation", 2), ("slow_rotation", 1)])
def test_on_hand_held_logs_out_of_reach_the_followed_reference_swings_stop_to_stop_less_often(camera, kind, seed):
    # generated logs whose nearest attitude jumps from one tilt stop to the other (a half-turn
    # swing of the tilt between neighbouring samples): the followed reference keeps to the cheaper
    # candidate, and swings fewer times than the per-sample nearest attitudes of the same samples
    rig, planner, limits = camera
    log = sensor_log(kind, seed, 20.0)
    ref, theta, _, _, projected, _ = joint_reference(planner, log.t, log.q)
    nearest = theta.copy()
    nearest[projected] = project_into_limits(rig.gimbal, ref.q[projected], theta[projected], limits)
    both = ref.valid[1:] & ref.valid[:-1]

    def swings(th):
        return int((np.abs(np.diff(th[:, 2]))[both] > 0.5 * np.pi).sum())
    assert swings(theta) < swings(nearest), (swings(theta), swings(nearest))


@pytest.mark.parametrize("kind,seed", [("mixed", 3), ("mixed", 5), ("mixed", 8), ("winding_gaps", 11),
                                       ("slow_rotation", 3)])
def test_on_hand_held_logs_out_of_reach_the_plan_gains_on_the_causal_baseline(camera, plan_vs_causal, kind, seed):
    # these logs were 0.75-0.91x the baseline's RMS while the projection jumped with the nearest
    # attitude; keeping to the cheaper path they are 0.63-0.82x
    rig, planner, _ = camera
    log = sensor_log(kind, seed, 20.0)
    plan, base, _, _ = plan_vs_causal(rig, planner, log.t, log.q)
    assert plan[0] <= 0.85 * base[0], (plan, base)
    assert plan[1] <= 1.0 * base[1], (plan, base)


def test_a_long_projection_goes_in_parts_of_whole_runs_and_comes_out_as_in_one(camera):
    # more rows than the projection takes at once: each part holds whole runs, so every run comes
    # out as it does on its own; a run longer than a part keeps the nearest attitudes
    rig, _, limits = camera
    gimbal = rig.gimbal
    lengths = [9000, 20000, 15000, CHUNK_ROWS + 10]
    t = np.arange(sum(lengths)) * DT
    # rolled 70-110 deg (out of reach) while the tilt swings past both its stops: the nearest
    # attitude jumps from one tilt stop to the other
    ref = np.stack((np.sin(0.4 * t), np.radians(-90.0 + 20.0 * np.sin(1.3 * t)),
                    np.radians(45.0 + 100.0 * np.sin(0.7 * t))), axis=1)
    q = gimbal.forward(ref)
    edges = np.concatenate(([0], np.cumsum(lengths)))
    bounds = list(zip(edges[:-1].tolist(), edges[1:].tolist()))
    runs = Runs(DT, limits.velocity, bounds, [None] * len(bounds), [None] * len(bounds))
    out = project_into_limits(gimbal, q, ref, limits, runs=runs)
    for a, b in bounds[:-1]:
        alone = project_into_limits(gimbal, q[a:b], ref[a:b], limits, runs=Runs(DT, limits.velocity, [(0, b - a)],
                                                                                [None], [None]))
        np.testing.assert_array_equal(out[a:b], alone)
    a, b = bounds[-1]
    np.testing.assert_array_equal(out[a:b], project_into_limits(gimbal, q[a:b], ref[a:b], limits))
    assert not np.array_equal(out[:edges[3]], project_into_limits(gimbal, q[:edges[3]], ref[:edges[3]], limits))
