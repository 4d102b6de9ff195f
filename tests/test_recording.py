"""Recordings: the same virtual-clock replay recorded as CSV and as MCAP holds the same ticks; the
MCAP is what Foxglove expects (its schemas, JSON messages that validate, a frame tree whose links
compose to the measured attitude, the run's figures at the end); a crash keeps what was flushed."""
from __future__ import annotations

import io
import json
import math
import os
from contextlib import redirect_stdout

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from controller.cli import main
from controller.config import load_rig
from controller.recording import (McapRecorder, RecordingError, read_mcap_recording, read_recording,
                                  recording_columns)
from controller.rotation import quat_from_euler, quat_multiply

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")


def _log(tmp_path):
    """A 2 s attitude log (CSV): pan 60 deg while tilting down 30 deg and rolling 10 deg."""
    t = np.linspace(0.0, 2.0, 101)
    u = (t / 2.0) ** 2 * (3 - 2 * t / 2.0)
    q = quat_from_euler(np.column_stack((60 * u, 30 * u, 10 * u)), "ZYX", degrees=True)
    path = tmp_path / "log.csv"
    np.savetxt(path, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same replay twice on the virtual clock: once to CSV, once to MCAP."""
    tmp = tmp_path_factory.mktemp("rec")
    log = _log(tmp)
    figures = {}
    for suffix in ("csv", "mcap"):
        path = tmp / f"run.{suffix}"
        buf = io.StringIO()
        with redirect_stdout(buf):
            code = main(["--config", CAMERA, "--clock", "virtual", "--json", "replay", str(log),
                         "--yaw-origin", "absolute", "--record", str(path)])
        assert code == 0, buf.getvalue()
        figures[suffix] = json.loads(buf.getvalue().strip().splitlines()[-1])
    return tmp / "run.csv", tmp / "run.mcap", figures


def test_mcap_and_csv_of_the_same_run_hold_the_same_ticks(runs):
    csv_path, mcap_path, _ = runs
    a, b = read_recording(csv_path), read_recording(mcap_path)
    assert list(a) == list(b) == recording_columns(load_rig(CAMERA).joint_names)
    assert len(a["t_s"]) == len(b["t_s"]) > 300
    for column in a:
        if column in ("phase", "departure"):
            assert list(a[column]) == list(b[column]), column
        else:   # the CSV keeps 6 decimals (9 for quaternions)
            np.testing.assert_allclose(b[column], a[column], atol=2e-6, rtol=0, equal_nan=True, err_msg=column)
    assert set(a["phase"]) <= {"lead-in", "replay", "stop"} and "replay" in set(a["phase"])


def test_mcap_uses_foxglove_schemas_and_every_message_validates(runs):
    _, mcap_path, _ = runs
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        topics = {c.topic: schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics["/tf/payload"] == topics["/tf/payload_target"] == "foxglove.FrameTransform"
        assert topics["/tf/yaw_link"] == topics["/tf/roll_link"] == topics["/tf/pitch_link"] == "foxglove.FrameTransform"
        assert topics["/joint_states"] == "gimbal.JointStates"
        validators = {s.id: jsonschema.Draft202012Validator(json.loads(s.data)) for s in schemas.values()}
        assert all(s.encoding == "jsonschema" for s in schemas.values())
        counts = summary.statistics.channel_message_counts
        ticks = len(read_recording(mcap_path)["t_s"])
        for c in summary.channels.values():
            assert c.message_encoding == "json"
            assert counts[c.id] == (1 if c.topic == "/run/figures" else ticks), c.topic
        last_time = -1
        for schema, channel, message in reader.iter_messages():
            validators[schema.id].validate(json.loads(message.data))
            assert message.log_time >= last_time and message.publish_time == message.log_time
            last_time = message.log_time


def test_mcap_link_frames_compose_to_the_measured_attitude(runs):
    """What Foxglove's frame tree shows: base -> yaw_link -> roll_link -> pitch_link (x the mount)
    is the payload's measured attitude, /tf/payload."""
    _, mcap_path, _ = runs
    cfg = load_rig(CAMERA)
    by_tick: dict[int, dict] = {}
    with open(mcap_path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/tf/yaw_link", "/tf/roll_link",
                                                                          "/tf/pitch_link", "/tf/payload"]):
            d = json.loads(message.data)
            r = d["rotation"]
            by_tick.setdefault(message.sequence, {})[d["child_frame_id"]] = (d["parent_frame_id"],
                                                                              [r["w"], r["x"], r["y"], r["z"]])
    rng = np.random.default_rng(3)
    for k in rng.choice(sorted(by_tick), 40, replace=False):
        frames = by_tick[k]
        assert frames["yaw_link"][0] == "base" and frames["roll_link"][0] == "yaw_link"
        assert frames["pitch_link"][0] == "roll_link" and frames["payload"][0] == "base"
        chain = quat_multiply(quat_multiply(frames["yaw_link"][1], frames["roll_link"][1]), frames["pitch_link"][1])
        chain = quat_multiply(chain, cfg.mount)
        assert abs(abs(float(np.dot(chain, frames["payload"][1]))) - 1.0) < 1e-9


def test_mcap_ends_with_the_figures_the_run_printed(runs):
    _, mcap_path, figures = runs
    _, recorded = read_mcap_recording(mcap_path, figures=True)
    printed = {k: v for k, v in figures["mcap"].items() if k != "recording"}
    assert recorded == json.loads(json.dumps(printed))
    with open(mcap_path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["rig"]["joints"] == "yaw,roll,pitch" and meta["rig"]["rig"] == "camera-gimbal"
    assert float(meta["figures"]["rms_error_deg"]) == pytest.approx(printed["rms_error_deg"])


def _tick(rec, k):
    rec.write(t=k * 0.005, phase="run", late=False, cmd_theta=[0.1, 0.2, math.nan], meas_theta=np.ones(3) * 0.1,
              meas_velocity=np.zeros(3), current_ma=[1.0, 2.0, 3.0], hw_error=[0, 0, 32],
              target_q=[1, 0, 0, 0], meas_q=[1, 0, 0, 0], error_rad=0.01, pointing_error_rad=math.nan,
              margin_rad=1.0)


def test_an_mcap_cut_short_by_a_crash_keeps_what_was_flushed(tmp_path):
    path = tmp_path / "crash.mcap"
    rec = McapRecorder(path, ("a", "b", "c"), flush_interval_s=1e-9)
    for k in range(5):
        _tick(rec, k)
    # never closed: no summary, no footer, as after a crash
    data = read_recording(path)
    assert len(data["t_s"]) == 5
    np.testing.assert_allclose(data["t_s"], np.arange(5) * 0.005, atol=1e-12)
    assert math.isnan(data["cmd_c_deg"][0]) and data["cmd_b_deg"][0] == pytest.approx(math.degrees(0.2))
    assert math.isnan(data["pointing_error_deg"][0]) and data["c_hw_error"][0] == 32
    rec.close()
    rec.close()
    assert len(read_recording(path)["t_s"]) == 5


def test_a_record_path_of_another_format_is_bad_input(tmp_path, capsys):
    code = main(["--config", CAMERA, "--clock", "virtual", "point", "--hpr", "10", "0", "0",
                 "--record", str(tmp_path / "run.bag")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and ".csv or .mcap" in err
    assert not (tmp_path / "run.bag").exists()


@pytest.mark.parametrize("content", [b"", b"not,a\n1,2\n", b"\x89MCAP0\r\nbroken", bytes(range(256))])
def test_reading_something_that_is_not_a_recording_names_the_file(tmp_path, content):
    path = tmp_path / "x.rec"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match="x.rec"):
        read_recording(path)
