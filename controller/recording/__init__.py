"""Recordings of a run, written tick by tick as it happens: CSV (the default, one row per tick)
or MCAP with Foxglove schemas (chosen by the file's suffix), read back by one function.

    with open_recorder("out/run.mcap", cfg) as rec:   # or "out/run.csv"
        rec.write(t=..., phase=..., ...)               # one tick (controller.stream does this)
    columns = read_recording("out/run.mcap")           # {column: array}, the CSV's columns
    columns.notes                                      # what a damaged file lost, one line each

``Recorder`` is the CSV recorder's old name (kept so existing code keeps working).
"""
from controller.recording.base import TEXT_COLUMNS, Recording, RecordingError, TickRecorder, recording_columns
from controller.recording.csv_file import CsvRecorder, read_csv_recording
from controller.recording.csv_file import CsvRecorder as Recorder
from controller.recording.formats import SUFFIXES, open_recorder, read_recording
from controller.recording.mcap_file import McapRecorder, read_mcap_recording

__all__ = ["TickRecorder", "CsvRecorder", "McapRecorder", "Recorder", "open_recorder", "read_recording",
           "read_csv_recording", "read_mcap_recording", "recording_columns", "TEXT_COLUMNS", "SUFFIXES",
           "Recording", "RecordingError"]
