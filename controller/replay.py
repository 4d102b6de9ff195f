"""Replaying an attitude log on a rig, the library call behind `gimbal replay` and `gimbal
validate`: the log window's plan, the lead-in from where the joints are, the stream with the log's
own attitude as the target, the recording, and the run's figures.

    window = read_log_window("flight.ulg", end=40)
    outcome = replay(load_rig("config/attitude_rig.toml"), window, clock="virtual")
    outcome.summary["rms_error_deg"]
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.figures import summary as run_summary
from controller.kinematics import UnreachableError
from controller.planner import JointTrajectory, Planner, PlanReport
from controller.session import Session, check_output_paths, play, read_start
from controller.stream import ReplayTimeline, Segment, StreamResult

__all__ = ["replay", "plan_log", "lead_in", "ReplayOutcome", "PlanError"]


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


def plan_log(cfg, window, note=None) -> tuple[JointTrajectory, PlanReport]:
    """The joint trajectory of a LogWindow on the rig `cfg` (Planner.follow from its first
    sample). `note(text)` is told what is being planned. PlanError naming the file otherwise."""
    if note is not None:
        note(f"planning {len(window.t)} samples ({window.t[-1]:.1f} s) ...")
    try:
        return Planner.from_config(cfg).follow(window.t, window.q, start_theta=None)
    except UnreachableError as exc:
        raise PlanError(f"{window.log.path}: unreachable attitude on {cfg.name}: {exc}") from None
    except ValueError as exc:
        raise PlanError(f"{window.log.path}: cannot plan: {exc}") from None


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
           render=None, progress=None, note=None, watch=()) -> ReplayOutcome:
    """Replay the LogWindow `window` on the rig of `cfg` (a RigConfig; port "sim" starts the
    simulated rig on `clock` "virtual" or "wall"): plan it, move from where the joints are to its
    first state, play it against the log's own attitude, and measure. `dry_run` plans and
    reports only. `watch`: objects that take every tick as it is recorded (a page showing the
    replay live: controller.web.live.TickWatcher). Outputs: `record` (every tick: .csv, or .mcap for Foxglove), `report` (PNG), `render` (MP4/GIF, the
    simulated rig only). `progress(k, n)` and `note(text)` are told how far it got.

    Raises before anything moves for bad input: PlanError, SessionError, GoalOutsideLimits, OSError
    (an output that cannot be written), ModelMismatch; and for a fault before the first goal:
    ServoMissing, BusError, RigError. A fault during the run ends it safely: see
    `ReplayOutcome.exit_reason` and `summary["fault"]`."""
    check_output_paths(cfg, record=record, report=report, render=None if dry_run else render)
    traj, plan = plan_log(cfg, window, note)
    if dry_run:
        figures = run_summary(cfg, None, None, [traj], window.dropped, "dry-run", plan)
        if report:
            from controller.plots import write_plan_report
            write_plan_report(report, cfg, traj, plan, title=f"replay plan: {window.log.path}")
            figures["report"] = str(report)
        return ReplayOutcome(figures, None, traj, plan, "dry-run")
    timeline = ReplayTimeline(traj.duration, window.t, window.q, plan.gaps_bridged)
    session = Session(cfg, clock)
    try:
        rig = session.open_rig()
        start = read_start(rig)
        lead = lead_in(session.cfg, start, traj)
        segments = [] if lead is None else [Segment(lead, None, "lead-in")]
        segments.append(Segment(traj, timeline.target, timeline.label, plan.departure_labels))
        trajs = [traj] if lead is None else [lead, traj]

        def figures_of(res):
            return run_summary(cfg, res, ("replay",), trajs, window.dropped, res.exit_reason, plan,
                               plan_offset_s=0.0 if lead is None else lead.duration)

        res = play(session, segments, record=record, render=render, progress=progress, figures=figures_of,
                   watch=watch)
    finally:
        videos = session.close()
    figures = figures_of(res)
    if report:
        from controller.plots import write_report
        write_report(report, cfg, res, title=f"replay of {window.log.path}")
        figures["report"] = str(report)
    if record:
        figures["recording"] = str(record)
    if videos:
        figures["video"] = str(videos[0])
    return ReplayOutcome(figures, res, traj, plan, res.exit_reason)
