"""The `gimbal` command in-process (controller.cli.main) against the emulator on a pty: exit
codes, one-line messages, --json, and that bad input never reaches a servo."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from controller.cli import main
from controller.cli.motion import POINT_SETTLE_S
from controller.config import load_rig
from controller.recording import read_recording
from sim.backend import start

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")


@pytest.fixture
def emulated():
    """The camera gimbal's servos (ideal physics) on a pty the CLI opens as a serial port."""
    backend = start(load_rig(CAMERA), clock="wall", physics="ideal")
    yield backend
    backend.close()


def _untouched(backend):
    """No goal written and no torque: every servo as it powered on."""
    return all(not s.torque_enabled and s.get("Goal Position") == 0 for s in backend.servos)


def _console_script() -> str:
    """The installed `gimbal` script (the package's [project.scripts]); its absence is a failure."""
    found = shutil.which("gimbal", path=os.path.dirname(sys.executable)) or shutil.which("gimbal")
    assert found, "the `gimbal` console script is not installed (pip install -e .)"
    return found


def _run(capsys, argv):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _one_line_error(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_help_exits_0(capsys):
    code, out, _ = _run(capsys, ["--help"])
    assert code == 0 and "replay" in out and "point" in out
    code, out, _ = _run(capsys, ["replay", "--help"])
    assert code == 0 and "--yaw-origin" in out


def _write(tmp_path, name, data: bytes | str):
    p = tmp_path / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return str(p)


def bad_inputs(tmp_path, shared_logs):
    ulog = (shared_logs / "px4" / "pyulog_sample.ulg").read_bytes()
    rng = np.random.default_rng(7)
    nan_csv = "t,qw,qx,qy,qz\n" + "".join(f"{k * 0.01},nan,nan,nan,nan\n" for k in range(20))
    zero_csv = "t,qw,qx,qy,qz\n" + "".join(f"{k * 0.01},0,0,0,0\n" for k in range(20))
    bad_cfg = open(CAMERA).read().replace("rate_hz = 200", "rate_hz = 200\nrate_hx = 100")
    return {
        "missing file": (["replay", str(tmp_path / "nope.ulg")], "file not found"),
        "truncated ulog": (["replay", _write(tmp_path, "cut.ulg", ulog[:5000])], "truncated"),
        "random bytes as ulog": (["replay", _write(tmp_path, "noise.ulg", rng.bytes(4000)), "--format", "ulog"], "noise.ulg"),
        "csv unknown columns": (["replay", _write(tmp_path, "cols.csv", "time,a,b,c\n0,1,2,3\n1,1,2,3\n")], "cols.csv"),
        "only-NaN quaternions": (["replay", _write(tmp_path, "nan.csv", nan_csv)], "nan.csv"),
        "zero quaternions in a log": (["replay", _write(tmp_path, "zero.csv", zero_csv)], "zero.csv"),
        "zero quaternion target": (["point", "--quat", "0", "0", "0", "0"], "--quat"),
        "unreachable point": (["point", "--euler", "0", "0", "80", "--seq", "ZYX"], "roll"),
        "euler without seq": (["point", "--euler", "0", "0", "10"], "--seq"),
        "duration past one move": (["point", "--hpr", "10", "0", "0", "--duration", "1e9"],
                                   "--duration 1e+09 s: more than the 2000000 control samples"),   # (a MemoryError)
        "empty recording name": (["point", "--hpr", "10", "0", "0", "--record", ""], "--record: needs a file name"),
        "a device as a log": (["replay", "/dev/zero", "--format", "csv"], "/dev/zero: not a regular file"),
        # (an angle where rounding alone picks the attitude was pointed at)
        "angle of 1e308 degrees": (["point", "--hpr", "1e308", "0", "0"], "--hpr: angles of at most 1000000 deg"),
        "bad config key": (["--config", _write(tmp_path, "bad.toml", bad_cfg), "status"], "rate_hx"),
        "usage": (["point", "--quat", "1", "0"], "--quat"),
        "bad speed": (["replay", str(shared_logs / "px4" / "pyulog_sample.ulg"), "--speed", "0"], "--speed"),
        "window past the end": (["replay", str(shared_logs / "px4" / "pyulog_sample.ulg"), "--start", "500"], "lasts"),
        # outputs written only after a run (a report, a plot) are tried first: they once failed after
        # the rig had moved, or after the plan, with the bare OSError or an internal error
        "report that cannot be written": (["point", "--hpr", "10", "0", "0", "--report", "/proc/gimbal-report.png"],
                                          "--report /proc/gimbal-report.png: cannot write it"),
        "report that is a folder": (["replay", str(shared_logs / "px4" / "pyulog_sample.ulg"), "--report", str(tmp_path)],
                                    "is a folder, not a file"),
        "record under a file": (["point", "--hpr", "10", "0", "0", "--record", _write(tmp_path, "f.txt", "x") + "/r.csv"],
                                "f.txt is a file, not a folder"),
        "plot that cannot be written": (["plan", "--hpr", "10", "0", "0", "--plot", "/proc/gimbal-plot.png"],
                                        "--plot /proc/gimbal-plot.png: cannot write it"),
        # (written as NAME.png while the run said NAME)
        "report that is not a png": (["point", "--hpr", "10", "0", "0", "--report", str(tmp_path / "r.jpg")],
                                     "r.jpg: the picture is a PNG; end its name in .png"),
        "plot without a suffix": (["plan", "--hpr", "10", "0", "0", "--plot", str(tmp_path / "plot")],
                                  "--plot"),
    }


CASES = ["missing file", "truncated ulog", "random bytes as ulog", "csv unknown columns", "only-NaN quaternions",
         "zero quaternions in a log", "zero quaternion target", "unreachable point", "euler without seq",
         "angle of 1e308 degrees", "duration past one move", "empty recording name", "a device as a log",
         "bad config key", "usage", "bad speed", "window past the end", "report that cannot be written",
         "report that is a folder", "record under a file", "plot that cannot be written", "report that is not a png",
         "plot without a suffix"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_exits_2_with_one_line_and_sends_nothing(case, tmp_path, shared_logs, emulated, capsys):
    argv, needle = bad_inputs(tmp_path, shared_logs)[case]
    code, out, err = _run(capsys, ["--port", emulated.port] + argv)
    assert code == 2, (case, out, err)
    line = _one_line_error(err)
    assert line.startswith("gimbal") and needle in line, line
    assert emulated.emulator.packets_served == 0           # not even a ping
    assert _untouched(emulated)


def test_a_quaternion_of_huge_components_is_its_unit_quaternion(tmp_path, capsys):
    # (1e308 squared overflowed: the target became a zero quaternion, then an internal error)
    huge, unit = tmp_path / "huge.csv", tmp_path / "unit.csv"
    code, out, err = _run(capsys, ["plan", "--quat", "1", "0", "0", "1e308", "--out", str(huge)])
    assert code == 0 and "warn" not in err.lower(), err  # (nor numpy's overflow warning on the way)
    assert _run(capsys, ["plan", "--quat", "0", "0", "0", "1", "--out", str(unit)])[0] == 0
    assert huge.read_text() == unit.read_text()


def test_bad_input_under_json_ends_with_a_json_line(tmp_path, emulated, capsys):
    code, out, err = _run(capsys, ["--port", emulated.port, "--json", "point", "--quat", "0", "0", "0", "0"])
    assert code == 2
    last = json.loads(out.strip().splitlines()[-1])
    assert last["exit_reason"] == "bad_input" and "--quat" in last["error"]
    assert emulated.emulator.packets_served == 0


def test_servo_absent_from_the_bus_is_a_fault_and_moves_nothing(emulated, capsys):
    emulated.emulator.silence(2)
    code, out, err = _run(capsys, ["--port", emulated.port, "point", "--hpr", "30", "10", "0"])
    assert code == 1
    line = _one_line_error(err)
    assert "servo 2" in line and "roll" in line
    assert _untouched(emulated)


def test_model_mismatch_is_bad_input(tmp_path, emulated, capsys):
    cfg = open(CAMERA).read().replace('servo_id = 3\nservo_model = "XM430-W350"', 'servo_id = 3\nservo_model = "XL430-W250"')
    path = _write(tmp_path, "xl.toml", cfg.replace('model = "models/', f'model = "{ROOT}/models/'))
    code, out, err = _run(capsys, ["--config", path, "--port", emulated.port, "point", "--hpr", "30", "0", "0"])
    assert code == 2
    assert "servo 3" in _one_line_error(err) and "XL430-W250" in err
    assert _untouched(emulated)


def test_point_on_the_emulated_bus_with_json(emulated, capsys, tmp_path):
    rec = tmp_path / "point.csv"
    code, out, err = _run(capsys, ["--port", emulated.port, "--json", "point", "--look-at", "1", "1", "-1",
                                   "--duration", "1.5", "--record", str(rec)])
    assert code == 0, err
    s = json.loads(out.strip().splitlines()[-1])
    for key in ("samples", "duration_s", "rms_error_deg", "p99_error_deg", "max_error_deg", "pointing_rms_error_deg",
                "min_singularity_margin_deg", "limit_violations", "max_velocity_fraction",
                "max_acceleration_fraction", "late_ticks", "dropped_samples", "exit_reason"):
        assert key in s
    assert s["exit_reason"] == "done" and s["limit_violations"] == 0
    assert s["duration_s"] == pytest.approx(1.5 + POINT_SETTLE_S, abs=0.06)  # the move, then holding to settle
    assert s["final_error_deg"] < 0.2
    assert len(read_recording(rec)["t_s"]) == s["ticks"]
    assert all(s.torque_enabled for s in emulated.servos)


def test_duration_shorter_than_the_limits_allow_is_refused(emulated, capsys):
    code, out, err = _run(capsys, ["--port", emulated.port, "point", "--euler", "170", "0", "0", "--seq", "ZYX", "--duration", "0.1"])
    assert code == 2 and "too short" in _one_line_error(err)
    # it pinged and read positions, but wrote no goal and left torque off
    assert _untouched(emulated)


def test_status_scan_torque_home(emulated, capsys):
    code, out, _ = _run(capsys, ["--port", emulated.port, "--json", "scan"])
    assert code == 0
    assert [r["id"] for r in json.loads(out.splitlines()[-1])["servos"]] == [1, 2, 3]
    code, out, _ = _run(capsys, ["--port", emulated.port, "--json", "torque", "on"])
    assert code == 0 and all(s.torque_enabled for s in emulated.servos)
    code, out, _ = _run(capsys, ["--port", emulated.port, "--json", "status"])
    rows = json.loads(out.splitlines()[-1])["servos"]
    assert [r["model"] for r in rows] == ["XM430-W350"] * 3 and all(r["torque"] for r in rows)
    assert all(r["errors"] == [] for r in rows)
    code, out, _ = _run(capsys, ["--port", emulated.port, "--json", "home"])
    assert code == 0 and json.loads(out.splitlines()[-1])["exit_reason"] == "done"
    code, out, _ = _run(capsys, ["--port", emulated.port, "torque", "off"])
    assert code == 0 and not any(s.torque_enabled for s in emulated.servos)


def test_plan_writes_a_trajectory_csv_and_plot_without_a_bus(tmp_path, capsys):
    out_csv, plot = tmp_path / "t.csv", tmp_path / "t.png"
    code, out, err = _run(capsys, ["--port", "/dev/null-not-a-port", "--json", "plan", "--hpr", "90", "60", "0",
                                   "--out", str(out_csv), "--plot", str(plot)])
    assert code == 0, err
    s = json.loads(out.splitlines()[-1])
    assert s["limit_violations"] == 0 and s["max_velocity_fraction"] <= 1.0 + 1e-3
    data = np.loadtxt(out_csv, delimiter=",", skiprows=1)
    header = out_csv.read_text().splitlines()[0]
    assert header.startswith("t_s,yaw_rad")
    assert data.shape[1] == 10 and np.all(np.diff(data[:, 0]) > 0)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_of_a_log_starts_from_the_joint_angles_of_from(shared_logs, tmp_path, capsys):
    # (--from once shared its name with the log's --start: with --log it was an internal error)
    log = str(shared_logs / "px4" / "pyulog_sample_log_small.ulg")
    out_csv = tmp_path / "from.csv"
    code, out, err = _run(capsys, ["plan", "--log", log, "--end", "2", "--from", "30", "10", "5", "--out", str(out_csv)])
    assert code == 0, err
    first = np.loadtxt(out_csv, delimiter=",", skiprows=1)[0]
    assert np.degrees(first[1:4]) == pytest.approx([30, 10, 5], abs=1e-6)  # (the CSV keeps 9 digits)
    assert np.all(first[4:10] == 0)                          # from rest
    code, out, err = _run(capsys, ["plan", "--hpr", "10", "0", "0", "--start", "3", "--end", "4"])
    assert code == 2 and _one_line_error(err) == "gimbal: plan: --start, --end apply to --log only (a target is planned from --from)"


def test_a_log_cut_off_while_written_plays_up_to_its_cut_with_allow_truncated(shared_logs, tmp_path, capsys):
    ulog = (shared_logs / "px4" / "pyulog_sample_log_small.ulg").read_bytes()
    cut = _write(tmp_path, "crash.ulg", ulog[: len(ulog) // 2])
    code, out, err = _run(capsys, ["plan", "--log", cut, "--end", "1"])
    assert code == 2 and "--allow-truncated" in _one_line_error(err)
    code, out, err = _run(capsys, ["--json", "plan", "--log", cut, "--end", "1", "--allow-truncated"])
    assert code == 0 and json.loads(out.splitlines()[-1])["samples"] > 100, err
    code, out, err = _run(capsys, ["validate", "--dry-run", "--jobs", "1", "--end", "1", "--allow-truncated", cut])
    assert code == 0 and "1 passed" in out, (out, err)


def test_a_report_that_cannot_be_written_after_the_run_keeps_its_figures(tmp_path, emulated, capsys):
    # (a full disk once ended the run's figures in an internal error, after the rig had moved)
    full = tmp_path / "full.png"
    full.symlink_to("/dev/full")
    code, out, err = _run(capsys, ["--port", emulated.port, "--json", "point", "--hpr", "10", "0", "0",
                                   "--report", str(full)])
    assert code == 1 and _one_line_error(err) == f"gimbal: --report {full}: cannot write it (No space left on device)"
    figures = json.loads(out.splitlines()[-1])
    assert figures["exit_reason"] == "done" and figures["samples"] > 10 and "report" not in figures
    assert figures["not_written"] == [f"--report {full}: cannot write it (No space left on device)"]
    # a recording that fails at its first write is refused naming --record, before any goal
    # (it said only "[Errno 28] No space left on device")
    rec = tmp_path / "full.csv"
    rec.symlink_to("/dev/full")
    goals = [s.get("Goal Position") for s in emulated.servos]
    code, out, err = _run(capsys, ["--port", emulated.port, "point", "--hpr", "40", "0", "0", "--record", str(rec)])
    assert code == 2 and _one_line_error(err) == f"gimbal: --record {rec}: cannot write it (No space left on device)"
    assert [s.get("Goal Position") for s in emulated.servos] == goals          # no goal sent


def test_output_to_a_closed_pipe_is_quiet_and_to_a_full_disk_one_line(tmp_path, shared_logs):
    # (both were an internal error with a traceback: `gimbal ... | head -1`, `> /dev/full`)
    gimbal = _console_script()
    r, w = os.pipe()
    os.close(r)
    try:
        done = subprocess.run([gimbal, "plan", "--hpr", "10", "0", "0"], stdout=w, stderr=subprocess.PIPE, text=True,
                              timeout=120, cwd=ROOT)
    finally:
        os.close(w)
    assert done.returncode == 141 and done.stderr == "", done.stderr
    # validate to a closed pipe runs on and writes its files (it stopped at its first case line)
    r, w = os.pipe()
    os.close(r)
    junit, summary = tmp_path / "v.xml", tmp_path / "v.md"
    try:
        done = subprocess.run([gimbal, "validate", "--dry-run", "--jobs", "1", "--end", "0.5", "--junit", str(junit),
                               "--summary", str(summary), str(shared_logs / "px4")],
                              stdout=w, stderr=subprocess.PIPE, text=True, timeout=300, cwd=ROOT)
    finally:
        os.close(w)
    assert done.returncode == 141 and done.stderr == "", done.stderr
    assert junit.read_text().count("<testcase") == 2 and summary.exists()
    with open("/dev/full", "w") as full:
        done = subprocess.run([gimbal, "--json", "plan", "--hpr", "10", "0", "0"], stdout=full, stderr=subprocess.PIPE,
                              text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 1 and done.stderr == "gimbal: cannot write standard output (No space left on device)\n"


def test_sigterm_while_planning_ends_the_command_in_one_line(shared_logs, capsys):
    # (SIGTERM before a run once killed the command outright: exit 143, no JSON line)
    import signal
    import threading

    log = str(shared_logs / "csv" / "broad_01_slow_rotation.csv")
    before = signal.getsignal(signal.SIGTERM)
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:   # a slow-motion plan of a 200 s log: many seconds of planning
        code, out, err = _run(capsys, ["--json", "plan", "--log", log, "--speed", "0.1"])
    finally:
        timer.cancel()
    assert code == 130 and _one_line_error(err) == "gimbal: interrupted (Ctrl-C or SIGTERM)"
    assert json.loads(out.splitlines()[-1])["exit_reason"] == "interrupted"
    assert signal.getsignal(signal.SIGTERM) is before           # put back


def test_dry_run_replay_plans_and_moves_nothing(shared_logs, emulated, capsys, tmp_path):
    png = tmp_path / "plan.png"
    code, out, err = _run(capsys, ["--port", emulated.port, "--json", "replay",
                                   str(shared_logs / "px4" / "pyulog_sample_log_small.ulg"), "--dry-run",
                                   "--report", str(png)])
    assert code == 0, err
    s = json.loads(out.splitlines()[-1])
    assert s["exit_reason"] == "dry-run" and s["samples"] > 100
    assert emulated.emulator.packets_served == 0
    assert png.exists()


def test_console_script_subprocess_with_the_emulator_process(tmp_path):
    """The installed `gimbal` script, and the emulator as another program (python -m sim.emulator)."""
    gimbal = _console_script()
    emu = subprocess.Popen([sys.executable, "-m", "sim.emulator", "--config", CAMERA], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = emu.stdout.readline().strip()
        assert port.startswith("/dev/")
        done = subprocess.run([gimbal, "--port", port, "--json", "point", "--euler", "45", "0", "20", "--seq", "ZYX"],
                              capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        s = json.loads(done.stdout.strip().splitlines()[-1])
        assert s["exit_reason"] == "done" and s["final_error_deg"] < 0.5
        bad = subprocess.run([gimbal, "--port", port, "point", "--euler", "0", "0", "80", "--seq", "ZYX"],
                             capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "roll" in bad.stderr
    finally:
        emu.terminate()
        emu.wait(timeout=10)


def test_sim_command_serves_the_rig_to_any_dynamixel_program(tmp_path, sdk_port):
    """`gimbal sim` prints the pty first and serves the config's servos until Ctrl-C; here the
    raw dynamixel-sdk is the other program."""
    import signal

    from dynamixel_sdk import COMM_SUCCESS, PacketHandler

    gimbal = _console_script()
    proc = subprocess.Popen([gimbal, "--config", CAMERA, "sim", "--physics", "ideal"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port_name = proc.stdout.readline().strip()
        assert port_name.startswith("/dev/"), proc.stderr.read() if proc.poll() is not None else port_name
        port = sdk_port(port_name)
        assert port.openPort() and port.setBaudRate(1_000_000)
        ph = PacketHandler(2.0)
        try:
            for dxl_id in (1, 2, 3):
                model, result, error = ph.ping(port, dxl_id)
                assert result == COMM_SUCCESS and error == 0
                assert model == 1020  # XM430-W350, as the config says
            with port.briefly():
                _, result, _ = ph.ping(port, 4)
            assert result != COMM_SUCCESS  # nobody else on the bus
        finally:
            port.closePort()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 130                # stopped by Ctrl-C, as serve and view are
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sim_and_view_under_json_end_with_a_line_saying_how_they_ended(tmp_path, capsys):
    # (their last line said "serving", and view's was viser's "(viser) Server stopped")
    import signal

    rec = tmp_path / "p.csv"
    assert main(["--port", "sim", "--clock", "virtual", "point", "--hpr", "10", "0", "0", "--record", str(rec)]) == 0
    gimbal = _console_script()
    for argv in (["sim", "--physics", "ideal"], ["view", str(rec), "--web", "127.0.0.1:0"]):
        proc = subprocess.Popen([gimbal, "--config", CAMERA, "--json", *argv], cwd=tmp_path, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            first = json.loads(proc.stdout.readline())
            assert first["exit_reason"] == "serving", first
            proc.send_signal(signal.SIGINT)
            rest, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 130, (argv, err)
        lines = rest.splitlines()
        assert len(lines) == 1 and json.loads(lines[0])["exit_reason"] == "interrupted", (argv, rest)


@pytest.mark.parametrize("argv", [
    ["point", "--hpr", "30", "-20", "0", "--json", "--port", "PORT"],
    ["point", "--json", "--port", "PORT", "--hpr", "30", "-20", "0"],
    ["--json", "--port", "PORT", "point", "--hpr", "30", "-20", "0"],
])
def test_global_options_before_or_after_the_command(emulated, capsys, argv):
    code, out, err = _run(capsys, [emulated.port if a == "PORT" else a for a in argv])
    assert code == 0, err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["exit_reason"] == "done" and s["final_error_deg"] < 0.3


def test_config_and_port_after_the_command(emulated, capsys, tmp_path):
    code, out, err = _run(capsys, ["status", "--config", CAMERA, "--port", emulated.port, "--json"])
    assert code == 0, err
    rows = json.loads(out.strip().splitlines()[-1])["servos"]
    assert [r["id"] for r in rows] == [1, 2, 3]
    # the same option after the command wins over the one before it, as POSIX tools do
    code, out, err = _run(capsys, ["--port", "/dev/nonexistent-gimbal", "scan", "--port", emulated.port])
    assert code == 0, err


def test_usage_error_under_json_after_the_command_ends_with_a_json_line(emulated, capsys):
    code, out, err = _run(capsys, ["point", "--quat", "1", "0", "--json"])
    assert code == 2
    last = json.loads(out.strip().splitlines()[-1])
    assert last["exit_reason"] == "bad_input" and "--quat" in last["error"]


def test_joint_resting_outside_its_limits_is_a_fault_naming_it(emulated, capsys):
    roll = emulated.servos[1]                 # roll: +-45 deg around tick 2048
    roll.report(0.0, 2048 + 60 / 360 * 4096, 0.0, 0.0, 0.0)   # pushed by hand to 60 deg
    code, out, err = _run(capsys, ["--port", emulated.port, "point", "--hpr", "10", "0", "0"])
    assert code == 1
    line = _one_line_error(err)
    assert "'roll'" in line and "outside its limits" in line and "by hand" in line
    assert _untouched(emulated)


def test_library_errors_map_to_the_commands_two_failures():
    from controller.cli.output import BadInput, Fault
    from controller.cli.runs import as_command_error
    from controller.dynamixel import BusTimeout, ModelMismatch
    from controller.rig import GoalOutsideLimits, RigError, ServoMissing
    from controller.session import SessionError

    cases = [(GoalOutsideLimits("joint 'yaw': goal 400 deg"), BadInput, "planned trajectory refused"),
             (SessionError("--port sim: no simulator"), BadInput, "no simulator"),
             (ModelMismatch(3, "expected XM430-W350"), BadInput, "servo 3"),
             (ServoMissing(2, "roll", "/dev/ttyUSB0", "no status packet"), Fault, "servo 2"),
             (RigError("configuring the servos: bus down"), Fault, "configuring"),
             (BusTimeout(1, "read: no status packet"), Fault, "/dev/ttyUSB0: servo 1"),
             (OSError("out.csv: read-only file system"), BadInput, "read-only")]
    for exc, kind, needle in cases:
        mapped = as_command_error(exc, "/dev/ttyUSB0")
        assert isinstance(mapped, kind) and needle in str(mapped), (exc, mapped)
    assert as_command_error(KeyError("x"), "port") is None   # not ours: a bug, not a user error
    # a servo that does not answer is a timeout under --json, as a silent servo mid-run is (not "fault")
    assert as_command_error(cases[3][0], "/dev/ttyUSB0").reason == "timeout"


def test_joint_resting_against_its_stop_starts_from_the_limit(emulated, capsys):
    roll = emulated.servos[1]                 # an unpowered roll joint fallen onto its +45 deg stop
    roll.report(0.0, 2048 + 45.4 / 360 * 4096, 0.0, 0.0, 0.0)
    code, out, err = _run(capsys, ["--port", emulated.port, "--json", "point", "--hpr", "10", "0", "0"])
    assert code == 0, err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["exit_reason"] == "done" and s["final_error_deg"] < 0.3


def test_an_internal_error_is_one_line_not_a_traceback(capsys, monkeypatch):
    """A bug of ours cannot be produced on purpose by the real commands, so the safety net is tested
    by making one command raise what a bug would."""
    import controller.cli.motion as motion

    def broken(args, cfg, out):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(motion, "cmd_plan", broken)
    code, out, err = _run(capsys, ["--json", "plan", "--hpr", "10", "0", "0"])
    assert code == 1 and "Traceback" not in err
    line = _one_line_error(err)
    assert "internal error: ZeroDivisionError" in line and "GIMBAL_DEBUG" in line
    assert json.loads(out.strip().splitlines()[-1])["exit_reason"] == "internal_error"
    monkeypatch.setenv("GIMBAL_DEBUG", "1")
    with pytest.raises(ZeroDivisionError):
        main(["plan", "--hpr", "10", "0", "0"])
