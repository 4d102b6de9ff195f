"""An output may not be one of the command's inputs (the log, the config, its rig model) or another
of its outputs, by any path to it: exit 2 with one line naming both, before anything is written or
moved, and the file is left as it was. (`plan --log L --out L` once replaced the log with the
trajectory CSV and exited 0; `--out X --plot X` left only the plot, the JSON naming the CSV.)"""
from __future__ import annotations

import json
import os
import shutil

import pytest

from controller.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")


@pytest.fixture
def inputs(shared_logs, tmp_path):
    """(log, config) copies in tmp_path: a ULog and the camera gimbal's config (its model beside)."""
    log = tmp_path / "small.ulg"
    shutil.copy(shared_logs / "px4" / "pyulog_sample_log_small.ulg", log)
    config = tmp_path / "rig.toml"
    text = open(CAMERA).read()
    assert 'model = "models/' in text
    config.write_text(text.replace('model = "models/', f'model = "{ROOT}/models/'))
    return log, config


def _refused(capsys, argv, *, kept, names):
    before = {p: p.read_bytes() for p in kept}
    code = main(argv)
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, cap.err
    assert json.loads(cap.out.splitlines()[-1])["exit_reason"] == "bad_input"
    assert "the same file as" in lines[0] and all(n in lines[0] for n in names), lines[0]
    assert {p: p.read_bytes() for p in kept} == before          # nothing overwritten
    return lines[0]


def test_plan_never_writes_over_its_log_its_config_or_its_other_output(inputs, tmp_path, capsys):
    log, config = inputs
    _refused(capsys, ["--config", str(config), "--json", "plan", "--log", str(log), "--out", str(log)],
             kept=[log], names=["--out", "--log"])
    # another path to the same file: relative, through a link
    os.symlink(config, tmp_path / "link.toml")
    _refused(capsys, ["--config", str(config), "--json", "plan", "--euler", "10", "20", "30", "--seq", "ZYX",
                      "--out", str(tmp_path / "link.toml")], kept=[config], names=["--out", "--config"])
    plot = tmp_path / "p.png"
    plot.write_bytes(b"an earlier plot")
    _refused(capsys, ["--config", str(config), "--json", "plan", "--euler", "10", "20", "30", "--seq", "ZYX",
                      "--out", str(plot), "--plot", str(tmp_path / "." / "p.png")], kept=[plot], names=["--plot", "--out"])


def test_a_replay_never_records_over_its_log_nor_reports_over_its_recording(inputs, tmp_path, capsys):
    log, config = inputs
    link = tmp_path / "log_link.csv"
    os.symlink(log, link)
    _refused(capsys, ["--config", str(config), "--port", "sim", "--clock", "virtual", "--json", "replay", str(log),
                      "--record", str(link)], kept=[log], names=["--record", "the log"])
    rec = tmp_path / "r.csv"
    rec.write_text("an earlier recording\n")
    _refused(capsys, ["--config", str(config), "--port", "sim", "--clock", "virtual", "--json", "replay", str(log),
                      "--record", str(rec), "--report", str(rec)], kept=[rec], names=["--report", "--record"])


def test_validate_never_writes_its_junit_or_summary_over_a_log_or_each_other(inputs, tmp_path, capsys):
    log, config = inputs
    _refused(capsys, ["--json", "validate", "--config", str(config), "--dry-run", str(log), "--junit", str(log)],
             kept=[log], names=["--junit", "a log"])
    junit = tmp_path / "v.xml"
    junit.write_text("<testsuites/>")
    _refused(capsys, ["--json", "validate", "--config", str(config), "--dry-run", str(log), "--junit", str(junit),
                      "--summary", str(junit)], kept=[junit], names=["--summary", "--junit"])


@pytest.mark.parametrize("option", ["--out", "--plot"])
def test_an_empty_output_name_is_refused(capsys, option):
    # (`plan --out ''` planned, wrote nothing and exited 0)
    code = main(["--json", "plan", "--euler", "10", "20", "30", "--seq", "ZYX", option, ""])
    cap = capsys.readouterr()
    assert code == 2 and cap.err.strip() == f"gimbal: {option}: needs a file name, got an empty one"
