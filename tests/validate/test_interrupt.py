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
