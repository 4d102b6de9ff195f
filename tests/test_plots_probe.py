"""Report and plan figures in the cases users meet at the edges: a run of one tick or none, a
departure one sample long, many departures close together, a plan that is exact or already done,
and the human figures of a departure shorter than 0.1 s. Each figure is taken as `gimbal` saves it."""
from __future__ import annotations

import json
import os
import warnings

import numpy as np
import pytest

from controller.cli import main
from controller.config import load_rig
from controller.figures import departure_lines, human_summary
from controller.plots import write_report
from controller.stream import StreamResult
from sim.sensor_logs import sensor_log, write_csv

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")
SIM = ["--config", CAMERA, "--port", "sim", "--clock", "virtual"]


@pytest.fixture
def saved_figures(monkeypatch):
    """Every matplotlib Figure saved while the test runs, in order (the figure itself, not its PNG)."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    from matplotlib.figure import Figure

    figures = []
    original = Figure.savefig

    def savefig(self, *args, **kwargs):
        figures.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return figures


def _json(out: str) -> dict:
    def refuse(constant):
        raise ValueError(f"--json holds {constant}, which strict JSON parsers refuse")
    return json.loads(out.strip().splitlines()[-1], parse_constant=refuse)


def _one_tick_result(departure: str = "") -> StreamResult:
    cfg = load_rig(CAMERA)
    theta = np.zeros((1, 3))
    q = cfg.gimbal.forward(theta)
    return StreamResult(t=np.zeros(1), phase=np.array(["point"], dtype=object), cmd_theta=theta, meas_theta=theta,
                        target_q=q, meas_q=q, error=np.zeros(1), pointing_error=np.zeros(1), margin=np.ones(1),
                        late=np.zeros(1, bool), departure=np.array([departure], dtype=object), ticks=1)


def test_a_run_stopped_after_one_tick_reports_that_tick(tmp_path, capsys, saved_figures):
    # the port is lost right after the first tick: the run's one tick is in its figures and report
    report = tmp_path / "one.png"
    code = main([*SIM, "--json", "--sim-fault", "unplug@0.001", "point", "--hpr", "30", "-20", "0",
                 "--report", str(report)])
    out, err = capsys.readouterr()
    figures = _json(out)
    assert code == 1 and figures["samples"] == 1 and figures["report"] == str(report)
    assert report.stat().st_size > 0
    assert "Warning" not in err
    fig = saved_figures[-1]
    drawn = [line for ax in fig.axes for line in ax.get_lines() if len(line.get_xdata()) == 1]
    assert len(drawn) >= 10                    # attitude, joints, errors, margin: one sample each
    for line in drawn:                         # a line through one point draws nothing: a marker shows it
        assert line.get_marker() not in (None, "", "None", " "), line.get_label()
    low, high = fig.axes[0].get_ylim()
    assert high - low >= 0.5                   # a held attitude, not its numerical noise on a 1e-14° scale
    assert fig.get_suptitle().endswith("1 tick)")


def test_an_empty_run_report_warns_nothing(tmp_path):
    cfg = load_rig(CAMERA)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = write_report(tmp_path / "empty.png", cfg, StreamResult(exit_reason="interrupted"), title="point")
    assert path.stat().st_size > 0
    assert [str(w.message) for w in caught] == []


def test_a_departure_of_one_tick_is_shaded_on_a_readable_time_axis(tmp_path, saved_figures):
    cfg = load_rig(CAMERA)
    write_report(tmp_path / "dep.png", cfg, _one_tick_result("unwind"), title="replay")
    fig = saved_figures[-1]
    low, high = fig.axes[-1].get_xlim()
    assert high - low >= 0.01                  # seconds around the tick, not a 1e-17 s axis
    widths = [p.get_window_extent().width for p in fig.axes[0].patches]
    assert widths and max(widths) >= 1.0       # the window is seen (pixels), not zero wide
    assert "unwind" in [t.get_text() for t in fig.axes[0].texts]


def test_close_departures_are_named_without_overlapping(tmp_path, capsys, saved_figures):
    log = tmp_path / "tapping.csv"
    write_csv(sensor_log("tapping", 1, 20.0, 200.0), log)
    plot = tmp_path / "plan.png"
    code = main(["--config", CAMERA, "--json", "plan", "--log", str(log), "--plot", str(plot)])
    out, err = capsys.readouterr()
    figures = _json(out)
    assert code == 0 and figures["plot"] == str(plot)
    assert "Warning" not in err
    causes = {d["cause"] for d in figures["departures"]}
    assert len(figures["departures"]) >= 8     # the log's taps: windows close together
    fig = saved_figures[-1]
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    canvas = FigureCanvasAgg(fig)              # (pyplot closed it: draw it again as it was saved)
    canvas.draw()
    renderer = canvas.get_renderer()
    texts = [t for t in fig.axes[0].texts if t.get_text()]
    names = [t for t in texts if t.get_text() in causes]
    boxes = [t.get_window_extent(renderer) for t in names]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert not boxes[i].overlaps(boxes[j]), (names[i].get_text(), names[j].get_text())
    shown = " ".join(t.get_text() for t in texts)
    for cause in causes:                       # every cause is named, above its window or in the count
        assert cause in shown


def test_exact_and_empty_plans_plot_on_readable_scales(tmp_path, capsys, saved_figures):
    plot = tmp_path / "move.png"
    assert main(["--config", CAMERA, "--json", "plan", "--hpr", "30", "-20", "0", "--plot", str(plot)]) == 0
    assert _json(capsys.readouterr().out)["max_error_deg"] < 1e-6      # the plan is exact
    low, high = saved_figures[-1].axes[2].get_ylim()
    assert high - low >= 0.005                 # its error axis is not a 1e-14° scale of rounding noise
    plot = tmp_path / "noop.png"
    assert main(["--config", CAMERA, "--json", "plan", "--hpr", "0", "0", "0", "--plot", str(plot)]) == 0
    duration = _json(capsys.readouterr().out)["duration_s"]
    assert 0 < duration < 0.005
    title = saved_figures[-1].get_suptitle()
    assert "0.00 s" not in title and f"{duration:.3g} s" in title


def test_a_departure_shorter_than_a_tenth_of_a_second_reads_its_length():
    row = {"start_s": 0.0, "end_s": 0.01, "duration_s": 0.01, "cause": "stop", "joint": "roll",
           "peak_error_deg": 41.0, "detail": "the log asks joint 'roll' to go past its stop"}
    assert departure_lines([row])[0].startswith("1 clamp at a stop, 0.01 s in all, peak 41.0°")
    text = human_summary({"exit_reason": "planned", "samples": 3, "duration_s": 0.01, "departures": [row],
                          "departures_s": 0.01, "following_rms_error_deg": None, "max_velocity_fraction": 0.5,
                          "max_acceleration_fraction": 0.1})
    assert "0.0 s" not in text and "planned departure, 0.01 s)" in text


def test_a_replay_report_keys_its_shades(tmp_path, capsys, saved_figures):
    # a log with a gap: the lead-in, the gap and the planned departures are shaded, and the key says which is which
    log = tmp_path / "gaps.csv"
    write_csv(sensor_log("winding_gaps", 1, 20.0, 200.0), log)
    report = tmp_path / "replay.png"
    code = main([*SIM, "--json", "replay", str(log), "--end", "6", "--report", str(report)])
    out, err = capsys.readouterr()
    figures = _json(out)
    assert code == 0 and figures["report"] == str(report) and figures["departures"]
    assert "Warning" not in err
    fig = saved_figures[-1]
    keyed = {text.get_text() for ax in fig.axes if ax.get_legend() for text in ax.get_legend().get_texts()}
    assert {"lead-in move", "log gap", "planned departure"} <= keyed


def test_a_log_deep_in_folders_titles_its_report_inside_the_page(tmp_path, capsys, saved_figures):
    folder = tmp_path.joinpath("flight_campaign_of_the_new_camera_gimbal_2026", "second_week_of_december_flights",
                               "day_three_afternoon")
    folder.mkdir(parents=True)
    log = folder / "tapping_log_of_the_second_flight_with_the_new_camera.csv"
    write_csv(sensor_log("tapping", 1, 3.0, 200.0), log)
    report = tmp_path / "dry.png"
    assert main(["--config", CAMERA, "--json", "replay", str(log), "--dry-run", "--report", str(report)]) == 0
    assert _json(capsys.readouterr().out)["report"] == str(report)
    fig = saved_figures[-1]
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    from matplotlib.text import Text
    title = fig.get_suptitle()
    (shown,) = [t for t in fig.findobj(Text) if t.get_text() == title]
    box = shown.get_window_extent(canvas.get_renderer())
    assert box.x0 >= 0 and box.x1 <= fig.bbox.width                    # none of it off the page
    assert title.endswith("camera.csv  (3.00 s)") and "camera-gimbal" in title


def test_a_log_named_with_dollar_signs_is_reported_as_named(tmp_path, capsys, saved_figures):
    # matplotlib reads "$...$" as mathematics: this name once ended the finished run in an internal error
    log = tmp_path / "run_$5_$x^.csv"
    write_csv(sensor_log("slow_rotation", 1, 2.0, 200.0), log)
    report = tmp_path / "replay.png"
    code = main([*SIM, "--json", "replay", str(log), "--report", str(report)])
    out, err = capsys.readouterr()
    figures = _json(out)
    assert code == 0 and figures["exit_reason"] == "done" and figures["report"] == str(report), err
    assert report.stat().st_size > 0
    fig = saved_figures[-1]
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    FigureCanvasAgg(fig).draw()                # drawn as plain text, the way the title reads
    title = fig.get_suptitle().replace("\\$", "$")
    assert title.startswith("camera-gimbal: replay of ") and f"{log.name}  (done, " in title

