"""A multi-turn joint behind a spin too fast for it (issue 12, point 2): it may take another whole
turn of its reference (the same attitude) when chasing that copy costs clearly less error than the
one it is behind (chain.sooner_turn), as a follower that sees only the present ends up doing when it
takes the nearest copy. Constructed chases, and seeded generated fast-rotation logs on the attitude
rig (every joint of that rig spans hundreds of turns) against the causal baseline."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.planner.chain import sooner_turn
from controller.planner.joint_trajectory import measure
from sim.sensor_logs import sensor_log

DT = 0.005
VMAX, AMAX, JMAX = math.radians(250.0), math.radians(2900.0), math.radians(30000.0)


def _ahead(start_deg, rate_dps, n=400):
    """Positions [rad] (n,) a reference moving at rate_dps from start_deg, one per DT."""
    return np.radians(start_deg + rate_dps * DT * (np.arange(n) + 1.0))


def test_a_reference_running_away_is_met_on_the_turn_coming_toward_the_joint():
    # 100 deg ahead and moving away at 240 deg/s: the joint (250 deg/s) would gain 10 deg/s on it;
    # the copy a turn below comes toward it and is met in about half a second
    assert sooner_turn(0.0, 0.0, 0.0, _ahead(100.0, 240.0), DT, VMAX, AMAX, JMAX) == (-1, 400)
    assert sooner_turn(0.0, 0.0, 0.0, _ahead(-100.0, -240.0), DT, VMAX, AMAX, JMAX) == (1, 400)


@pytest.mark.parametrize("start, rate", [(120.0, 0.0), (100.0, -60.0), (150.0, 500.0), (100.0, 1000.0)])
def test_a_reference_no_turn_follows_better_keeps_its_turn(start, rate):
    # standing, or coming back: chasing it is the best there is; spinning away at two or four
    # times the joint's speed: every copy runs away from it alike
    assert sooner_turn(0.0, 0.0, 0.0, _ahead(start, rate), DT, VMAX, AMAX, JMAX) == (0, 0)


@settings(max_examples=60, deadline=None)
@given(p=st.floats(-10.0, 10.0), v=st.floats(-VMAX, VMAX), a=st.floats(-AMAX, AMAX), ahead=st.floats(-180.0, 180.0),
       rate=st.floats(-800.0, 800.0))
def test_the_turn_taken_mirrors_with_the_motion(p, v, a, ahead, rate):
    # the choice depends on where the reference goes relative to the joint, not on a direction
    target = p + _ahead(ahead, rate)
    k, hold = sooner_turn(p, v, a, target, DT, VMAX, AMAX, JMAX)
    k_m, hold_m = sooner_turn(-p, -v, -a, -target, DT, VMAX, AMAX, JMAX)
    assert k in (-1, 0, 1) and (k_m, hold_m) == (-k, hold)


@pytest.mark.parametrize("seed", [8, 14])
def test_on_fast_rotations_taking_the_turn_beats_the_causal_follower(rigs, plan_vs_causal, seed):
    # 20 s hand-held logs spinning faster than the joints, where a plan whose joints chased every
    # turn of their reference was worse than the baseline in p99 (1.09x and 1.02x); every limit
    # holds as well
    rig, planner = rigs["attitude_rig"]
    log = sensor_log("fast_rotation", seed, duration_s=20.0)
    (rms, p99), (base_rms, base_p99), traj, report = plan_vs_causal(rig, planner, log.t, log.q)
    assert rms <= base_rms and p99 <= base_p99, (seed, rms, base_rms, p99, base_p99)
    assert any("fell 1 turn(s) behind" in n for n in report.notes), report.notes
    usage = measure(traj, rig.limits)  # at 1 kHz, as test_follow_limits
    assert usage.worst() <= 1.005 and not usage.position_miss.any(), (seed, usage)
