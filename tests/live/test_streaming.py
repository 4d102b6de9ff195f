"""The small per-tick pieces of live control: the rate of a stream of targets (never read from a
step), and the tick's own payload rate and vector rotation against controller.kinematics."""
from __future__ import annotations

import math
import os

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from controller.config import load_rig
from controller.live.loop import payload_rate, rotate
from controller.live.streaming import STREAM_GAP_S, TargetStream
from controller.rotation import quat_apply, quat_from_rotvec, quat_multiply

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
RIGS = [load_rig(os.path.join(ROOT, "config", f"{n}.toml")) for n in ("camera_gimbal", "attitude_rig")]
vec = arrays(np.float64, (3,), elements=st.floats(-4, 4))


def test_a_steady_stream_gives_its_rate_and_a_deadline():
    rng = np.random.default_rng(5)
    for _ in range(20):
        omega = rng.uniform(-2, 2, 3)
        q0 = quat_from_rotvec(rng.uniform(-2, 2, 3))
        stream = TargetStream()
        out = [stream.update(quat_multiply(quat_from_rotvec(omega * k * 0.02), q0), k * 0.02) for k in range(5)]
        assert out[0][0] is None and out[1][0] is None            # a rate needs three targets
        for k, (w, until) in enumerate(out[2:], 2):
            assert np.allclose(w, omega, atol=1e-9)
            assert k * 0.02 < until < k * 0.02 + 0.1


def test_a_step_a_pause_or_repeats_are_never_read_as_a_rate():
    q = [quat_from_rotvec([0, 0, a]) for a in (0.0, 0.0, 0.0, 0.5, 0.5, 1.0)]
    stream = TargetStream()
    got = [stream.update(qk, 0.02 * k)[0] for k, qk in enumerate(q)]
    assert all(g is None for g in got)                          # repeats, then steps: no stream
    stream = TargetStream()
    for k in range(4):
        w, _ = stream.update(quat_from_rotvec([0, 0, 0.01 * k]), 0.02 * k)
    assert w is not None
    w, until = stream.update(quat_from_rotvec([0, 0, 0.05]), 0.06 + STREAM_GAP_S + 0.01)   # after a pause
    assert w is None and until == math.inf
    stream.update(quat_from_rotvec([0, 0, 0.06]), 0.4)
    w, _ = stream.update(quat_from_rotvec([0, 0, 0.5]), 0.42)  # a jump ten times the last rate
    assert w is None


@given(vec, vec)
def test_the_ticks_payload_rate_and_rotation_match_the_kinematics(theta, theta_dot):
    for cfg in RIGS:
        assert np.allclose(payload_rate(cfg.gimbal.axes, theta, theta_dot), cfg.gimbal.jacobian(theta) @ theta_dot)
        q = cfg.gimbal.forward(theta)
        assert np.allclose(rotate(q, theta_dot), quat_apply(q, theta_dot))
