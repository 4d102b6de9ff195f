"""Offscreen frames and video of a simulated rig (MUJOCO_GL=egl renders on the CPU here).

`Renderer(sim_rig).frame(camera="scene")` -> (H, W, 3) uint8 from a named MuJoCo camera: the
fixed "scene" camera of each model, "track" (the video's camera, turning to keep the gimbal head
in the middle of the frame) or "payload_camera" (the camera gimbal's boresight view).
`compose(frame, inset, lines)` lays a smaller view (the payload camera's) into the frame's
top-right corner and writes caption lines at its bottom-left, for videos a person reads.
`record_video(path, frames, fps)` writes MP4 (imageio-ffmpeg) or GIF, by the file's suffix.
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402
from typing import Iterable  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["Renderer", "RenderError", "record_video", "compose", "inset_origin", "INSET_FRACTION"]

INSET_FRACTION = 0.25       # the inset's width as a fraction of the frame's (320 px of 1280)


class RenderError(ValueError):
    """Unknown camera, bad frame size or video path."""


class Renderer:
    """Renders a SimRig's current state. `width`, `height` in pixels (at most the model's
    offscreen buffer, 640 x 480 in the bundled models)."""

    def __init__(self, sim_rig, width: int = 320, height: int = 240):
        self.rig = sim_rig
        model = sim_rig.model
        max_w, max_h = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        if not (0 < width <= max_w and 0 < height <= max_h):
            raise RenderError(f"frame {width}x{height} px does not fit the model's offscreen "
                              f"buffer {max_w}x{max_h} px ({sim_rig.model_path})")
        self._renderer = mujoco.Renderer(model, height=height, width=width)

    @property
    def cameras(self) -> tuple[str, ...]:
        m = self.rig.model
        return tuple(m.camera(i).name for i in range(m.ncam))

    def frame(self, camera: str = "scene") -> np.ndarray:
        """One RGB frame (H, W, 3) uint8 of the rig as it is now, from the named camera."""
        cam_id = mujoco.mj_name2id(self.rig.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise RenderError(f"{self.rig.model_path}: no camera named {camera!r} "
                              f"(cameras: {', '.join(self.cameras)})")
        self._renderer.update_scene(self.rig.data, camera=cam_id)
        return self._renderer.render().copy()

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_FONTS: dict[int, object] = {}


def _font(size_px: int):
    from PIL import ImageFont

    if size_px not in _FONTS:
        _FONTS[size_px] = ImageFont.load_default(size=size_px)
    return _FONTS[size_px]


def _layout(height: int) -> tuple[int, int]:
    """(letter size, padding) in pixels for a frame `height` pixels tall."""
    return max(10, height // 32), max(4, height // 60)


def inset_origin(frame_shape, inset_shape) -> tuple[int, int]:
    """(x, y) in pixels of the inset's top-left corner in a frame laid out by `compose`."""
    size, pad = _layout(frame_shape[0])
    return frame_shape[1] - inset_shape[1] - pad, pad + size + pad // 2


def compose(frame: np.ndarray, inset: np.ndarray | None = None, lines=(), inset_label: str = "payload camera",
            ) -> np.ndarray:
    """`frame` (H, W, 3) uint8 with `inset` (h, w, 3) uint8 framed in its top-right corner under a
    label, and `lines` (strings) as a caption at the bottom-left on a dark band, lettered at a
    size that reads at the frame's resolution. Returns a new array."""
    from PIL import Image, ImageDraw

    height, width = frame.shape[:2]
    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image, "RGBA")
    size, pad = _layout(height)
    font = _font(size)
    if inset is not None:
        h, w = inset.shape[:2]
        x0, y0 = inset_origin(frame.shape, inset.shape)
        draw.rectangle([x0 - 3, y0 - size - pad // 2 - 3, x0 + w + 2, y0 + h + 2], fill=(15, 17, 22, 210))
        draw.text((x0 + 2, y0 - size - pad // 4), inset_label, font=font, fill=(235, 235, 235, 255))
        image.paste(Image.fromarray(inset), (x0, y0))
    lines = [str(line) for line in lines]
    if lines:
        line_h = int(size * 1.3)
        box_w = max(int(draw.textlength(line, font=font)) for line in lines) + 2 * pad
        y0 = height - pad - line_h * len(lines) - pad
        draw.rectangle([pad, y0, pad + box_w, height - pad], fill=(15, 17, 22, 170))
        for k, line in enumerate(lines):
            draw.text((2 * pad, y0 + pad // 2 + k * line_h), line, font=font, fill=(240, 240, 240, 255))
    return np.asarray(image)


def record_video(path, frames: Iterable[np.ndarray], fps: float = 30.0) -> Path:
    """Write frames ((H, W, 3) uint8 each) to `path`: .mp4 (H.264 via imageio-ffmpeg) or .gif.
    Returns the path."""
    import imageio.v2 as imageio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise RenderError(f"{path}: video must end in .mp4 or .gif")
    if not fps > 0:
        raise RenderError(f"{path}: fps must be > 0, got {fps!r}")
    if suffix == ".mp4":
        writer = imageio.get_writer(str(path), fps=fps, codec="libx264", quality=7,
                                    macro_block_size=16, ffmpeg_log_level="error")
    else:
        writer = imageio.get_writer(str(path), mode="I", duration=1.0 / fps, loop=0)
    count = 0
    with writer:
        for frame in frames:
            frame = np.asarray(frame)
            if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
                raise RenderError(f"{path}: frame {count} is {frame.shape} {frame.dtype}, "
                                  "expected (H, W, 3) uint8")
            writer.append_data(frame)
            count += 1
    if count == 0:
        raise RenderError(f"{path}: no frames to write")
    return path
