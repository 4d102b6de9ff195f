"""`python -m sim.emulator --link PATH` (and its desk, --factory): a link that cannot be made is
one line and exit 2, before the device is served where it can be told (it was a traceback, after
the device's path had been printed), and nothing that is there is replaced but an old symlink."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

import sim.emulator

ROOT = Path(__file__).resolve().parents[2]
CAMERA = str(ROOT / "config" / "camera_gimbal.toml")


@pytest.mark.parametrize("mode", [[], ["--factory"]], ids=["rig", "desk"])
@pytest.mark.parametrize("kind", ["missing folder", "a folder", "a file", "empty"])
def test_a_link_that_cannot_be_made_is_one_line_exit_2(tmp_path, capsys, mode, kind):
    there = tmp_path / "keep.txt"
    there.write_text("the user's file")
    link = {"missing folder": str(tmp_path / "no" / "such" / "dev"), "a folder": str(tmp_path),
            "a file": str(there), "empty": ""}[kind]
    assert sim.emulator.main(["--config", CAMERA, *mode, "--link", link]) == 2
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("sim.emulator: --link"), cap.err
    assert cap.out == ""                           # no device offered
    assert there.read_text() == "the user's file" and not os.path.islink(there)
