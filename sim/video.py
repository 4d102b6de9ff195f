"""Rendering a run's video after the run, from the joint states kept at each frame time, so
filming never slows the run's own loop (a 1280 x 720 frame costs ~50-100 ms of CPU rendering on
llvmpipe, many ticks of a 200 Hz loop). Two worker processes were tried and gained nothing here:
the CPU renderer already uses both cores.

`render_video(path, model_path, states, captions, fps, camera, width, height, inset)` -> path:
`states` (N, nq) qpos, one row per frame; `captions` N lists of lines; `inset` a camera name or
None. MP4 (H.264, imageio-ffmpeg) or GIF by the suffix.
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

__all__ = ["render_video", "render_segment", "inset_size"]


def inset_size(width: int, height: int) -> tuple[int, int]:
    """(w, h) in pixels of the inset in a width x height frame (sim.render.INSET_FRACTION of the
    width, the frame's aspect, multiples of 16 x 8 for the encoder)."""
    from sim.render import INSET_FRACTION

    w = int(width * INSET_FRACTION) // 16 * 16
    return w, w * height // width // 8 * 8


def _writer(path: Path, fps: float):
    import imageio.v2 as imageio

    if path.suffix.lower() == ".mp4":
        return imageio.get_writer(str(path), fps=fps, codec="libx264", quality=7, macro_block_size=16,
                                  ffmpeg_log_level="error", ffmpeg_params=["-preset", "veryfast"])
    return imageio.get_writer(str(path), mode="I", duration=1.0 / fps, loop=0)


def render_segment(path: str, model_path: str, states, captions, fps: float, camera: str, width: int, height: int,
                   inset: str | None) -> str:
    """Render `states` (n, nq) into the video file `path`, with its own OpenGL contexts (made,
    used and closed in the calling thread)."""
    import mujoco

    from sim.render import compose

    model = mujoco.MjModel.from_xml_path(model_path)
    data = mujoco.MjData(model)
    big = mujoco.Renderer(model, height=height, width=width)
    small = None
    if inset is not None:
        w, h = inset_size(width, height)
        small = mujoco.Renderer(model, height=h, width=w)
    writer = _writer(Path(path), fps)
    try:
        for qpos, lines in zip(states, captions):
            data.qpos[:] = qpos
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)          # subtree centres: the tracking camera aims at one
            mujoco.mj_camlight(model, data)
            big.update_scene(data, camera=camera)
            frame = big.render()
            view = None
            if small is not None:
                small.update_scene(data, camera=inset)
                view = small.render()
            writer.append_data(compose(frame, view, lines))
    finally:
        writer.close()
        big.close()
        if small is not None:
            small.close()
    return path


def render_video(path, model_path, states, captions, fps: float, camera: str, width: int, height: int,
                 inset: str | None) -> Path:
    """Render every frame (see the module docstring) to `path`; returns it."""
    path = Path(path)
    render_segment(str(path), str(model_path), np.asarray(states, dtype=float), captions, fps, camera, width, height,
                   inset)
    return path
