"""How the target options read what is typed: any number (an exponent, a sign, a tiny or a huge
scale) is the number it says, and an option that does not apply to the target given is refused
in one line (exit 2) rather than dropped without a word."""
from __future__ import annotations

import json

import pytest

from controller.cli import main


def _plan(capsys, tmp_path, *target):
    """(exit status, stderr, the planned trajectory CSV's text) of `plan TARGET`."""
    out = tmp_path / "traj.csv"
    out.unlink(missing_ok=True)
    code = main(["--json", "plan", *target, "--out", str(out)])
    cap = capsys.readouterr()
    return code, cap.err, out.read_text() if out.exists() else None


def _refused(capsys, tmp_path, *argv):
    code, err, csv = _plan(capsys, tmp_path, *argv)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and csv is None, err
    return lines[0]


@pytest.mark.parametrize("target", [["--quat", "1", "0", "0", "0"], ["--hpr", "10", "20", "30"],
                                    ["--look-at", "1", "0", "-1"]], ids=["quat", "hpr", "look-at"])
def test_seq_with_another_target_than_euler_is_refused(capsys, tmp_path, target):
    # (plan --hpr 10 20 30 --seq ZYX planned the heading-pitch-bank target, --seq ignored)
    assert "--seq applies to --euler only" in _refused(capsys, tmp_path, *target, "--seq", "ZYX")


def test_rad_with_a_target_without_angles_is_refused_unless_from_takes_it(capsys, tmp_path):
    assert "--rad applies to angles" in _refused(capsys, tmp_path, "--quat", "1", "0", "0", "0", "--rad")
    assert "--rad applies to angles" in _refused(capsys, tmp_path, "--look-at", "1", "0", "-1", "--rad")
    code, err, csv = _plan(capsys, tmp_path, "--look-at", "1", "0", "-1", "--rad", "--from", "0.1", "0", "0")
    assert code == 0 and csv.splitlines()[1].split(",")[1:4] == ["0.1", "0", "0"], err


@pytest.mark.parametrize("typed, same", [
    (["--euler", "-1e-3", "20", "-3E+1"], ["--euler", "-0.001", "20", "-30"]),
    (["--euler", "-.5", "-5.", "1"], ["--euler", "-0.5", "-5", "1"]),
], ids=["exponents", "bare points"])
def test_negative_numbers_in_any_float_form_are_values(capsys, tmp_path, typed, same):
    # (`--euler -1e-3 0 0` said "argument --euler: expected 3 arguments")
    code, err, csv = _plan(capsys, tmp_path, *typed, "--seq", "ZYX")
    assert code == 0, err
    assert _plan(capsys, tmp_path, *same, "--seq", "ZYX")[2] == csv


def test_minus_inf_is_read_as_a_number_and_refused_as_one(capsys, tmp_path):
    assert "not a usable quaternion" in _refused(capsys, tmp_path, "--quat", "-inf", "1", "0", "0")
    assert "angles must be finite" in _refused(capsys, tmp_path, "--euler", "-nan", "0", "0", "--seq", "ZYX")


@pytest.mark.parametrize("scaled, unit", [
    (["--look-at", "1e300", "0", "-1e300"], ["--look-at", "1", "0", "-1"]),
    (["--look-at", "1e-10", "0", "-1e-10"], ["--look-at", "1", "0", "-1"]),
    (["--quat", "1e-10", "0", "0", "1e-10"], ["--quat", "1", "0", "0", "1"]),
    (["--quat", "1e300", "0", "0", "1e300"], ["--quat", "1", "0", "0", "1"]),
], ids=["huge direction", "tiny direction", "tiny quaternion", "huge quaternion"])
def test_a_direction_or_quaternion_is_the_same_at_any_scale(capsys, tmp_path, scaled, unit):
    # (1e300 printed numpy's overflow warnings; 1e-10 was refused as zero)
    code, err, csv = _plan(capsys, tmp_path, *scaled)
    assert code == 0 and err == "", err
    assert csv == _plan(capsys, tmp_path, *unit)[2]


def test_a_zero_direction_or_quaternion_is_refused(capsys, tmp_path):
    assert "need a non-zero direction" in _refused(capsys, tmp_path, "--look-at", "0", "0", "-0")
    assert "not a usable quaternion" in _refused(capsys, tmp_path, "--quat", "0", "0", "0", "0")
    main(["--json", "plan", "--quat", "0", "0", "0", "0"])
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["exit_reason"] == "bad_input"
