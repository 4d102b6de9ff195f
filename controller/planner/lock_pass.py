"""Near the lock, the outer and inner joints repaired together (a step of follow()): where a pass close
to the lock asks joints 1 and 3 for more than their limits, u = t1 + s t3 (the combination that sets
the attitude there; s = +1 near beta = 0, -1 near beta = pi) stays on the reference and only
v = t1 - s t3 (whose effect on the attitude scales with the margin) leaves it: one jerk-limited ruckig
transition of v between two reference states, with what joints 1 and 3 have left after u
(|u' +- v'| / 2 within each). The stretch grows until the result is feasible under the full limits;
a stretch that never is is left to the per-joint chains."""
from __future__ import annotations

import math

import numpy as np
import ruckig

from controller.planner.feasibility import feasibility_codes
from controller.planner.joint_trajectory import peak_interval_jerk
from controller.planner.limits import Limits
from controller.planner.transitions import JERK_PLANNING_FRACTION, planning_limits

__all__ = ["repair_lock_passes", "GROWTH", "MAX_TRIES"]

GROWTH = 1.3  # margin growth per failed try (at least the missing time)
MAX_TRIES = 40
START_MARGIN = 2  # [samples] each side of the infeasible run at first


def _transition(p0, v0, a0, p1, v1, a1, vmax, amax, jmax, T):
    """One-joint ruckig trajectory from state 0 to state 1 in exactly T s, or None."""
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [p0], [v0], [a0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [p1], [v1], [a1]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [vmax], [amax], [jmax]
    inp.minimum_duration = T
    traj = ruckig.Trajectory(1)
    try:
        result = ruckig.Ruckig(1).calculate(inp, traj)
    except ruckig.RuckigError:
        return None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished) or traj.duration > T + 1e-9:
        return None
    return traj


def repair_lock_passes(limits: Limits, th, thd, thdd, bad, anchorable, lock, dt):
    """Repair each run of samples near the lock (`lock` (K,) = s, 0 elsewhere) where joint 1 or 3
    is infeasible (`bad` (K, 3)), in place on copies of th, thd, thdd (K, 3), between `anchorable`
    (K, 3) states (see the module docstring). Returns (theta, theta_dot, theta_ddot, fixed (K,) bool:
    samples whose joints 1 and 3 a transition now owns, its two anchors excluded)."""
    K = th.shape[0]
    out_p, out_v, out_a = th.copy(), thd.copy(), thdd.copy()
    fixed = np.zeros(K, dtype=bool)
    runs13 = (bad[:, 0] | bad[:, 2]) & (lock != 0)
    if not runs13.any():
        return out_p, out_v, out_a, fixed
    pl = planning_limits(limits)
    vm = float(min(pl.velocity[0], pl.velocity[2]))
    am = float(min(pl.acceleration[0], pl.acceleration[2]))
    jm = float(min(limits.jerk[0], limits.jerk[2]))
    anchors = np.flatnonzero(anchorable[:, 0] & anchorable[:, 2])
    if anchors.size < 2:
        return out_p, out_v, out_a, fixed
    edges = np.flatnonzero(np.diff(np.concatenate(([0], runs13.astype(np.int8), [0]))))
    last_b = -1
    for s, e in zip(edges[::2], edges[1::2]):
        if e - 1 < last_b:
            continue
        sg = float(lock[s:e][lock[s:e] != 0][0])
        m = START_MARGIN
        for _ in range(MAX_TRIES):
            k = np.searchsorted(anchors, s - m, side="right") - 1
            k2 = np.searchsorted(anchors, e - 1 + m, side="left")
            if k < 0 or k2 >= anchors.size:
                break
            a, b = int(anchors[k]), int(anchors[k2])
            if a <= last_b or np.any(lock[a:b + 1] != sg):
                break  # only close to the lock does v cost little: never beyond its zone
            sl = slice(a, b + 1)
            U = th[sl, 0] + sg * th[sl, 2]
            Ud = thd[sl, 0] + sg * thd[sl, 2]
            Udd = thdd[sl, 0] + sg * thdd[sl, 2]
            if not (np.isfinite(Ud).all() and np.isfinite(Udd).all()):
                break
            ju = float(peak_interval_jerk(U[:, None], Ud[:, None], Udd[:, None], dt).max())
            vv = 2 * vm - float(np.abs(Ud).max())
            av = 2 * am - float(np.abs(Udd).max())
            jv = JERK_PLANNING_FRACTION * (2 * jm - ju)
            v0, v1 = th[a, 0] - sg * th[a, 2], th[b, 0] - sg * th[b, 2]
            vd0, vd1 = thd[a, 0] - sg * thd[a, 2], thd[b, 0] - sg * thd[b, 2]
            vdd0, vdd1 = thdd[a, 0] - sg * thdd[a, 2], thdd[b, 0] - sg * thdd[b, 2]
            T = (b - a) * dt
            traj = None
            if (min(vv, av, jv) > 0.05 * min(vm, am, jm) and abs(vd0) <= vv and abs(vd1) <= vv
                    and abs(vdd0) <= av and abs(vdd1) <= av):
                traj = _transition(v0, vd0, vdd0, v1, vd1, vdd1, vv, av, jv, T)
            if traj is not None:
                ts = np.minimum(np.arange(b - a + 1) * dt, traj.duration)
                vals = np.array([traj.at_time(float(x)) for x in ts])[:, :, 0]
                Vp, Vd, Vdd = vals[:, 0], vals[:, 1], vals[:, 2]
                Vp[0], Vd[0], Vdd[0], Vp[-1], Vd[-1], Vdd[-1] = v0, vd0, vdd0, v1, vd1, vdd1
                cp = np.stack((0.5 * (U + Vp), sg * 0.5 * (U - Vp)), axis=1)
                cv = np.stack((0.5 * (Ud + Vd), sg * 0.5 * (Ud - Vd)), axis=1)
                ca = np.stack((0.5 * (Udd + Vdd), sg * 0.5 * (Udd - Vdd)), axis=1)
                cp[0], cv[0], ca[0] = th[a, [0, 2]], thd[a, [0, 2]], thdd[a, [0, 2]]
                cp[-1], cv[-1], ca[-1] = th[b, [0, 2]], thd[b, [0, 2]], thdd[b, [0, 2]]
                lo_, hi_ = max(a - 1, 0), min(b + 2, K)
                tp, tv_, ta_ = out_p[lo_:hi_].copy(), out_v[lo_:hi_].copy(), out_a[lo_:hi_].copy()
                tp[a - lo_:b + 1 - lo_, [0, 2]] = cp
                tv_[a - lo_:b + 1 - lo_, [0, 2]] = cv
                ta_[a - lo_:b + 1 - lo_, [0, 2]] = ca
                if not np.any(feasibility_codes(limits, tp, tv_, ta_, dt)[:, [0, 2]] != 0):
                    out_p[sl, 0], out_p[sl, 2] = cp[:, 0], cp[:, 1]
                    out_v[sl, 0], out_v[sl, 2] = cv[:, 0], cv[:, 1]
                    out_a[sl, 0], out_a[sl, 2] = ca[:, 0], ca[:, 1]
                    fixed[a + 1:b] = True
                    last_b = b
                    break
            miss = (b - a) * dt * 0.2 if traj is None else 0.0
            m = max(int(m * GROWTH) + 1, m + int(math.ceil(0.5 * miss / dt)))
    return out_p, out_v, out_a, fixed
