"""Where a log out of the camera's reach makes its nearest reachable attitude jump to the other
branch (pan and tilt half a turn each at once), the followed reference swings the pan the way round
that passes nearer the log (follow: whole turns of the projected stretches) and the plan swings the
joints together where that misses the log less (repair: a stretch's own transition gives way to the
jump's): on generated hand-held tapping logs the plan is then never worse than the causal follower
(issue 12, point 2)."""
import pytest

from controller.planner import Planner
from controller.planner.joint_trajectory import measure
from sim.sensor_logs import sensor_log


@pytest.mark.parametrize("seed", range(16))
def test_on_generated_tapping_logs_the_camera_plan_is_never_worse_than_the_causal_follower(rigs, plan_vs_causal, seed):
    # taps and turns that keep most of the log past the camera's roll stop: its nearest reachable
    # attitude switches branch now and then, which a plan swinging pan and tilt one after the
    # other, or the pan the long way round, passed 115-180 deg from the log
    # (where the repair is made both ways and spliced, the plan still keeps every limit)
    rig, _ = rigs["camera_gimbal"]
    log = sensor_log("tapping", seed, duration_s=20.0)
    planner = Planner.from_config(rig)
    (rms, p99), (base_rms, base_p99), traj, _ = plan_vs_causal(rig, planner, log.t, log.q)
    assert rms <= base_rms and p99 <= base_p99, (rms, base_rms, p99, base_p99)
    usage = measure(traj, planner.limits)
    assert usage.worst() <= 1.0 + 1e-6 and not usage.position_miss.any()
