"""The figures of a run or a plan: attitude error measured against the target, limit use, tick
timing and the plan's own error, as the dict `gimbal --json` prints (and `gimbal validate`
gathers), and its human-readable form."""
from __future__ import annotations

import math

import numpy as np

from controller.planner.joint_trajectory import measure
from controller.rotation import angle_between
from controller.session import MEASURED_LIMIT_TOLERANCE_RAD
from controller.stream import StreamResult

__all__ = ["summary", "human_summary", "error_stats", "departure_lines"]

# How a line about departures of each cause reads: (one, many, why physics forbids following).
_CAUSE_WORDS = {
    "unwind": ("planned unwind", "planned unwinds", "the joint has to turn back a whole turn to stay inside its stops"),
    "bridge": ("bridge over a gap", "bridges over gaps", "the log has no samples there"),
    "branch switch": ("branch switch", "branch switches", "the joints change to the other solution of the same attitude"),
    "lock": ("pass of the lock", "passes of the lock", "following there would need unbounded joint rates"),
    "stop": ("clamp at a stop", "clamps at a stop", "the log asks for more than the joint's range"),
    "velocity limit": ("window at the velocity limit", "windows at the velocity limit",
                       "the log turns faster than the joints can"),
    "acceleration limit": ("window at the acceleration limit", "windows at the acceleration limit",
                           "the log accelerates harder than the joints can"),
    "jerk limit": ("window at the jerk limit", "windows at the jerk limit",
                   "the log changes acceleration faster than the joints may"),
    "rate limits": ("window at the rate limits", "windows at the rate limits", "the log is faster than the joints allow"),
}


def error_stats(values_deg: np.ndarray) -> tuple[float, float, float]:
    """(RMS, 99th percentile, max) of the finite values (degrees in, degrees out); NaN each when none."""
    v = np.asarray(values_deg, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (float("nan"),) * 3
    return float(np.sqrt(np.mean(v ** 2))), float(np.percentile(v, 99)), float(v.max())


def _usage(trajs, limits) -> tuple[float, float]:
    vel = acc = 0.0
    for traj in trajs:
        if traj.t.shape[0] < 2:
            continue
        u = measure(traj, limits)
        vel, acc = max(vel, float(np.max(u.velocity))), max(acc, float(np.max(u.acceleration)))
    return vel, acc


def summary(cfg, res: StreamResult | None, phases, trajs, dropped: int, exit_reason: str, plan_report=None,
            plan_offset_s: float = 0.0, speed: float = 1.0) -> dict:
    """The figures of a run (`res`, a StreamResult, over the ticks whose phase is in `phases`) or,
    when res is None, of a plan (the last of `trajs`): errors measured against the target (target
    vs the attitude the servos report), limit use of the trajectories `trajs` at 1 kHz, tick timing,
    `dropped` log samples, `exit_reason`, and the plan's own figures from `plan_report`, whose
    trajectory starts `plan_offset_s` into the run (a followed log planned at playback `speed`: its
    max_exact_speed is given on the log's own clock). Non-finite values are None (JSON null).

    Two kinds of error are kept apart (controller.planner.departures): `departures`, the windows
    the plan announced where the payload cannot follow the target (each with start/end in run time,
    cause, joint and peak error), and the `following_*` error everywhere else, the headline. The
    `*_error_deg` totals over every tick stay as they are."""
    out: dict = {}
    if res is not None:
        m = res.mask(phases)
        err = np.degrees(res.error[m])
        rms, p99, mx = error_stats(err)
        point = np.degrees(res.pointing_error[m]) if cfg.boresight is not None else None
        meas = res.meas_theta[m]
        outside = ~cfg.limits.contains(meas, tol=MEASURED_LIMIT_TOLERANCE_RAD) if len(meas) else np.zeros(0, bool)
        track = np.degrees(_tracking(cfg, res, m))
        out.update(
            samples=int(m.sum()),
            duration_s=float(res.t[m][-1] - res.t[m][0]) if m.any() else 0.0,
            rms_error_deg=rms, p99_error_deg=p99, max_error_deg=mx,
            pointing_rms_error_deg=error_stats(point)[0] if point is not None else None,
            min_singularity_margin_deg=float(np.degrees(res.margin[m]).min()) if m.any() else float("nan"),
            limit_violations=int(outside.sum()),
            tracking_rms_error_deg=error_stats(track)[0],
        )
        departing = (res.departure != "") if len(res.departure) == len(res.t) else np.zeros(len(res.t), bool)
        following = m & ~departing
        out.update(_following(np.degrees(res.error[following]),
                              np.degrees(res.pointing_error[following]) if cfg.boresight is not None else None))
        if plan_report is not None:
            out.update(_departures(plan_report, plan_offset_s, res.t[m], np.degrees(res.error[m])))
    elif plan_report is not None:
        rms, p99, mx = error_stats(plan_report.orientation_error_deg)
        out.update(
            samples=int(len(plan_report.orientation_error_deg)), duration_s=float(plan_report.duration),
            rms_error_deg=rms, p99_error_deg=p99, max_error_deg=mx,
            pointing_rms_error_deg=(error_stats(plan_report.pointing_error_deg)[0]
                                    if plan_report.pointing_error_deg is not None else None),
            min_singularity_margin_deg=float(plan_report.min_singularity_margin_deg),
            limit_violations=int(sum(int(np.sum(~cfg.limits.contains(t.theta, tol=1e-6))) for t in trajs)),
        )
        err = np.asarray(plan_report.orientation_error_deg)
        t_plan = trajs[-1].t if trajs and trajs[-1].t.shape == err.shape else None
        following = (plan_report.departure_labels(t_plan) == "") if t_plan is not None else np.ones(err.shape, bool)
        point = plan_report.pointing_error_deg
        out.update(_following(err[following], None if point is None else np.asarray(point)[following]))
        if t_plan is not None:
            out.update(_departures(plan_report, 0.0, t_plan, err))
    vel, acc = _usage(trajs, cfg.limits)
    out.update(max_velocity_fraction=vel, max_acceleration_fraction=acc)
    if res is not None:
        out.update(late_ticks=int(res.late_ticks), skipped_ticks=int(res.skipped_ticks),
                   p99_tick_ms=1e3 * res.p99_tick_s, ticks=int(res.ticks), stop_ticks=int(res.stop_ticks),
                   stopped_within_limits=bool(res.stopped_within_limits), torque_off=bool(res.torque_off))
    else:
        out.update(late_ticks=0)
    out.update(dropped_samples=int(dropped), exit_reason=exit_reason)
    if res is not None and res.fault:
        out["fault"] = res.fault
    if plan_report is not None:
        out["plan_rms_error_deg"] = float(plan_report.orientation_error_rms_deg)
        out["unwinds"] = len(plan_report.unwinds)  # turns a limited joint had to unwind (error while it does)
        if getattr(plan_report, "max_exact_speed", None) is not None:  # a followed log: how fast it plays exactly
            out["max_exact_speed"] = min(1.0, float(speed) * plan_report.max_exact_speed)
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


def _following(err_deg, point_deg) -> dict:
    rms, p99, mx = error_stats(err_deg)
    return {"following_rms_error_deg": rms, "following_p99_error_deg": p99, "following_max_error_deg": mx,
            "following_pointing_rms_error_deg": error_stats(point_deg)[0] if point_deg is not None else None}


def _departures(plan_report, offset_s, t, err_deg) -> dict:
    """The plan's departures in run time, each with the peak error measured in its window."""
    rows = []
    for d in plan_report.departures:
        inside = (t >= d.t_start + offset_s - 1e-9) & (t <= d.t_end + offset_s + 1e-9)
        peak = float(np.max(err_deg[inside])) if inside.any() else d.peak_error_deg
        rows.append(d.as_dict(offset_s, peak))
    return {"departures": rows, "departures_s": float(sum(r["duration_s"] for r in rows))}


def _tracking(cfg, res, m):
    """Angle between the commanded and the measured attitude [rad] (how well the servos follow)."""
    cmd = res.cmd_theta[m]
    ok = np.all(np.isfinite(cmd), axis=1)
    out = np.full(len(cmd), np.nan)
    if ok.any():
        out[ok] = angle_between(cfg.gimbal.forward(cmd[ok]), res.meas_q[m][ok])
    return out


def human_summary(s: dict) -> str:
    """The figures of `summary` as a few lines for a person (degrees and seconds say their unit)."""
    def f(key, unit="°"):
        v = s.get(key)
        return "n/a" if v is None else f"{v:.3f}{unit}"
    lines = [f"{s.get('exit_reason')}: {s.get('samples', 0)} samples over {f('duration_s', ' s')}"]
    departures = s.get("departures") or []
    if "following_rms_error_deg" in s:
        where = (f" (outside {len(departures)} planned departure{'s' if len(departures) != 1 else ''}, "
                 f"{_seconds(s.get('departures_s') or 0.0)})" if departures else "")
        lines.append(f"  following error rms {f('following_rms_error_deg')} p99 {f('following_p99_error_deg')} "
                     f"max {f('following_max_error_deg')}; pointing rms {f('following_pointing_rms_error_deg')}{where}")
        lines += [f"  {line}" for line in departure_lines(departures)]
        if departures:
            lines.append(f"  whole run: attitude error rms {f('rms_error_deg')} p99 {f('p99_error_deg')} "
                         f"max {f('max_error_deg')}")
    else:
        lines.append(f"  attitude error rms {f('rms_error_deg')} p99 {f('p99_error_deg')} max {f('max_error_deg')}"
                     f"; pointing rms {f('pointing_rms_error_deg')}")
    lines += [f"  min singularity margin {f('min_singularity_margin_deg')}; limit violations {s.get('limit_violations')}",
             f"  peak velocity {100 * s.get('max_velocity_fraction', 0):.0f}% / acceleration "
             f"{100 * s.get('max_acceleration_fraction', 0):.0f}% of the limits; late ticks {s.get('late_ticks')}; "
             f"dropped log samples {s.get('dropped_samples')}"]
    for key in ("recording", "report", "video"):
        if s.get(key):
            lines.append(f"  {key}: {s[key]}")
    return "\n".join(lines)


def _seconds(duration_s: float) -> str:
    """A duration for a person: one decimal ("5.1 s"), or two significant digits under 0.05 s
    ("0.01 s", where a 10 ms departure once read "0.0 s in all"); 0 is "0.0 s"."""
    d = float(duration_s)
    return f"{d:.2g} s" if 0 < abs(d) < 0.05 else f"{d:.1f} s"


def departure_lines(departures) -> list[str]:
    """One line per cause of the departures (dicts of `summary`): how many, how long in all, the
    peak error, and why, e.g. "3 planned unwinds, 5.1 s in all, peak 180.0°: joint 'yaw' ... "."""
    by_cause: dict[str, list] = {}
    for d in departures:
        by_cause.setdefault(d["cause"], []).append(d)
    lines = []
    for cause, rows in by_cause.items():
        one, many, why = _CAUSE_WORDS.get(cause, (f"{cause} window", f"{cause} windows", ""))
        noun = one if len(rows) == 1 else many
        details = {r.get("detail") for r in rows}
        if len(details) == 1 and rows[0].get("detail"):
            why = rows[0]["detail"]
        else:
            joints = sorted({r["joint"] for r in rows if r.get("joint")})
            why += f" (joint {', '.join(repr(j) for j in joints)})" if joints else ""
        total = sum(r["duration_s"] for r in rows)
        peak = max(r["peak_error_deg"] for r in rows)
        lines.append(f"{len(rows)} {noun}, {_seconds(total)} in all, peak {peak:.1f}°: {why}")
    return lines

