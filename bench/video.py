"""The demo video's cost: wall milliseconds per 1280 x 720 frame (tracking camera, the payload
camera's 320 x 176 inset, the caption, H.264) rendered by sim.video, against the old default (a
bare 320 x 240 frame of the fixed "scene" camera), both measured in the same run.

`make demo` films 855 frames (28.5 s at 30 fps), so its video costs about 855 x the figure below.
Usage: .venv/bin/python bench/video.py [--frames N]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from sim.video import render_video  # noqa: E402

MODEL = ROOT / "models" / "camera_gimbal.xml"


def per_frame_ms(path, states, **options) -> float:
    captions = [["camera-gimbal (simulated)", f"t {k / 30:6.2f} s"] for k in range(len(states))]
    t0 = time.perf_counter()
    render_video(path, MODEL, states, captions, fps=30.0, **options)
    return 1e3 * (time.perf_counter() - t0) / len(states)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=240)
    args = parser.parse_args()
    k = np.arange(args.frames)
    states = np.column_stack((np.radians(3.0 * k), np.radians(0.2 * k), np.radians(1.0 * k)))
    with tempfile.TemporaryDirectory() as tmp:
        base = per_frame_ms(Path(tmp) / "base.mp4", states, camera="scene", width=320, height=240, inset=None)
        demo = per_frame_ms(Path(tmp) / "demo.mp4", states, camera="track", width=1280, height=720,
                            inset="payload_camera")
    print(f"baseline 320x240 scene camera:  {base:6.1f} ms wall per frame")
    print(f"demo 1280x720 + inset + caption: {demo:6.1f} ms wall per frame ({demo / base:.2f} x baseline)")
    print(f"the demo's 855 frames: about {855 * demo / 1e3:.0f} s wall")


if __name__ == "__main__":
    main()
