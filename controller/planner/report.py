"""What a plan achieved (the planner's second output): PlanReport, per-sample orientation and
pointing error, singularity margin and limit use, and the windows where a limit bound (BoundWindow).
Shared by move(), follow() and retarget()."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controller.planner.departures import departure_labels
from controller.planner.joint_trajectory import JointTrajectory, measure
from controller.rotation import angle_between, quat_apply

__all__ = ["PlanReport", "BoundWindow", "pointing_error_deg", "plan_report"]


@dataclass
class BoundWindow:
    """A time window [t_start, t_end] s where `joint` (name) ran at its `limit` ("velocity",
    "acceleration", "jerk" or "position") instead of following exactly."""

    t_start: float
    t_end: float
    joint: str
    limit: str


@dataclass
class PlanReport:
    """What a plan achieved. Angles in degrees, times in seconds; per-sample arrays align with
    the trajectory's `t`. Limit fractions (3,) are peak |value| / limit per joint at 1 kHz."""

    duration: float
    orientation_error_deg: np.ndarray
    pointing_error_deg: np.ndarray | None
    singularity_margin_deg: np.ndarray
    velocity_fraction: np.ndarray
    acceleration_fraction: np.ndarray
    jerk_fraction: np.ndarray
    path: str = "geodesic"
    time_added_s: float = 0.0
    time_added_reason: str = ""
    # follow(): (t_start, t_end, catch_up_s) per capture gap [s, log time]: catch_up_s 0 when the
    # bridge fit inside the gap, else how long after t_end the plan was back on the log (the log's clock is kept)
    gaps_bridged: list = field(default_factory=list)
    bound: list = field(default_factory=list)  # BoundWindow
    unwinds: list = field(default_factory=list)  # (t [s], joint name, turns)
    notes: list = field(default_factory=list)
    exact: np.ndarray | None = None  # (N,) bool: sample followed exactly
    departures: list = field(default_factory=list)  # planner.departures.Departure, announced in advance
    # follow(): the largest playback speed (<= 1, relative to the times given) at which the whole log
    # is followed within 0.05 deg, gaps aside (controller.planner.exact_speed); None for other plans
    max_exact_speed: float | None = None

    def _stat(self, arr, kind):
        if arr is None or arr.size == 0:
            return float("nan")
        if kind == "rms":
            return float(np.sqrt(np.mean(arr ** 2)))
        if kind == "p99":
            return float(np.percentile(arr, 99))
        return float(np.max(arr))

    @property
    def orientation_error_rms_deg(self) -> float:
        return self._stat(self.orientation_error_deg, "rms")

    @property
    def orientation_error_p99_deg(self) -> float:
        return self._stat(self.orientation_error_deg, "p99")

    @property
    def orientation_error_max_deg(self) -> float:
        return self._stat(self.orientation_error_deg, "max")

    @property
    def pointing_error_rms_deg(self) -> float:
        return self._stat(self.pointing_error_deg, "rms")

    @property
    def pointing_error_p99_deg(self) -> float:
        return self._stat(self.pointing_error_deg, "p99")

    @property
    def pointing_error_max_deg(self) -> float:
        return self._stat(self.pointing_error_deg, "max")

    @property
    def min_singularity_margin_deg(self) -> float:
        return float(np.min(self.singularity_margin_deg))

    @property
    def fraction_inexact(self) -> float:
        """Fraction of samples not followed exactly (orientation error above 1e-6 deg)."""
        if self.exact is not None:
            return float(1.0 - np.mean(self.exact))
        return float(np.mean(self.orientation_error_deg > 1e-6))

    def summary(self) -> str:
        lines = [
            f"path {self.path}, duration {self.duration:.3f} s, time added {self.time_added_s:+.3f} s {self.time_added_reason}".rstrip(),
            f"orientation error deg: rms {self.orientation_error_rms_deg:.4g} p99 {self.orientation_error_p99_deg:.4g} max {self.orientation_error_max_deg:.4g}",
            f"min singularity margin {self.min_singularity_margin_deg:.3f} deg; inexact {100 * self.fraction_inexact:.2f}% of samples",
            "peak use of limits (vel/acc/jerk): " + ", ".join(
                f"{v:.3f}/{a:.3f}/{j:.3f}" for v, a, j in zip(self.velocity_fraction, self.acceleration_fraction, self.jerk_fraction)),
        ]
        lines += [f"departure {d.t_start:.2f}..{d.t_end:.2f} s: {d.cause}, peak {d.peak_error_deg:.3g} deg: {d.detail}"
                  for d in self.departures]
        return "\n".join(lines + self.notes)

    def departure_labels(self, t) -> np.ndarray:
        """(n,) the cause of the departure each trajectory time t (n,) s lies in, "" elsewhere."""
        return departure_labels(self.departures, t)


def pointing_error_deg(q, ref, boresight) -> np.ndarray | None:
    """Angle [deg] (...) between the boresight (3,) (payload frame) as turned by q and by ref
    (..., 4) each; None without a boresight."""
    if boresight is None:
        return None
    a = quat_apply(q, boresight)
    b = quat_apply(ref, boresight)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def plan_report(planner, traj: JointTrajectory, geodesic, path_name: str, added: float, reason: str,
                notes, usage=None) -> PlanReport:
    """The PlanReport of a move or retarget `traj` planned by `planner` (its gimbal, limits and
    boresight): the error against the orientation reference, which is `geodesic` = (SlerpSegment,
    PathTiming) evaluated along the timing, or the trajectory's own attitude when None; limit
    use measured at 1 kHz (or `usage`, a LimitUsage the caller already measured at 1 kHz); `path_name`,
    the time `added` [s] and its `reason`."""
    q = planner.gimbal.forward(traj.theta)
    if geodesic is not None:
        seg, timing = geodesic
        s, _, _ = timing.eval(traj.t)
        s[0], s[-1] = 0.0, 1.0
        ref = seg.at(s)
    else:
        ref = q
    usage = measure(traj, planner.limits) if usage is None else usage
    return PlanReport(
        duration=traj.duration,
        orientation_error_deg=np.degrees(angle_between(q, ref)),
        pointing_error_deg=pointing_error_deg(q, ref, planner.boresight),
        singularity_margin_deg=np.degrees(planner.gimbal.singularity_margin(traj.theta)),
        velocity_fraction=usage.velocity,
        acceleration_fraction=usage.acceleration,
        jerk_fraction=usage.jerk,
        path=path_name,
        time_added_s=added,
        time_added_reason=reason,
        notes=list(notes),
    )
