"""The planner: orientation targets and timed orientation sequences to joint trajectories that
respect every joint limit and handle the lock (DESIGN.md, "The singularity").

    planner = Planner.from_config(load_rig("config/camera_gimbal.toml"))
    traj, report = planner.move(start_theta, target_q)          # rest to rest
    traj, report = planner.follow(times, quats, start_theta)    # a log, at the control rate
    traj, report = planner.retarget((theta, theta_dot, theta_ddot), target_q)
    plan = planner.online().to_orientation(state, target_q)     # live: re-plan every tick

Joint angles rad (outer joint first), quaternions (w, x, y, z) payload -> base, seconds.
Every trajectory is sampled at 1 kHz and slowed uniformly until no velocity, acceleration or
jerk limit is exceeded (up to interpolation round-off).
"""
from __future__ import annotations

import math

import numpy as np

from controller.kinematics import Gimbal
from controller.planner.follow import follow
from controller.planner.limits import Limits
from controller.planner.move import plan_move
from controller.planner.online import OnlinePlanner, retarget
from controller.planner.threads import one_blas_thread
from controller.planner.transitions import joint_move

__all__ = ["Planner", "MAX_FOLLOW_SPEED"]

# follow()'s max_speed at most: a log played a million times slower than recorded, far past any
# speed a replay asks for (--speed, whose grid is bounded long before); past it the speed search's
# powers of the speed overflow
MAX_FOLLOW_SPEED = 1e6


class Planner:
    """Plans joint trajectories for `gimbal` under `limits` (controller.planner.limits.Limits).

    singularity_margin: rad, free moves keep at least this far from the lock;
    rate_hz: control rate of follow() output; boresight: (3,) payload-frame pointing axis or None;
    gap_threshold_s: input gaps longer than this are bridged by a planned motion.
    """

    def __init__(self, gimbal: Gimbal, limits: Limits, singularity_margin: float = math.radians(10.0),
                 rate_hz: float = 200.0, boresight=None, gap_threshold_s: float = 0.5):
        if not isinstance(gimbal, Gimbal):
            raise ValueError(f"Planner: expected a Gimbal, got {type(gimbal).__name__}")
        if not isinstance(limits, Limits):
            raise ValueError(f"Planner: expected a Limits, got {type(limits).__name__}")
        if not (0.0 <= singularity_margin < math.pi / 4):
            raise ValueError(f"Planner: singularity_margin must be in [0, pi/4) rad, got {singularity_margin!r}")
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"Planner: rate_hz must be positive, got {rate_hz!r}")
        if not (gap_threshold_s > 0):
            raise ValueError(f"Planner: gap_threshold_s must be positive, got {gap_threshold_s!r}")
        self.gimbal = gimbal
        self.limits = limits
        self.singularity_margin = float(singularity_margin)
        self.rate_hz = float(rate_hz)
        self.gap_threshold_s = float(gap_threshold_s)
        if boresight is not None:
            boresight = np.asarray(boresight, dtype=np.float64)
            if boresight.shape != (3,) or not np.all(np.isfinite(boresight)) or np.linalg.norm(boresight) < 1e-9:
                raise ValueError(f"Planner: boresight must be a finite non-zero (3,) vector, got {boresight!r}")
            boresight = boresight / np.linalg.norm(boresight)
        self.boresight = boresight
        self._retarget_online = None  # (gimbal, limits, boresight it was built for, OnlinePlanner)

    @classmethod
    def from_config(cls, rig) -> "Planner":
        """A planner for a controller.config.RigConfig."""
        return cls(rig.gimbal, rig.limits, singularity_margin=rig.singularity_margin, rate_hz=rig.rate_hz,
                   boresight=rig.boresight, gap_threshold_s=rig.gap_threshold_s)

    # --- checks ------------------------------------------------------------------------------

    def check_start(self, start_theta, name="start_theta") -> np.ndarray:
        """start_theta as a (3,) float array [rad]; ValueError naming `name` and the joint when it
        is not three finite angles inside the position limits (1e-9 rad tolerance)."""
        try:
            th = np.asarray(start_theta, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected three joint angles [rad], got {start_theta!r}") from None
        if th.shape != (3,):
            raise ValueError(f"{name}: expected joint angles of shape (3,) rad, got shape {th.shape}")
        if not np.all(np.isfinite(th)):
            raise ValueError(f"{name}: expected finite joint angles, got {th.tolist()}")
        lo, hi = self.limits.low, self.limits.high
        for j in range(3):
            if th[j] < lo[j] - 1e-9 or th[j] > hi[j] + 1e-9:
                raise ValueError(
                    f"{name}: joint '{self.gimbal.names[j]}' at {math.degrees(th[j]):.3f}° is outside its position "
                    f"limits [{math.degrees(lo[j]):.1f}°, {math.degrees(hi[j]):.1f}°]")
        return th

    # --- the three kinds of plan ---------------------------------------------------------------

    def move(self, start_theta, target_q, jerk_limited: bool = True):
        """Rest-to-rest move from joint angles start_theta (3,) rad to orientation target_q (4,).

        Returns (JointTrajectory at 1 kHz, PlanReport). The path is the shortest-arc geodesic
        where it keeps the singularity margin and the position limits and lasts at most 1.25 x the
        time-optimal synchronised straight joint move to the best end solution + 0.05 s; else that
        straight joint move (ruckig), which is never slowed by the lock, also at or through it.
        PlanReport.path, time_added_s and notes say which and why. `jerk_limited=False` ignores the
        jerk limits (benchmarks). Raises UnreachableError naming the joint and the miss when no
        solution of target_q fits the position limits. See controller.planner.move.
        """
        with one_blas_thread():
            return plan_move(self, start_theta, target_q, jerk_limited)

    def follow(self, times, quats, start_theta=None, *, max_speed: float = 1.0):
        """Follow a timed orientation sequence (a log) on its own clock at the control rate.

        times (N,) s strictly increasing; quats (N, 4) payload -> base (sign irrelevant);
        start_theta (3,) rad at rest, or None to start on the first sample. `max_speed` caps the
        report's max_exact_speed (the playback speed, relative to `times`, up to which the whole
        log is followed within 0.05 deg). Returns (JointTrajectory, PlanReport); see
        controller.planner.follow for the method.
        """
        if not (isinstance(max_speed, (int, float)) and 0 < max_speed <= MAX_FOLLOW_SPEED):
            # (1e103 overflowed only when the report was read, far from this call)
            raise ValueError(f"follow: max_speed must be a positive number up to {MAX_FOLLOW_SPEED:g}, got {max_speed!r}")
        with one_blas_thread():
            return follow(self, times, quats, start_theta, float(max_speed))

    def retarget(self, state, target_q):
        """From a moving state (theta, theta_dot, theta_ddot) (each (3,) rad, rad/s, rad/s^2) to rest
        at target_q (4,): continuous in position, velocity and acceleration, time-optimal under
        the velocity/acceleration/jerk limits (ruckig), end solution chosen for time; the online
        planner's plan sampled at 1 kHz. Raises UnreachableError naming the joint for a target
        outside the limits or a state that cannot stop before a stop.
        Returns (JointTrajectory, PlanReport); see controller.planner.online."""
        cached = self._retarget_online
        if cached is None or cached[0] is not self.gimbal or cached[1] is not self.limits or cached[2] is not self.boresight:
            cached = self._retarget_online = (self.gimbal, self.limits, self.boresight, OnlinePlanner(self))
        return retarget(self, state, target_q, cached[3])

    def online(self) -> OnlinePlanner:
        """The online planner for live targets (controller.planner.online.OnlinePlanner): build it
        once, then re-plan from the commanded state every tick the target changes."""
        return OnlinePlanner(self)

    def joint_move(self, start_theta, end_theta, end_theta_dot=None, end_theta_ddot=None):
        """A straight jerk-limited joint move from rest at start_theta (3,) rad to the joint state
        (end_theta, end_theta_dot, end_theta_ddot) (rates default 0), time-optimal (ruckig), at
        rate_hz: the lead-in to a trajectory's first state, or a move home. Returns a
        JointTrajectory."""
        start = self.check_start(start_theta)
        end = self.check_start(end_theta, "end_theta")
        rates = [self._check_rates(x, name, bound, unit) for x, name, bound, unit in (
            (end_theta_dot, "end_theta_dot", self.limits.velocity, "rad/s"),
            (end_theta_ddot, "end_theta_ddot", self.limits.acceleration, "rad/s^2"))]
        return joint_move(self.limits, start, end, self.rate_hz, *rates)

    def _check_rates(self, x, name, bound, unit):
        """x (None, or three finite rates inside `bound` (3,), 1e-6 relative tolerance) as an
        array; ValueError naming `name` and the joint (a rate past its limit was clipped to it, and
        NaN set to 0, without a word: the move ended in another state than asked)."""
        if x is None:
            return None
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected three numbers [{unit}], got {x!r}") from None
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: expected three finite numbers [{unit}], got {a.tolist()}")
        for j in range(3):
            if abs(a[j]) > float(bound[j]) * (1.0 + 1e-6):
                raise ValueError(f"{name}: joint '{self.gimbal.names[j]}' at {a[j]:.6g} {unit} is past its limit "
                                 f"({float(bound[j]):.6g} {unit})")
        return a

