"""`validate()`: every case through an engine, each judged against the thresholds as it finishes
and its files written, gathered per (log, rig); Ctrl-C cancels what is left and keeps what has
finished.

    cases = make_cases(["logs/"], ["config/camera_gimbal.toml", "config/attitude_rig.toml"], LogOptions(end=10))
    v = validate(cases, jobs=2, thresholds=Thresholds(max_rms=0.5), out_dir="out/validate")
    v.exit_status, [(r.case.id, r.status, r.figures["rms_error_deg"]) for r in v.results]
"""
from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from controller.validate.cases import Case
from controller.validate.engines import open_engine
from controller.validate.outputs import write_case_dir
from controller.validate.run import CaseRun
from controller.validate.verdict import ERROR, FAIL, PASS, Breach, Thresholds, judge, severity

__all__ = ["validate", "Validation", "CaseResult", "DEFAULT_CASE_TIMEOUT_S"]

# A case's wall-time limit [s] unless told otherwise: generous (a 300 s log replays in about 100 s
# on the virtual clock here), so that only a case that is stuck ends as a timeout.
DEFAULT_CASE_TIMEOUT_S = 3600.0


@dataclass
class CaseResult:
    """A finished case: `status` PASS, FAIL (figures over a threshold: `breaches`) or ERROR
    (`error`, one line, of `error_kind`, see controller.validate.run.CaseRun); `figures` the
    replay summary (None when it never ran); `files` {"figures.json"|"recording.csv"|"report.png":
    path} written under the output folder; `elapsed_s` wall time, `where` the host:pid that ran it."""

    case: Case
    status: str
    figures: dict | None
    breaches: list[Breach] = field(default_factory=list)
    error: str | None = None
    error_kind: str | None = None
    elapsed_s: float = 0.0
    where: str = ""
    files: dict = field(default_factory=dict)


@dataclass
class Validation:
    """A batch's outcome: `results` (CaseResult per finished case, in the order of the cases),
    `cancelled` (cases Ctrl-C stopped before they finished), `interrupted`, the `thresholds`, the
    `engine` that ran them and its number of `workers`, and the batch's wall time `wall_s`."""

    results: list[CaseResult]
    cancelled: list[Case]
    interrupted: bool
    thresholds: Thresholds
    engine: str
    workers: int
    wall_s: float

    def get(self, log, config) -> CaseResult | None:
        """The result of the case of log file `log` on the rig of config file `config`."""
        log, config = Path(log).resolve(), Path(config).resolve()
        return next((r for r in self.results if r.case.log == log and r.case.config == config), None)

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.results)

    def worst_first(self) -> list[CaseResult]:
        return sorted(self.results, key=lambda r: severity(r.status, r.figures, r.breaches, self.thresholds))

    @property
    def exit_status(self) -> int:
        """The command's exit status: 130 interrupted, 1 any case failed or errored, 0 all passed."""
        if self.interrupted:
            return 130
        return 0 if all(r.status == PASS for r in self.results) else 1


def validate(cases, jobs: int | None = None, scheduler=None, *, thresholds: Thresholds | None = None,
             case_timeout_s: float | None = DEFAULT_CASE_TIMEOUT_S, out_dir=None, on_result=None,
             engine=None) -> Validation:
    """Run every Case of `cases` and judge it against `thresholds`.

    Where: `engine` (from controller.validate.engines.open_engine, left open), else
    open_engine(jobs, scheduler): jobs 1 in this process, jobs N local worker processes (default:
    the CPUs), scheduler "local" a Dask LocalCluster, "tcp://HOST:PORT" a running Dask cluster, or
    a distributed.Client. `case_timeout_s`: a case's wall-time limit (None: none). `out_dir`: per
    case the figures (figures.json), the recording and the report PNG, in OUT/rig/log/.
    `on_result(result, finished, total)` is called as each case finishes.

    One bad case never stops the others: its result is an ERROR. Ctrl-C cancels the cases not
    yet finished and returns with `interrupted` set. Raises ValidateError for bad usage (e.g. a
    scheduler that cannot be reached) and ValueError for two cases with the same id."""
    cases = list(cases)
    ids = [c.id for c in cases]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise ValueError(f"two cases are both {dup}")
    thresholds = thresholds or Thresholds()
    t0 = time.monotonic()
    own = engine is None
    engine = open_engine(jobs, scheduler) if own else engine
    finished: dict[str, CaseResult] = {}
    interrupted = False
    # (the engine is closed with Ctrl-C held off too: a second one must not end the batch there)
    with _ctrl_c_while_waiting(getattr(engine, "polls_for_stop", False)) as (waiting, stop):
        try:
            name, workers = engine.name, engine.workers
            runs = engine.run(cases, timeout_s=case_timeout_s, artifacts=out_dir is not None, stop=stop)
            try:
                while True:
                    with waiting():
                        run = next(runs, None)
                    if run is None:
                        break
                    result = _judged(run, thresholds)
                    if out_dir is not None:
                        result.files = write_case_dir(out_dir, result, run.files)
                    finished[run.case.id] = result
                    if on_result is not None:
                        on_result(result, len(finished), len(cases))
            except KeyboardInterrupt:
                interrupted = True
            finally:
                runs.close()                 # cancels what is left
        finally:
            if own:
                engine.close()
    return Validation([finished[c.id] for c in cases if c.id in finished],
                      [c for c in cases if c.id not in finished], interrupted, thresholds, name, workers,
                      time.monotonic() - t0)


@contextmanager
def _ctrl_c_while_waiting(polled: bool = False):
    """(waiting, stop): Ctrl-C (SIGINT, and SIGTERM where the caller made it act as Ctrl-C:
    signal.default_int_handler) interrupts only inside ``with waiting():`` (a case running here, or
    the wait for the next result); one that comes while a finished case is being judged, written and
    told is held until the next wait, so every case in the results has been told and none told is
    left out. `polled`: it never raises KeyboardInterrupt from the handler; the engine's wait asks
    `stop()` (true once one came) and raises it itself. Off the main thread (no signal handler
    there) nothing changes."""
    state = {"waiting": False, "held": False}

    def on_signal(signum, frame):
        state["held"] = True
        if state["waiting"] and not polled:
            raise KeyboardInterrupt

    @contextmanager
    def waiting():
        state["waiting"] = True
        try:
            if state["held"]:
                raise KeyboardInterrupt
            yield
        finally:
            state["waiting"] = False

    main = threading.current_thread() is threading.main_thread()
    signums = [signal.SIGINT]
    if main and signal.getsignal(signal.SIGTERM) is signal.default_int_handler:
        signums.append(signal.SIGTERM)
    previous = {n: signal.signal(n, on_signal) for n in signums} if main else {}
    try:
        yield waiting, (lambda: state["held"])
    finally:
        for n, handler in previous.items():
            signal.signal(n, handler)


def _judged(run: CaseRun, thresholds: Thresholds) -> CaseResult:
    common = dict(elapsed_s=run.elapsed_s, where=run.where)
    if run.error is not None:
        return CaseResult(run.case, ERROR, run.figures, [], run.error, run.error_kind, **common)
    breaches = judge(run.figures, thresholds)
    return CaseResult(run.case, FAIL if breaches else PASS, run.figures, breaches, **common)
