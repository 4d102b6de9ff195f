"""The motion commands of `gimbal`: `point` (move to an orientation and hold it), `home` (every
joint to 0) and `plan` (a target or a log planned into a joint trajectory CSV and plot, no bus)."""
from __future__ import annotations

import math

import numpy as np

from controller.cli.inputs import add_log_options, add_outputs, add_target, check_reachable, log_window, target_quat
from controller.cli.output import EXIT_OK, BadInput, Progress
from controller.cli.runs import command_errors, finish_run, open_rig, outputs_lost, play_segments, run_figures, start_of
from controller.figures import human_summary, summary
from controller.kinematics import UnreachableError
from controller.planner.follow import MAX_GRID_SAMPLES
from controller.replay import auto_speed, plan_log
from controller.rotation import angle_between
from controller.session import (Session, check_distinct, check_output_paths, check_png, check_writable, close_session,
                                config_inputs, finishing, write_output)
from controller.stream import Segment

__all__ = ["register", "cmd_point", "cmd_home", "cmd_plan", "POINT_SETTLE_S"]

# `point` holds the target this long after arriving, so the servos settle (their lag and the
# integral term's recovery) before the final attitude is measured [s].
POINT_SETTLE_S = 0.5


def register(sub, parents) -> None:
    """Add point, home and plan to the subcommand parsers `sub` (global options from `parents`)."""
    p = sub.add_parser("point", parents=parents, help="move to an orientation and hold it")
    add_target(p, required=True)
    p.add_argument("--duration", type=float, default=None, help="take this long [s] (default: as fast as the limits allow)")
    add_outputs(p)
    p.set_defaults(handler=cmd_point)

    p = sub.add_parser("plan", parents=parents, help="plan a target or a log into a joint trajectory CSV (and a plot); no bus")
    add_target(p, required=False)
    p.add_argument("--log", default=None, help="plan this attitude log instead of a target")
    add_log_options(p)
    p.add_argument("--from", dest="start_theta", nargs=3, type=float, default=None, metavar=("J1", "J2", "J3"),
                   help="start at rest at these joint angles (default: 0 0 0 for a target; for a log, its first "
                        "sample's own)")
    p.add_argument("--out", default=None, help="joint trajectory CSV to write (t_s, rad, rad/s, rad/s^2)")
    p.add_argument("--plot", default=None, help="PNG plot of the joint trajectory against the limits")
    p.set_defaults(handler=cmd_plan)

    p = sub.add_parser("home", parents=parents, help="move every joint to 0 (inside its limits)")
    add_outputs(p, render=False)
    p.set_defaults(handler=cmd_home)


# add_log_options' options and their defaults: given with a target instead of --log, they are refused
LOG_OPTION_DEFAULTS = {"format": "auto", "topic": None, "columns": None, "speed": 1.0, "start": None, "end": None,
                       "yaw_origin": "first", "allow_truncated": False}


def _plan_move(cfg, start, q):
    from controller.planner import Planner
    try:
        return Planner.from_config(cfg).move(start, q)
    except UnreachableError as exc:
        raise BadInput(f"unreachable target on {cfg.name} ({cfg.path}): {exc}") from None
    except ValueError as exc:
        raise BadInput(f"cannot plan the move: {exc}") from None


def _timed(traj, duration):
    if duration is None:
        return traj
    if not math.isfinite(duration) or duration <= 0:
        raise BadInput(f"--duration must be a positive number of seconds, got {duration:g}")
    if duration + 1e-9 < traj.duration:
        raise BadInput(f"--duration {duration:g} s is too short: the limits need {traj.duration:.3f} s")
    return traj.scaled(duration / traj.duration) if traj.duration > 0 else traj


def _outputs(args, cfg) -> None:
    with command_errors(cfg.bus.port):
        check_output_paths(cfg, record=getattr(args, "record", None), report=getattr(args, "report", None),
                           render=getattr(args, "render", None))


def cmd_point(args, cfg, out) -> int:
    q = target_quat(args, cfg.gimbal)
    check_reachable(cfg, q)
    if args.duration is not None and (not math.isfinite(args.duration) or args.duration <= 0):
        raise BadInput(f"--duration must be a positive number of seconds, got {args.duration:g}")
    if args.duration is not None and args.duration * cfg.rate_hz >= MAX_GRID_SAMPLES:
        # (1e9 s once failed to allocate its ticks, after the rig was opened)
        raise BadInput(f"--duration {args.duration:g} s: more than the {MAX_GRID_SAMPLES} control samples "
                       f"({MAX_GRID_SAMPLES / cfg.rate_hz / 3600:.1f} h at {cfg.rate_hz:g} Hz) one move may hold")
    res, traj, videos, problems = _play_move(args, cfg, "point",
                                             lambda c, start: _timed(_plan_move(c, start, q)[0], args.duration),
                                             settle_s=POINT_SETTLE_S)
    with finishing():                       # the run is over: its figures and report are written whatever comes
        return _finish_point(args, cfg, out, q, res, traj, videos, problems)


def _finish_point(args, cfg, out, q, res, traj, videos, problems) -> int:
    extra = {}
    if res.ticks:
        final = float(np.degrees(angle_between(q, res.meas_q[-1])))
        extra["final_error_deg"] = (final, f"final attitude error {final:.3f}° (target vs measured)")
    if videos:
        extra["video"] = (str(videos[0]), f"video: {videos[0]}")
    return finish_run(cfg, args, res, ("point",), [traj], 0, None, out, "point", extra, problems)


def cmd_plan(args, cfg, out) -> int:
    q = target_quat(args, cfg.gimbal)
    if (q is None) == (args.log is None):
        raise BadInput("plan: give a target (--quat, --euler, --hpr or --look-at) or --log LOG, not both")
    for option, path in (("--out", args.out), ("--plot", args.plot)):
        if path is not None and not path.strip():     # (an empty --out once wrote nothing, silently)
            raise BadInput(f"{option}: needs a file name, got an empty one")
    with command_errors(cfg.bus.port):
        check_distinct([("--out", args.out), ("--plot", args.plot)], [*config_inputs(cfg), ("--log", args.log)])
    for option, path in (("--out", args.out), ("--plot", args.plot)):
        if path:  # before the plan, not after it
            with command_errors(cfg.bus.port):
                check_writable(option, path)
    if args.plot:
        with command_errors(cfg.bus.port):
            check_png("--plot", args.plot)
    speed = 1.0
    start = None
    if args.start_theta is not None:
        start = np.array(args.start_theta, dtype=float)
        start = start if args.rad else np.radians(start)
        if not np.all(np.isfinite(start)) or not cfg.limits.contains(start):
            raise BadInput(f"--from {' '.join(f'{v:g}' for v in args.start_theta)}: outside the joint limits of "
                           f"{cfg.name}")
    if args.log is not None:
        window = log_window(args, args.log)
        with command_errors(cfg.bus.port):
            if args.speed == "auto":
                window, best, (traj, report) = auto_speed(cfg, window, Progress(not args.json, "plan").note, start)
            else:
                traj, report = plan_log(cfg, window, Progress(not args.json, "plan").note, start)
        dropped, speed = window.dropped, window.speed
    else:
        given = [f"--{k.replace('_', '-')}" for k, default in LOG_OPTION_DEFAULTS.items() if getattr(args, k) != default]
        if given:
            raise BadInput(f"plan: {', '.join(given)} {'applies' if len(given) == 1 else 'apply'} to --log only "
                           "(a target is planned from --from)")
        check_reachable(cfg, q)
        traj, report = _plan_move(cfg, np.zeros(3) if start is None else start, q)
        dropped = 0
    figures = summary(cfg, None, None, [traj], dropped, "planned", report, speed=speed)
    if args.log is not None:
        figures["speed"] = speed
        figures["log_notes"] = list(window.log.notes)     # every note of the log's reader
        if args.speed == "auto":  # the speed auto planned at came from the log at its own pace
            figures["max_exact_speed"] = min(1.0, best)
    if args.out:
        try:
            traj.to_csv(args.out, names=cfg.joint_names)
        except OSError as exc:
            raise BadInput(f"--out {args.out}: {exc.strerror or exc}") from None
        figures["trajectory_csv"] = str(args.out)
    problems: list[str] = []
    if args.plot:
        from controller.plots import write_plan_report
        if write_output("--plot", args.plot, lambda: write_plan_report(args.plot, cfg, traj, report, title="plan"),
                        problems):
            figures["plot"] = str(args.plot)
    if problems:
        figures["not_written"] = list(problems)
    figures["notes"] = list(report.notes)
    human = human_summary(figures) + "".join(f"\n  {k}: {figures[k]}" for k in ("trajectory_csv", "plot") if k in figures)
    if args.log is not None:
        human += (f"\n  planned at {speed:.3f} x real time; max exact speed {figures.get('max_exact_speed', 0):.3f} "
                  f"(the fastest it follows the whole log within 0.05°)")
    out.result(figures, human)
    return outputs_lost(problems, out, EXIT_OK)


def cmd_home(args, cfg, out) -> int:
    from controller.planner import Planner
    home = np.clip(np.zeros(3), cfg.limits.low, cfg.limits.high)
    res, traj, videos, problems = _play_move(args, cfg, "home",
                                             lambda c, start: Planner.from_config(c).joint_move(start, home))
    with finishing():                       # the run is over: its figures and report are written whatever comes
        extra = {"video": (str(videos[0]), f"video: {videos[0]}")} if videos else None
        return finish_run(cfg, args, res, ("home",), [traj], 0, None, out, "home", extra, problems)


def _play_move(args, cfg, name: str, plan, settle_s: float = 0.05):
    """Open the config's rig, plan a move from where it is (``plan(cfg, start_joints_rad)`` ->
    JointTrajectory) and play it with the command's outputs; (StreamResult, trajectory, videos,
    problems: a line for a video that could not be written)."""
    _outputs(args, cfg)
    with command_errors(cfg.bus.port):
        session = Session(cfg, args.clock)
    try:
        traj = plan(session.cfg, start_of(open_rig(session)))
        res = play_segments(session, [Segment(traj, None, name)], args, Progress(not args.json, name), name,
                            settle_s=settle_s, figures=run_figures(cfg, (name,), [traj], 0, None))
    finally:
        problems: list[str] = []
        with finishing():
            videos = close_session(session, getattr(args, "render", None), problems)
    return res, traj, videos, problems
