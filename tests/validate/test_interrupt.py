"""Ctrl-C during `gimbal validate` (the installed command, SIGINT to its whole process group as a
terminal sends it): the remaining cases are cancelled, the outputs of the finished ones are
written, exit 130, no traceback; in this process and on local worker processes."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest

from .conftest import END_S, RIGS

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("jobs, signum, presses", [("1", signal.SIGINT, 1), ("2", signal.SIGINT, 1),
                                                   ("1", signal.SIGTERM, 1), ("1", signal.SIGINT, 10),
                                                   ("2", signal.SIGINT, 10)],
                         ids=["jobs 1", "jobs 2", "SIGTERM", "jobs 1, ten presses", "jobs 2, ten presses"])
def test_ctrl_c_cancels_the_rest_and_writes_the_finished(short_logs, tmp_path, jobs, signum, presses):
    # (SIGTERM, as a cancelled CI job sends it to the command, once killed it: no outputs at all.
    # Ten presses of an impatient user: the ones after the first come while the cases are
    # cancelled, the workers closed and the files written, and end none of that; one inside Dask's
    # close once ended the command there, with no --junit, --summary or JSON)
    gimbal = shutil.which("gimbal", path=os.path.dirname(sys.executable))
    assert gimbal, "the `gimbal` console script is not installed (pip install -e .)"
    junit, summary = tmp_path / "v.xml", tmp_path / "v.md"
    argv = [gimbal, "validate", "--config", str(RIGS[0]), "--config", str(RIGS[1]), "--jobs", jobs,
            "--end", str(END_S), "--junit", str(junit), "--summary", str(summary), "--json", *map(str, short_logs)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        first = proc.stdout.readline()
        assert first.startswith("[1/6]"), first + proc.stderr.read()
        for _ in range(presses):
            with contextlib.suppress(ProcessLookupError):
                if signum == signal.SIGINT:
                    os.killpg(proc.pid, signum)             # as a terminal sends it: the whole group
                else:
                    proc.send_signal(signum)
            time.sleep(0.03)
        rest, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    lines = [first] + rest.strip().splitlines()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err and "interrupted" in err, err
    data = json.loads(lines[-1])
    finished = [ln for ln in lines[:-1] if ln.startswith("[")]
    assert data["exit_reason"] == "interrupted" and data["cancelled"] > 0
    assert len(data["results"]) == len(finished) == data["cases"] - data["cancelled"]
    assert all(r["figures"]["exit_reason"] == "done" for r in data["results"])   # none cut short is listed
    root = ET.parse(junit).getroot()
    assert int(root.get("tests")) == len(finished)
    assert "cancelled" in summary.read_text()


def _spawned_workers(pid: int) -> list:
    """The multiprocessing children (Dask's worker processes) of process `pid` now."""
    import psutil

    found = []
    for child in psutil.Process(pid).children(recursive=True):
        with contextlib.suppress(psutil.Error):
            if any("multiprocessing" in part for part in child.cmdline()):
                found.append(child)
    return found


def test_ctrl_c_while_the_workers_start_ends_the_run_before_any_case(short_logs, tmp_path):
    # (the command ignored SIGINT while its local cluster started, for the workers to inherit it:
    # a Ctrl-C in that second or two was lost, and the whole run went on to its end)
    gimbal = shutil.which("gimbal", path=os.path.dirname(sys.executable))
    assert gimbal, "the `gimbal` console script is not installed (pip install -e .)"
    argv = [gimbal, "validate", "--config", str(RIGS[0]), "--jobs", "2", "--end", str(END_S),
            "--junit", str(tmp_path / "v.xml"), *map(str, short_logs)]
    temp = tmp_path / "tmp"
    temp.mkdir()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "TMPDIR": str(temp)})
    try:
        deadline = time.monotonic() + 120.0
        while not _spawned_workers(proc.pid):
            assert proc.poll() is None and time.monotonic() < deadline, "no worker process was started"
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGINT)                  # as a terminal sends it: the whole group
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, out + err
    assert not [ln for ln in out.splitlines() if ln.startswith("[")], out      # no case was run
    assert "Traceback" not in err and "interrupted" in err.strip().splitlines()[-1], err
    assert not list(temp.glob("gimbal-workers-*"))          # the workers' launcher is removed


def test_local_workers_ignore_ctrl_c_also_when_restarted():
    # (a worker the nanny restarted after one died, mid-run, did not ignore it: the next Ctrl-C,
    # sent to the whole process group, hit it as well)
    import psutil

    from controller.validate.engines import open_engine

    def sigint_handler():
        import signal as s
        return s.getsignal(s.SIGINT) == s.SIG_IGN

    with open_engine(jobs=2) as engine:
        assert all(engine.client.run(sigint_handler).values())
        [first, *_] = engine.client.run(os.getpid).values()
        psutil.Process(first).kill()
        deadline, pids = time.monotonic() + 120.0, set()
        while True:
            with contextlib.suppress(OSError):             # (a run that met the dying worker)
                pids = set(engine.client.run(os.getpid).values())
                if first not in pids and len(pids) == 2:
                    break
            assert time.monotonic() < deadline, f"the killed worker was not replaced: {pids}"
            time.sleep(0.1)
        assert all(engine.client.run(sigint_handler).values())
