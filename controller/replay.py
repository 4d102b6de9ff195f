"""Replaying an attitude log on a rig, the library call behind `gimbal replay` and `gimbal
validate`: the log window's plan, the lead-in from where the joints are, the stream with the log's
own attitude as the target, the recording, and the run's figures.

    window = read_log_window("flight.ulg", end=40)
    outcome = replay(load_rig("config/attitude_rig.toml"), window, clock="virtual")
    outcome.summary["rms_error_deg"]
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controller.figures import summary as run_summary
from controller.kinematics import UnreachableError
from controller.planner import MAX_FOLLOW_SPEED, JointTrajectory, Planner, PlanReport
from controller.session import Session, check_output_paths, close_session, finishing, play, read_start, write_output
from controller.stream import ReplayTimeline, Segment, StreamResult

__all__ = ["replay", "plan_log", "lead_in", "auto_speed", "ReplayOutcome", "PlanError", "MIN_AUTO_SPEED",
           "AUTO_SPEED_MARGIN"]

MIN_AUTO_SPEED = 0.02  # `--speed auto` refuses a log that is exact only slower than this
AUTO_SPEED_MARGIN = 0.95  # `--speed auto` plays this fraction of the max exact speed (1 stays 1)


class PlanError(ValueError):
    """The planner cannot turn the log into a trajectory (an attitude the rig cannot reach, samples
    it cannot use); the message names the file and the rig. Bad input: nothing was sent."""


@dataclass
class ReplayOutcome:
    """What a replay did: `summary` (the figures of controller.figures.summary, plus "report",
    "recording" and "video" where written), `result` (the StreamResult; None for a dry run),
    the planned `trajectory` and its `plan` report, and `exit_reason` ("done", "dry-run", or the
    fault's, see controller.stream.EXIT_REASONS)."""

    summary: dict
    result: StreamResult | None
    trajectory: JointTrajectory
    plan: PlanReport
    exit_reason: str
    problems: list = field(default_factory=list)   # outputs that could not be written, a line each


def plan_log(cfg, window, note=None, start_theta=None) -> tuple[JointTrajectory, PlanReport]:
    """The joint trajectory of a LogWindow on the rig `cfg` (Planner.follow from its first
    sample, on the window's clock, from rest at the joint angles `start_theta` (3,) rad if given;
    the report's max_exact_speed is relative to that clock, searched up to the log's own pace).
    `note(text)` is told what is being planned. PlanError naming the file otherwise."""
    if note is not None:
        note(f"planning {len(window.t)} samples ({window.t[-1]:.1f} s) ...")
    try:
        # (a log slowed past MAX_FOLLOW_SPEED is refused by the size of its grid, in words of the log)
        return Planner.from_config(cfg).follow(window.t, window.q, start_theta=start_theta,
                                               max_speed=min(1.0 / getattr(window, "speed", 1.0), MAX_FOLLOW_SPEED))
    except UnreachableError as exc:
        raise PlanError(f"{window.log.path}: unreachable attitude on {cfg.name}: {exc}") from None
    except ValueError as exc:
        raise PlanError(f"{window.log.path}: cannot plan: {exc}") from None


def auto_speed(cfg, window, note=None, start_theta=None):
    """`--speed auto`: the window at the speed it plays exactly (its max exact speed on the rig
    `cfg`, AUTO_SPEED_MARGIN of it below 1), with that max exact speed [x real time] and the plan
    at it (from `start_theta`, as plan_log). PlanError with a one-line reason when that would be
    below MIN_AUTO_SPEED. Returns (window, max_exact_speed, (JointTrajectory, PlanReport))."""
    own = window.at_speed(1.0)
    traj, plan = plan_log(cfg, own, note, start_theta)
    best = float(plan.max_exact_speed)
    if best < MIN_AUTO_SPEED:
        note_ = next((n for n in plan.notes if n.startswith("max exact speed ")), "")
        why = note_[note_.find("(") + 1:-1] if "(" in note_ else "see the plan's notes"
        raise PlanError(f"{window.log.path}: --speed auto: no playback speed of at least {MIN_AUTO_SPEED:g} follows "
                        f"this log within 0.05° on {cfg.name}: max exact speed {best:.3f}, {why}")
    if best >= 1.0:
        return own, best, (traj, plan)
    chosen = own.at_speed(AUTO_SPEED_MARGIN * best)
    if note is not None:
        note(f"max exact speed {best:.3f}: playing at {chosen.speed:.3f} x real time")
    return chosen, best, plan_log(cfg, chosen, note, start_theta)


def lead_in(cfg, start, traj: JointTrajectory) -> JointTrajectory | None:
    """Joint-space move from rest at `start` (3,) rad to the trajectory's first state, or None
    when the joints are already there."""
    end = traj.theta[0]
    if np.allclose(start, end, atol=1e-9):
        return None
    try:
        return Planner.from_config(cfg).joint_move(start, end, traj.theta_dot[0], traj.theta_ddot[0])
    except ValueError as exc:
        raise PlanError(f"cannot move from where the joints are to the start of the plan on {cfg.name}: {exc}") from None


def replay(cfg, window, *, clock: str = "wall", dry_run: bool = False, record=None, report=None,
           render=None, progress=None, note=None, planned=None, watch=()) -> ReplayOutcome:
    """Replay the LogWindow `window` on the rig of `cfg` (a RigConfig; port "sim" starts the
    simulated rig on `clock` "virtual" or "wall"): plan it (or take `planned`, its (trajectory,
    report) from plan_log or auto_speed), move from where the joints are to its first state, play
    it against the log's own attitude on the log's own clock, and measure. `dry_run` plans and
    reports only. `watch`: objects that take every tick as it is recorded (a page showing the
    replay live: controller.web.live.TickWatcher). Outputs: `record` (every tick: .csv, or .mcap
    for Foxglove), `report` (PNG), `render` (MP4/GIF, the
    simulated rig only). `progress(k, n)` and `note(text)` are told how far it got.

    Raises before anything moves for bad input: PlanError, SessionError, GoalOutsideLimits, OSError
    (an output that cannot be written), ModelMismatch; and for a fault before the first goal:
    ServoMissing, BusError, RigError. A fault during the run ends it safely: see
    `ReplayOutcome.exit_reason` and `summary["fault"]`."""
    check_output_paths(cfg, record=record, report=report, render=None if dry_run else render,
                       inputs=[("the log", getattr(window.log, "path", None))])
    traj, plan = plan_log(cfg, window, note) if planned is None else planned
    speed = getattr(window, "speed", 1.0)
    if dry_run:
        figures = run_summary(cfg, None, None, [traj], window.dropped, "dry-run", plan, speed=speed)
        figures["speed"] = speed
        figures["log_notes"] = list(window.log.notes)
        problems: list[str] = []
        if report:
            from controller.plots import write_plan_report
            if write_output("--report", report, lambda: write_plan_report(report, cfg, traj, plan,
                                                                          title=f"replay plan: {window.log.path}"),
                            problems):
                figures["report"] = str(report)
        return ReplayOutcome(figures, None, traj, plan, "dry-run", problems)
    timeline = ReplayTimeline(traj.duration, window.t, window.q, plan.gaps_bridged, lead_s=plan.time_added_s)
    session = Session(cfg, clock)
    try:
        rig = session.open_rig()
        start = read_start(rig)
        lead = lead_in(session.cfg, start, traj)
        segments = [] if lead is None else [Segment(lead, None, "lead-in")]
        segments.append(Segment(traj, timeline.target, timeline.label, plan.departure_labels))
        trajs = [traj] if lead is None else [lead, traj]

        def figures_of(res):
            figures = run_summary(cfg, res, ("replay",), trajs, window.dropped, res.exit_reason, plan,
                                  plan_offset_s=0.0 if lead is None else lead.duration, speed=speed)
            figures["speed"] = speed
            figures["log_notes"] = list(window.log.notes)     # every note of the log's reader
            return figures

        res = play(session, segments, record=record, render=render, progress=progress, figures=figures_of,
                   watch=watch)
    except BaseException:
        session.close()
        raise
    problems: list[str] = []
    with finishing():                        # the run is over: its outputs are written whatever comes
        videos = close_session(session, render, problems)
        figures = figures_of(res)
        if report:
            from controller.plots import write_report
            if write_output("--report", report, lambda: write_report(report, cfg, res,
                                                                     title=f"replay of {window.log.path}"), problems):
                figures["report"] = str(report)
    if record:
        figures["recording"] = str(record)
    if videos:
        figures["video"] = str(videos[0])
    return ReplayOutcome(figures, res, traj, plan, res.exit_reason, problems)
