"""The `gimbal validate` command line: --config repeated (a rig each) beside the global --config,
bad usage as a one-line error with exit 2 before anything runs, and the discovery of logs in
files and folders. Dry runs (plans only) keep these fast."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.logs import EXTENSIONS
from controller.rotation import quat_from_euler
from controller.validate import AUTO_SPEED, ValidateError, find_logs, make_cases

from .conftest import ATTITUDE, CAMERA, last_json, run_cli


def _csv(path, t, euler_deg):
    q = quat_from_euler(np.radians(euler_deg), "ZYX")
    np.savetxt(path, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    return path


def _rigs(data: dict) -> list[str]:
    return sorted({r["rig"] for r in data["results"]})


def test_repeated_config_is_a_rig_each_and_the_global_config_still_works(short_logs):
    log = short_logs[0]
    both = last_json(run_cli(["validate", "--dry-run", "--jobs", "1", "--config", CAMERA, "--config", ATTITUDE,
                              "--json", log])[1])
    assert _rigs(both) == ["attitude-rig", "camera-gimbal"] and both["cases"] == 2
    # the global option before the command name: the one rig
    code, out, err = run_cli(["--config", ATTITUDE, "validate", "--dry-run", "--jobs", "1", "--json", log])
    assert code == 0, err
    assert _rigs(last_json(out)) == ["attitude-rig"]
    # neither: the default config
    assert _rigs(last_json(run_cli(["validate", "--dry-run", "--jobs", "1", "--json", log])[1])) == ["camera-gimbal"]
    # the same config twice is one rig
    assert last_json(run_cli(["validate", "--dry-run", "--jobs", "1", "--config", CAMERA, "--config", CAMERA,
                              "--json", log])[1])["cases"] == 1
    # and every other command keeps its global --config, before or after the command name
    after = last_json(run_cli(["replay", "--config", ATTITUDE, "--dry-run", "--json", log, "--end", "1"])[1])
    before = last_json(run_cli(["--config", ATTITUDE, "replay", "--dry-run", "--json", log, "--end", "1"])[1])
    camera = last_json(run_cli(["replay", "--dry-run", "--json", log, "--end", "1"])[1])
    assert after == before != camera
    validated = last_json(run_cli(["validate", "--config", ATTITUDE, "--dry-run", "--jobs", "1", "--end", "1",
                                   "--json", log])[1])
    assert validated["results"][0]["figures"] == after
    # more --jobs than cases start no more workers than cases: one case runs in this process
    code, out, _ = run_cli(["validate", "--config", ATTITUDE, "--dry-run", "--jobs", "3", "--end", "1", log])
    assert code == 0 and "on this process" in out, out


@pytest.mark.parametrize("extra, message", [
    (["--jobs", "2", "--scheduler", "local"], "not allowed with argument"),
    (["--jobs", "0"], "--jobs"),
    (["--jobs", "99999"], "local worker processes here"),          # (it once hung, starting them)
    (["--port", "/dev/ttyUSB0"], "simulated rig only"),
    (["--clock", "wall"], "invalid choice"),
    (["--speed", "-1"], "--speed"),
    (["--max-rms", "-0.5"], "--max-rms"),
    (["--max-p99", "nan"], "--max-p99"),
    (["--case-timeout", "0"], "--case-timeout"),
    (["--start", "3", "--end", "2"], "need start < end"),
    (["--config", "nope.toml"], "nope.toml"),
    (["--scheduler", "not-an-address"], "tcp://HOST:PORT"),
    # files written after the cases are tried before them (a failed write once lost every case's figures)
    (["--junit", "/proc/gimbal-validate.xml"], "--junit /proc/gimbal-validate.xml: cannot write it"),
    (["--summary", "/proc/gimbal-validate.md"], "--summary /proc/gimbal-validate.md: cannot write it"),
])
def test_bad_usage_is_one_line_and_exit_2(short_logs, tmp_path, extra, message):
    junit = tmp_path / "v.xml"
    code, out, err = run_cli(["validate", "--dry-run", "--junit", junit, *extra, short_logs[0]])
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err and not junit.exists()


def test_paths_that_do_not_exist_or_hold_no_log_are_bad_usage(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.md").write_text("# not a log\n")
    (tmp_path / "loop.ulg").symlink_to(tmp_path / "loop.ulg")
    for path, message in ((tmp_path / "missing", "no such file or folder"), (tmp_path / "empty", "no logs found"),
                          (tmp_path / "loop.ulg", "Too many levels of symbolic links")):
        code, _, err = run_cli(["validate", "--dry-run", path])
        assert code == 2 and message in err and str(path) in err, err


def test_folders_are_searched_for_every_format_replay_reads(shared_logs, tmp_path):
    found = find_logs([shared_logs])
    names = [label for _, label in found]
    assert len(names) == len(set(names)) == len(list(p for p in shared_logs.rglob("*") if p.is_file()))
    assert {p.suffix.lower() for p, _ in found} <= set(EXTENSIONS)
    # hidden files, notes and the run's own output folder are skipped; a log without a known name
    # but with the first bytes of a ULog is found; a file named on the command line is always a case
    ulog = (shared_logs / "px4" / "pyulog_sample_log_small.ulg").read_bytes()
    (tmp_path / "logs" / "a").mkdir(parents=True)
    (tmp_path / "logs" / "b").mkdir()
    (tmp_path / "logs" / "a" / "flight.ulg").write_bytes(ulog)
    (tmp_path / "logs" / "b" / "flight.ulg").write_bytes(ulog)
    (tmp_path / "logs" / "b" / "flight_without_suffix").write_bytes(ulog)
    # a folder with an .mcap recording in it is no ROS 2 bag (that needs its metadata.yaml): once
    # taken for one, its other logs were never run
    (tmp_path / "logs" / "c").mkdir()
    (tmp_path / "logs" / "c" / "flight.ulg").write_bytes(ulog)
    (tmp_path / "logs" / "c" / "point.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 100)
    (tmp_path / "logs" / ".hidden.ulg").write_bytes(ulog)
    (tmp_path / "logs" / "README.md").write_text("notes\n")
    (tmp_path / "logs" / "out").mkdir()
    (tmp_path / "logs" / "out" / "old.csv").write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n1,1,0,0,0\n")
    (tmp_path / "picture.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 100)
    found = find_logs([tmp_path / "logs", tmp_path / "picture.png"], skip=[tmp_path / "logs" / "out"])
    assert [label for _, label in found] == ["a/flight.ulg", "b/flight.ulg", "flight_without_suffix", "c/flight.ulg",
                                             "point.mcap", "picture.png"]


def test_cases_cross_every_log_with_every_rig(short_logs):
    cases = make_cases(short_logs, [CAMERA, ATTITUDE])
    assert [(c.log.name, c.rig_label) for c in cases] == [
        (log.name, rig) for log in short_logs for rig in ("camera-gimbal", "attitude-rig")]
    assert len({c.id for c in cases}) == len(cases)
    with pytest.raises(ValidateError, match="config"):
        make_cases(short_logs, [short_logs[0]])                 # a log is not a config


def test_a_scheduler_that_does_not_answer_is_bad_usage(short_logs):
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        code, _, err = run_cli(["validate", "--dry-run", "--scheduler", "tcp://127.0.0.1:9", short_logs[0]])
    assert code == 2 and "cannot connect to a Dask scheduler" in err and "tcp://127.0.0.1:9" in err, err


def test_speed_auto_plays_each_case_at_its_max_exact_speed_as_replay_does(tmp_path):
    # a 5 s heading swing at ~600 deg/s (beyond the attitude rig's 250 deg/s) and a log rolled
    # 70 deg (past the camera gimbal's 45 deg stop at any speed) on the camera gimbal
    t = np.arange(0.0, 5.0, 0.005)
    env = np.sin(np.pi * t / 5.0) ** 2
    swing = _csv(tmp_path / "swing.csv", t, np.stack((60.0 * env * np.sin(2 * np.pi * 1.6 * t), 10 * env, 0 * t), 1))
    rolled = _csv(tmp_path / "rolled.csv", t, np.stack((10 * t, 0 * t, np.full_like(t, 70.0)), 1))
    code, out, err = run_cli(["--config", ATTITUDE, "--json", "replay", swing, "--dry-run", "--speed", AUTO_SPEED])
    assert code == 0, err
    alone = last_json(out)
    code, out, err = run_cli(["validate", "--dry-run", "--jobs", "1", "--config", ATTITUDE, "--speed", AUTO_SPEED,
                              "--json", swing])
    assert code == 0, err
    got = last_json(out)["results"][0]
    assert got["status"] == "pass", got
    assert 0.1 < got["figures"]["max_exact_speed"] < 1.0
    assert got["figures"]["max_exact_speed"] == pytest.approx(alone["max_exact_speed"])
    assert got["figures"]["speed"] == pytest.approx(alone["speed"]) and got["figures"]["max_error_deg"] <= 0.05
    # a case no speed follows exactly is that case's one-line error, the others still run
    code, out, err = run_cli(["validate", "--dry-run", "--jobs", "1", "--config", CAMERA, "--speed", AUTO_SPEED,
                              "--json", rolled, swing])
    res = {Path(r["log_path"]).name: r for r in last_json(out)["results"]}
    assert res["rolled.csv"]["status"] == "error" and "--speed auto" in res["rolled.csv"]["error"]
    assert "\n" not in res["rolled.csv"]["error"]
    assert res["swing.csv"]["status"] in ("pass", "fail") and res["swing.csv"]["figures"]["max_exact_speed"] > 0
