"""Followed logs (Planner.follow): a timed orientation sequence to a joint trajectory on the log's
own clock (sample k of the control grid plays at log time k / rate_hz from the first sample, always;
nothing before or after it is ever shifted).

1. The reference on the control grid (controller.planner.reference): the gap-free pieces sampled by
   the C2 quaternion spline, both inverse branches tracked continuously over the whole log.
2. Branch and whole turns chosen over the whole log, across its gaps (branches.choose_states): a
   limited joint unwinds early and where it costs least, a multi-turn joint never unwinds, and
   where the middle joint can, a pass by the lock too fast for the flip of the outer and inner
   joints goes through the lock onto the other branch.
3. Where the chosen solution leaves a stop, an attitude inside the limits
   (projection.project_into_limits): the nearest one, found exactly, but chosen along each run of
   such samples as a whole, so where the nearest one jumps far in the joints a slightly worse one
   is kept to while that costs less error than the joints' swing; where it still jumps far, a
   joint that can turn a whole turn swings the way round that passes nearer the log.
4. Joint rates from the Jacobian (defined through the lock, reference.reference_rates).
5. Feasibility of every sample and joint (feasibility.feasibility_codes). Where the reference is
   feasible it is the output, bit for bit. Each infeasible stretch gets a zero-phase guide
   (smoothing.choose_guide; near the lock the outer and inner joints share their stretches), each
   gap a bridge, and a chain of jerk-limited ruckig segments follows the guide from exact reference
   state to exact reference state (chain.chain_joint), catching up as fast as the limits allow
   where a bridge or a stretch does not fit its time.
6. A lead-in from start_theta at rest (the only time ever added), the report with the departures
   it announces (departures), and the largest playback speed at which the whole log is followed
   within 0.05 deg (exact_speed). That search re-plans stretches of the log under scaled limits
   and can cost more than the plan itself, so the report (FollowReport) runs it when its
   max_exact_speed or its notes are first read (or when it is pickled), once.
"""
from __future__ import annotations

from functools import partial

import numpy as np

from controller.planner.branches import LEAD_IN_WEIGHT, MOVE_ERROR_RAD2, MULTI_TURN_SPAN_RAD, choose_states
from controller.planner.departures import announce_departures
from controller.planner.exact_speed import EXACT_TOLERANCE_DEG, confirmed, max_exact_speed
from controller.planner.feasibility import CODE_NAMES, POSITION, inner_limits, piece_codes
from controller.planner.joint_trajectory import JointTrajectory, measure
from controller.planner.projection import Runs, project_into_limits
from controller.planner.reference import grid_reference, reference_rates
from controller.planner.repair import batch_costs, make_feasible, runs
from controller.planner.report import BoundWindow, PlanReport
from controller.planner.smoothing import COUPLE_MARGIN_DEG, lock_side
from controller.planner.threads import one_blas_thread
from controller.planner.transitions import ruckig_between
from controller.trajectory import validate_timed_quats

__all__ = ["follow", "joint_reference", "joints_on_grid", "attitude_score", "chord_angle", "reaches_lock", "FollowReport",
           "MAX_GRID_SAMPLES"]

STOP_TOL_RAD = 1e-6  # a projected joint this close to a limit is held at that stop
# The memory guard: follow() refuses a log longer than this on its control grid (2.8 h at 200 Hz;
# a hard log peaks at about 4 KB per grid sample while it is planned)
MAX_GRID_SAMPLES = 2_000_000
TWO_PI = 2.0 * np.pi
# Where a projected path jumps far (_fewer_turns): jumps of a turning joint beyond this are weighed
# both ways round, each stretch between them takes at most MAX_TURNS whole turns either way, and
# each swing is priced over at most MAX_SWING_SAMPLES samples; a lead-in is priced as branches prices it
FAR_JUMP_RAD = 0.5 * np.pi
MAX_TURNS = 2
MAX_SWING_SAMPLES = 2000
WHOLE_TURN_STEP_RAD = 1.5 * np.pi  # a step of the projected path this long turns a whole turn


def joint_reference(planner, times, quats, start_theta=None, through_lock: bool = True):
    """Steps 1-4 of follow() for the validated log: (GridReference, theta, theta_dot, theta_ddot
    (K, 3) on the grid (gaps: the straight line between their ends, rates 0), projected (K,) bool
    (moved to the nearest reachable attitude), changes (branches.choose_states)). `through_lock`:
    where the middle joint can, a fast pass by the lock may go through it onto the other branch."""
    ref = grid_reference(planner.gimbal, times, quats, planner.rate_hz, planner.gap_threshold_s)
    return (ref, *joints_on_grid(planner, ref, start_theta, through_lock))


def joints_on_grid(planner, ref, start_theta=None, through_lock: bool = True):
    """Steps 2-4 of follow() on the GridReference `ref`: (theta, theta_dot, theta_ddot, projected,
    changes) as joint_reference returns them."""
    gimbal, limits, rate = planner.gimbal, inner_limits(planner.limits), planner.rate_hz
    dt = 1.0 / rate
    margin = None  # passes by the lock, priced where the middle joint can go through it
    if through_lock and reaches_lock(gimbal, limits):
        margin = np.full(ref.n, 0.5 * np.pi)
        margin[ref.valid] = gimbal.singularity_margin(ref.fam[ref.valid, 0])
    branch, offset, changes = choose_states(limits, rate, ref.fam, ref.valid, ref.piece, start_theta, margin)
    K = ref.n
    idx = np.flatnonzero(ref.valid)
    th = np.zeros((K, 3))
    th[idx] = ref.fam[idx, branch[idx]] + offset[idx]
    outside = ref.valid & ~limits.contains(th)
    if outside.any():
        rows = np.flatnonzero(outside)
        own, other = th[outside], ref.fam[rows, 1 - branch[rows]] + offset[rows]
        along = _projected_runs(ref, outside, th, limits, dt)
        th[outside] = project_into_limits(gimbal, ref.q[outside], own, limits, other, along)
        unwinds = [{k for k, _, dk in changes if dk[j]} for j in range(3)]
        turns = _fewer_turns(gimbal, ref.q, th, outside, ref.piece, limits, dt, unwinds, start_theta)
        if turns.any():  # projected again with those turns (nearest attitudes held at a stop move too)
            again = th.copy()
            again[outside] = project_into_limits(gimbal, ref.q[outside], own + turns[rows], limits,
                                                 other + turns[rows], along)
            # kept per run where no step of it turns a whole turn (the pass may move a jump off the
            # sample its stretch's turns were chosen at, leaving a turn there instead)
            for a, b in runs(outside):
                if turns[a:b].any():
                    enter, leave = _joined(ref.piece, a, b)  # with its entry and exit
                    s0, s1 = a - enter, b + leave
                    if not np.abs(np.diff(again[s0:s1], axis=0)).max(initial=0.0) >= WHOLE_TURN_STEP_RAD:
                        th[a:b] = again[a:b]
    thd, thdd = reference_rates(gimbal, th, ref.omega, ref.omega_dot, ref.piece)
    if outside.any():  # the projected path's rates: its own central differences
        for p in np.unique(ref.piece[outside]):
            mine = np.flatnonzero(ref.piece == p)
            if mine.size < 3:
                continue
            seg = th[mine]
            v = np.gradient(seg, dt, axis=0)
            a = np.gradient(v, dt, axis=0)
            sel = outside[mine]
            thd[mine[sel]], thdd[mine[sel]] = v[sel], a[sel]
    for gap in ref.gaps:  # a straight line across each gap (only the guide's padding ever sees it)
        u = (np.arange(gap.before + 1, gap.after) - gap.before) / (gap.after - gap.before)
        th[gap.before + 1:gap.after] = th[gap.before] + u[:, None] * (th[gap.after] - th[gap.before])
    return th, thd, thdd, outside, changes


def _fewer_turns(gimbal, q, th, outside, piece, limits, dt, unwinds, start_theta=None):
    """Whole turns (K, 3) rad to add to the references of the projected samples `outside` (K,) of
    th (K, 3) (targets q (K, 4)) so that where the projected path jumps far, a joint that can turn a
    whole turn swings the way round that passes nearer the log. The turns of step 2 follow the log's
    own attitude, which, out of reach, turns on continuously where its nearest reachable attitude
    jumps (a camera whose roll is past its stop: pan and tilt half a turn round at once), and which
    way the pan goes decides whether the swing passes near the log or turns it upside down. Per run
    of projected samples and joint, the stretches between its jumps of more than a quarter turn each
    take the whole turns (inside the limits) whose swings cost the least error (_swing_cost), the
    ends entered from or left to unprojected samples of the same piece held to them, and the jumps
    at the unwinds step 2 announced (`unwinds` per joint: the samples where its turns change) kept;
    a stretch that starts the log also pays for its lead-in from start_theta (a tenth: it adds
    time, not error)."""
    turning = limits.high - limits.low >= TWO_PI
    out = np.zeros(th.shape)
    for a, b in runs(outside) if turning.any() else []:
        for j in np.flatnonzero(turning):
            x = th[a:b, j]
            edges = (np.flatnonzero(np.abs(np.diff(x)) > FAR_JUMP_RAD) + a + 1).tolist()
            enter, leave = _joined(piece, a, b)
            far_end = any(ok and abs(th[s_, j] - th[s_ - 1, j]) > FAR_JUMP_RAD for s_, ok in ((a, enter), (b, leave)))
            if not edges and not far_end:
                continue
            bounds = list(zip([a] + edges, edges + [b]))
            # each stretch's whole turns that keep it inside the limits (a few each way at most)
            ks = [np.arange(max(np.ceil((limits.low[j] - th[s_:e, j].min()) / TWO_PI - 1e-9), -MAX_TURNS),
                            min(np.floor((limits.high[j] - th[s_:e, j].max()) / TWO_PI + 1e-9), MAX_TURNS) + 1)
                  for s_, e in bounds]
            swing = partial(_swing_cost, gimbal, q, th, j, limits.velocity, dt)
            cost = 1e-9 * np.abs(ks[0])  # (ties: no turn)
            if enter:
                cost = cost + np.array([swing(a, k) for k in ks[0]])
            elif a == 0 and start_theta is not None:
                lead = np.abs(x[0] + TWO_PI * ks[0] - float(start_theta[j])) / limits.velocity[j]
                cost = cost + LEAD_IN_WEIGHT * MOVE_ERROR_RAD2 * lead
            back = []
            for i in range(1, len(bounds)):
                if bounds[i][0] in unwinds[j]:  # the same turns either side: the unwind as announced
                    jump = np.where(ks[i - 1][:, None] == ks[i][None, :], 0.0, np.inf)
                else:
                    jump = np.array([[swing(bounds[i][0], k1 - k0) for k1 in ks[i]] for k0 in ks[i - 1]])
                tot = cost[:, None] + jump + 1e-9 * np.abs(ks[i])[None, :]
                back.append(np.argmin(tot, axis=0))
                cost = tot[back[-1], np.arange(ks[i].size)]
            if leave:
                cost = cost + np.array([swing(b, -k) for k in ks[-1]])
            pick = [int(np.argmin(cost))]
            for arg in reversed(back):
                pick.append(int(arg[pick[-1]]))
            for (s_, e), k, i in zip(bounds, ks, reversed(pick)):
                out[s_:e, j] = TWO_PI * k[i]
    return out


def _swing_cost(gimbal, q, th, j, velocity, dt, s, turns):
    """The error [rad^2 s] of the swing across the jump of th (K, 3) from sample s - 1 to s with
    `turns` whole turns added to joint j after it: every joint's straight (smoothstep) move between
    the two, as long as the slowest one takes at its velocity limit, centred on the jump (inside the
    grid), against the targets q (K, 4) of its samples."""
    d = th[s] - th[s - 1]
    d[j] += TWO_PI * turns
    n = int(np.clip(np.ceil(np.max(np.abs(d) / velocity) / dt), 1, MAX_SWING_SAMPLES))
    first = int(np.clip(s - n // 2, 0, max(th.shape[0] - n, 0)))
    rows = np.arange(first, min(first + n, th.shape[0]))
    u = (rows - first + 1.0) / (n + 1.0)
    u = u * u * (3.0 - 2.0 * u)
    theta = th[s - 1] + u[:, None] * d
    return float(np.sum(chord_angle(gimbal.forward(theta), q[rows]) ** 2) * dt)


def _joined(piece, a: int, b: int) -> tuple[bool, bool]:
    """Whether the run [a, b) of samples is entered from, and left to, a sample of its own gap-free
    piece (`piece` (K,), -1 in gaps)."""
    return bool(a > 0 and piece[a - 1] == piece[a]), bool(b < piece.shape[0] and piece[b] == piece[b - 1])


def _projected_runs(ref, outside, th, limits, dt) -> Runs:
    """projection.Runs of the samples `outside` (K,) bool (rows in order): its runs of consecutive
    samples (each inside one gap-free piece: gap samples are never outside), entered from and left
    to the joints th (K, 3) of their neighbours where those are in the same piece."""
    bounds, enter, leave = [], [], []
    i = 0
    for a, b in runs(outside):
        entered, left = _joined(ref.piece, a, b)
        enter.append(th[a - 1].copy() if entered else None)
        leave.append(th[b].copy() if left else None)
        bounds.append((i, i + b - a))
        i += b - a
    return Runs(dt, limits.velocity, bounds, enter, leave)


def reaches_lock(gimbal, limits) -> bool:
    """Whether the middle joint's range holds the lock (margin 0): an attitude rig's does, a camera
    gimbal's roll stops before it."""
    lo, hi = float(limits.low[1]), float(limits.high[1])
    if hi - lo >= np.pi:
        return True
    theta = np.zeros((721, 3))
    theta[:, 1] = np.linspace(lo, hi, 721)
    return bool(gimbal.singularity_margin(theta).min() < np.radians(0.5))


def chord_angle(q0, q1):
    """The rotation angle [rad] (n,) between unit quaternions q0, q1 (n, 4) from their chord:
    4 asin(|q0 -+ q1| / 2), the sign taken so they are on the same side (accurate at 0 and at pi,
    and a quarter of angle_between's work: no quaternion product)."""
    dot = np.sum(q0 * q1, axis=-1)
    d = q0 - np.where(dot[..., None] < 0.0, -q1, q1)
    return 4.0 * np.arcsin(np.minimum(0.5 * np.sqrt(np.sum(d * d, axis=-1)), 1.0))


def _cross(u, v):
    """u x v for (m, 3) u and (3,) or (m, 3) v: np.cross's arithmetic without its axis handling."""
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    a, b, c = v[..., 0], v[..., 1], v[..., 2]
    return np.stack((y * c - z * b, z * a - x * c, x * b - y * a), axis=-1)


def _turn(q, v):
    """rotation.quat_apply(q (m, 4), v (3,)) for quaternions already finite and non-zero (the
    score runs it on every candidate repair): the same arithmetic, without the checks."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    u = q[:, 1:]
    t = 2.0 * _cross(u, v)
    return v + q[:, :1] * t + _cross(u, t)


class _Aim:
    """Where the log points the boresight (3,): q_ref (K, 4) turned, (K, 3), computed when first
    asked (the repair's score and the report share it; a log the rig follows exactly never scores)."""

    def __init__(self, q_ref, boresight):
        self.q_ref, self.boresight, self._dirs = q_ref, boresight, None

    def __call__(self):
        if self._dirs is None:
            self._dirs = _turn(self.q_ref, self.boresight)
        return self._dirs


def _pointing_deg(q, aim_ref, boresight):
    """report.pointing_error_deg(q, ref, boresight) (m,) deg, given ref's boresight aim_ref (m, 3)."""
    dot = np.sum(_turn(q, boresight) * aim_ref, axis=-1)
    return np.degrees(np.arccos(np.clip(dot, -1.0, 1.0)))


def attitude_score(gimbal, q_ref, boresight, aim=None):
    """score(batch) -> for each item (thetas, slice) of the list `batch`, and each theta (m, 3) of
    the tuple `thetas` (candidate repairs of the slice's samples), the sum of squared attitude
    errors [rad^2] of joints theta against q_ref[slice], plus the squared pointing errors of the
    boresight where the rig has one (`aim`: the log's boresight directions, a callable returning
    (K, 3), made here when None). Every candidate of the batch goes through the kinematics in one
    call (repair.batch_costs)."""
    if boresight is not None and aim is None:
        aim = _Aim(q_ref, boresight)

    def sq_errors(theta, rows):
        q = gimbal.forward(theta)
        attitude = chord_angle(q, q_ref[rows]) ** 2
        if boresight is None:
            return (attitude,)
        return attitude, np.radians(_pointing_deg(q, aim()[rows], boresight)) ** 2
    return lambda batch: batch_costs(batch, sq_errors)


def _codes_and_lock(planner, ref, th, thd, thdd):
    """The feasibility codes (K, 3) of the joint reference th, thd, thdd under the planner's inner
    limits, and its side of the lock (K,) (smoothing.lock_side, 0 in gaps)."""
    code = piece_codes(inner_limits(planner.limits), ref.piece, th, thd, thdd, 1.0 / planner.rate_hz)
    lock = lock_side(planner.gimbal, th, COUPLE_MARGIN_DEG)
    lock[~ref.valid] = 0
    return code, lock


def _speed_on_branch(planner, ref, start_theta, multi_turn, cap, plan_error_deg, plan_errors_deg):
    """exact_speed.max_exact_speed of the log's reference that never changes branch at a pass by
    the lock (joints_on_grid with through_lock False)."""
    th, thd, thdd, projected, _ = joints_on_grid(planner, ref, start_theta, through_lock=False)
    code, lock = _codes_and_lock(planner, ref, th, thd, thdd)
    return max_exact_speed(planner, ref, th, thd, thdd, code, lock, projected, multi_turn, cap, plan_error_deg,
                           plan_errors_deg)


def _confirmed_speed(planner, times, quats, start_theta, search):
    """The search's max exact speed (`search()`), confirmed by follow() of the log played at it
    (exact_speed.confirmed): the plan `replay --speed auto` plays."""
    span, rate = float(times[-1] - times[0]), planner.rate_hz

    def played_error(speed):
        traj, rep = follow(planner, (times - times[0]) / speed, quats, start_theta)
        t_log = traj.t - rep.time_added_s
        keep = t_log >= -1e-9
        for t0, t1, _ in rep.gaps_bridged:  # gaps aside (their samples' own times are kept)
            keep &= ~((t_log > t0 + 1e-9) & (t_log < t1 - 1e-9))
        return float(rep.orientation_error_deg[keep].max()) if keep.any() else 0.0
    return confirmed(search(), played_error, lambda speed: span / speed * rate)


class FollowReport(PlanReport):
    """The PlanReport of follow(), whose max_exact_speed (and the note saying what bounds it, in
    its place among the notes) is computed by `exact_speed` (a callable returning an
    exact_speed.ExactSpeed) when max_exact_speed or notes is first read, or the report is
    pickled; after that it is a plain value."""

    def __init__(self, *args, exact_speed=None, speed_note_at: int = 0, **kwargs):
        self._exact_speed, self._speed_note_at = exact_speed, speed_note_at
        super().__init__(*args, **kwargs)

    def _resolve(self) -> None:
        fn = self.__dict__.get("_exact_speed")
        if fn is not None:
            self._exact_speed = None
            with one_blas_thread():
                speed = fn()
            self._max_exact_speed = speed.speed
            self._notes.insert(self._speed_note_at, f"max exact speed {speed.speed:.3f} ({speed.reason})")

    @property
    def max_exact_speed(self):
        self._resolve()
        return self._max_exact_speed

    @max_exact_speed.setter
    def max_exact_speed(self, value):
        self._max_exact_speed = value

    @property
    def notes(self):
        self._resolve()
        return self._notes

    @notes.setter
    def notes(self, value):
        self._notes = value

    def __getstate__(self):
        self._resolve()
        return self.__dict__.copy()


def follow(planner, times, quats, start_theta=None, max_speed: float = 1.0):
    """Planner.follow: the timed orientations (times (N,) s, quats (N, 4)) as a joint trajectory on
    the log's clock at planner.rate_hz, from start_theta (3,) rad at rest (a lead-in before the log)
    or (None) on the first sample, inside every limit of planner.limits (see the module docstring).
    `max_speed` caps the report's max_exact_speed (relative to these times). Returns
    (JointTrajectory, PlanReport)."""
    times, quats = validate_timed_quats(times, quats, "follow")
    span = float(times[-1] - times[0])
    periods = span * planner.rate_hz
    if periods >= MAX_GRID_SAMPLES:
        raise ValueError(f"follow: the log spans {span:.6g} s, {periods:.3g} samples at {planner.rate_hz:g} Hz, "
                         f"more than the {MAX_GRID_SAMPLES} ({MAX_GRID_SAMPLES / planner.rate_hz / 3600:.1f} h) one plan "
                         f"may hold: plan a shorter window of it (or play it faster)")
    if 0.0 < periods < 1.0:  # (a span down at 1e-300 s overflows its samples' rates)
        raise ValueError(f"follow: the log spans {span:.10g} s, less than one control period ({1.0 / planner.rate_hz:g} s "
                         f"at {planner.rate_hz:g} Hz): too short to follow (play it slower)")
    if start_theta is not None:
        start_theta = planner.check_start(start_theta)
    gimbal, limits, rate = planner.gimbal, inner_limits(planner.limits), planner.rate_hz
    dt = 1.0 / rate
    ref, th, thd, thdd, projected, changes = joint_reference(planner, times, quats, start_theta)
    K = ref.n
    code, lock = _codes_and_lock(planner, ref, th, thd, thdd)
    multi_turn = (limits.high - limits.low) > MULTI_TURN_SPAN_RAD
    gap_spans = [(g.before, g.after) for g in ref.gaps]
    aim = None if planner.boresight is None else _Aim(ref.q, planner.boresight)
    rep = make_feasible(limits, ref.piece, gap_spans, th, thd, thdd, code, lock, dt, multi_turn,
                        attitude_score(gimbal, ref.q, planner.boresight, aim))
    out_p, out_v, out_a, replaced = rep.p, rep.v, rep.a, rep.replaced
    # the trajectory: a lead-in from start_theta at rest, then the log on its own clock
    notes, time_added = [], 0.0
    t_out = ref.t.copy()
    n_lead = 0
    if start_theta is not None:
        bt, bp, bv, ba = ruckig_between(limits, start_theta, np.zeros(3), np.zeros(3), out_p[0], out_v[0], out_a[0], rate)
        bp[0] = start_theta
        time_added = float(bt[-1])
        n_lead = bt.shape[0] - 1
        notes.append(f"lead-in from start_theta: {time_added:.3f} s")
        t_out = np.concatenate((bt[:-1], time_added + ref.t))
        out_p, out_v, out_a = (np.concatenate((x[:-1], y)) for x, y in ((bp, out_p), (bv, out_v), (ba, out_a)))
    traj = JointTrajectory(t_out, out_p, out_v, out_a)
    # the report (per output sample; the lead-in's target is its own attitude)
    q_out = gimbal.forward(out_p)
    q_ref = np.concatenate((q_out[:n_lead], ref.q))
    exact_log = ref.valid & ~replaced.any(axis=1) & ~projected
    err = np.degrees(chord_angle(q_out, q_ref))
    err_log = err[n_lead:]
    bound = []
    for s, e in runs(~exact_log & ref.valid):
        c = code[s:e]
        for j in range(3):
            for kind in np.unique(c[:, j][c[:, j] > 0]):
                bound.append(BoundWindow(float(ref.t[s]), float(ref.t[e - 1]), gimbal.names[j], CODE_NAMES[int(kind)]))
    for s, e in runs(projected):
        bound.append(BoundWindow(float(ref.t[s]), float(ref.t[e - 1]), "attitude", "position"))
    unwinds = []
    for k, branch_changed, dk in changes:
        if branch_changed:
            notes.append(f"branch switch at log time {ref.t[k]:.3f} s")
        for j in range(3):
            if dk[j]:
                unwinds.append((float(ref.t[k]), gimbal.names[j], int(dk[j])))
                notes.append(f"joint '{gimbal.names[j]}' unwound by {dk[j]:+d} turn(s) at log time {ref.t[k]:.3f} s")
    for k, j, n in rep.slips:
        notes.append(f"joint '{gimbal.names[j]}' fell {abs(n)} turn(s) behind a rotation too fast for it by log time "
                     f"{ref.t[k]:.3f} s (it follows the nearest whole turn)")
    gaps = []
    for g in ref.gaps:
        ends = [c if c >= 0 else K - 1 for a, b, c, _ in rep.late if a <= g.before and b >= g.after]
        end = max(ends) if ends else g.after
        catch_up = float(ref.t[end] - ref.t[g.after])
        gaps.append((g.t_start, g.t_end, catch_up))
        if catch_up > 0:
            worst = float(err_log[g.after:end + 1].max())
            notes.append(f"gap {g.t_start:.3f}..{g.t_end:.3f} s: the joints could not get across it in time; back on "
                         f"the log {catch_up:.3f} s after it (error up to {worst:.2f}°)")
        else:
            notes.append(f"gap {g.t_start:.3f}..{g.t_end:.3f} s bridged inside the gap")
    in_log = ref.valid
    plan_err = float(err_log[in_log].max()) if in_log.any() else 0.0
    if any(branch_changed for _, branch_changed, _ in changes) and reaches_lock(gimbal, limits):
        # slowed down, a pass by the lock the plan goes through is a flip on one branch the joints
        # can follow: the search runs on the reference that stays on its branch there
        speed = partial(_speed_on_branch, planner, ref, start_theta, multi_turn, max_speed, plan_err, err_log.copy())
    else:
        speed = partial(max_exact_speed, planner, ref, th, thd, thdd, code, lock, projected, multi_turn, max_speed,
                        plan_err, err_log.copy())
    if max_speed != 1.0 or plan_err > EXACT_TOLERANCE_DEG or ref.gaps:  # (else the plan itself says speed 1 is exact)
        speed = partial(_confirmed_speed, planner, times, quats, start_theta, speed)
    speed_note_at = len(notes)
    # where the log is out of reach the cause is the stop the projection holds a joint at
    at_stop = projected[:, None] & ((th <= limits.low + STOP_TOL_RAD) | (th >= limits.high - STOP_TOL_RAD))
    dep_code = np.where(at_stop, np.int8(POSITION), code).astype(code.dtype)
    departures = announce_departures(
        t_out, err, np.concatenate((np.zeros((n_lead, 3), dtype=code.dtype), dep_code)), gimbal.names,
        bridges=[(n_lead + g.before + 1, n_lead + g.after) for g in ref.gaps], limits=planner.limits,
        changes=[(n_lead + k, dk, branch_changed) for k, branch_changed, dk in changes])
    usage = measure(traj, planner.limits, rate_hz=None)
    pointing = None
    if aim is not None:  # pointing_error_deg(q_out, q_ref, boresight), the log's side shared with the score
        b = planner.boresight
        pointing = _pointing_deg(q_out, np.concatenate((_turn(q_out[:n_lead], b), aim())), b)
    report = FollowReport(
        duration=traj.duration,
        orientation_error_deg=err,
        pointing_error_deg=pointing,
        singularity_margin_deg=np.degrees(gimbal.singularity_margin(out_p)),
        velocity_fraction=usage.velocity,
        acceleration_fraction=usage.acceleration,
        jerk_fraction=usage.jerk,
        path="follow",
        time_added_s=time_added,
        time_added_reason="lead-in from start_theta" if time_added > 0 else "",
        gaps_bridged=gaps,
        bound=bound,
        unwinds=unwinds,
        notes=notes,
        exact=np.concatenate((np.ones(n_lead, dtype=bool), exact_log)),
        departures=departures,
        exact_speed=speed,
        speed_note_at=speed_note_at,
    )
    return traj, report
