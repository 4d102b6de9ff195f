"""Every command in the README's "Use" section runs and succeeds (from the project root), and the
"Bring-up on real servos" rehearsal runs line by line on the emulated desk."""
from __future__ import annotations

import io
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from controller.config import load_rig
from controller.rotation import angle_between, look_at


def _use_commands(project_root):
    text = (project_root / "README.md").read_text()
    section = text.split("## Use", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [shlex.split(line) for line in block.splitlines() if line.strip()]


def test_readme_use_section_has_commands(project_root):
    commands = _use_commands(project_root)
    assert len(commands) >= 3 and all(c[0] == ".venv/bin/gimbal" for c in commands)


@pytest.mark.slow
def test_every_readme_command_succeeds(project_root, shared_logs, monkeypatch, capsys):
    monkeypatch.chdir(project_root)
    for argv in _use_commands(project_root):
        code = main(argv[1:])
        captured = capsys.readouterr()
        assert code == 0, f"{shlex.join(argv)}: exit {code}: {captured.err}"
    assert (project_root / "out" / "point.csv").stat().st_size > 0
    assert (project_root / "out" / "replay.png").read_bytes()[:4] == b"\x89PNG"
    assert (project_root / "out" / "plan.csv").stat().st_size > 0


def _bringup_lines(project_root):
    text = (project_root / "README.md").read_text()
    section = text.split("## Bring-up on real servos", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```console\n(.*?)```", section, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


@pytest.mark.slow
def test_readme_bringup_rehearsal_runs_on_the_desk(project_root, monkeypatch, capsys):
    """The "Bring-up on real servos" console block, line by line: `$ ...` run from the project
    root (`gimbal sim` in its own process, as in a second terminal), `sim> ...` typed into it."""
    monkeypatch.chdir(project_root)
    lines = _bringup_lines(project_root)
    assert [line.split()[0] for line in lines].count("sim>") >= 3
    sim = None
    answers = []
    try:
        for line in lines:
            if line.startswith("sim> "):
                assert sim is not None, f"{line!r} comes before the sim is started"
                sim.stdin.write(line[5:] + "\n")
                sim.stdin.flush()
                answers.append(sim.stdout.readline().strip())
                assert answers[-1] and not answers[-1].startswith("error"), f"{line}: {answers[-1]}"
                continue
            argv = shlex.split(line[2:])
            if argv[0] != ".venv/bin/gimbal":            # a shell line (copying the config)
                subprocess.run(line[2:], shell=True, check=True)
            elif "sim" in argv:                  # the console script beside this Python, in its own process
                sim = subprocess.Popen([Path(sys.executable).with_name("gimbal"), *argv[1:]], text=True,
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
                assert sim.stdout.readline().startswith("/dev/")
            else:
                monkeypatch.setattr(sys, "stdin", io.StringIO("\n" * 5))      # Enter at every prompt
                code = main(argv[1:])
                captured = capsys.readouterr()
                assert code == 0, f"{line}: exit {code}: {captured.err}"
    finally:
        if sim is not None:
            sim.terminate()
            sim.wait(timeout=20)
    cfg = load_rig(project_root / "out" / "my_gimbal.toml")
    assert cfg.bus.timeout_ms == 250
    assert all(j.zero_ticks != 2048 for j in cfg.joints)          # the desk's horns sat elsewhere
    q = np.array([float(v) for v in re.search(r"\[([^\]]+)\]$", answers[-1]).group(1).split(",")])
    assert np.degrees(float(angle_between(q, look_at(np.array([1.0, 0.0, -1.0]))))) < 0.5
    assert not (project_root / "out" / "desk").exists()
