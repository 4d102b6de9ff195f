"""The simulated rig's video (`--render`, `make demo`): 1280 x 720 at 30 fps from the model's
tracking camera, the payload camera's view inset, frames at the clock's pace; what each frame
shows is what the two cameras see."""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import imageio.v3 as iio  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from controller.config import load_rig  # noqa: E402
from sim.backend import start  # noqa: E402
from sim.render import Renderer, RenderError, inset_origin  # noqa: E402
from sim.video import inset_size  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """0.2 s of clock time with the joints set at each tick, through the backend's video hook."""
    path = tmp_path_factory.mktemp("video") / "run.mp4"
    backend = start(load_rig(ROOT / "config" / "camera_gimbal.toml"), clock="virtual", physics="mujoco")
    try:
        hook = backend.render(path)
        poses = []
        for k in range(41):                        # 200 Hz ticks: 0 .. 0.2 s
            theta = np.radians([150.0 * k / 40, 20.0 * k / 40, 100.0 * k / 40])
            backend.sim_rig.set_joint_positions(theta)
            before = hook.frames
            hook(k / 200.0)
            if hook.frames > before:
                poses.append(theta)
        assert backend.close() == [path]
    finally:
        backend.close()
    return path, poses


def test_video_is_720p_at_30_fps_one_frame_per_thirtieth_of_clock_time(video):
    path, poses = video
    frames = iio.imread(path)
    assert frames.shape == (7, 720, 1280, 3) and len(poses) == 7      # t = 0, 1/30, ..., 6/30 s
    assert iio.immeta(path)["fps"] == pytest.approx(30.0)


def test_each_frame_shows_the_tracking_camera_with_the_payload_camera_inset(video):
    path, poses = video
    frames = iio.imread(path).astype(int)
    rig = load_rig(ROOT / "config" / "camera_gimbal.toml")
    from sim.rig import SimRig
    sim = SimRig(rig)
    inset_w, inset_h = inset_size(1280, 720)
    x0, y0 = inset_origin((720, 1280), (inset_h, inset_w))
    with Renderer(sim, 1280, 720) as big, Renderer(sim, inset_w, inset_h) as small:
        for k in (0, 6):
            sim.set_joint_positions(poses[k])
            track, payload = big.frame("track"), small.frame("payload_camera")
            inset = frames[k, y0:y0 + inset_h, x0:x0 + inset_w]
            assert np.abs(inset - payload).mean() < 8.0                  # H.264 leaves a few levels
            middle = frames[k, 300:600, 200:900]                          # the gimbal, no overlay
            assert np.abs(middle - track[300:600, 200:900]).mean() < 8.0
        first, last = frames[0], frames[6]
        assert np.abs(first - last).mean() > 3.0                          # the rig moved, and so did the view
        assert np.abs(first[300:600, 200:900] - last[300:600, 200:900]).mean() > 10.0


def test_a_camera_the_model_lacks_is_refused(tmp_path):
    backend = start(load_rig(ROOT / "config" / "attitude_rig.toml"), clock="virtual", physics="mujoco")
    try:
        with pytest.raises(RenderError, match="no camera 'payload_camera'"):
            backend.render(tmp_path / "x.mp4", inset="payload_camera")
        hook = backend.render(tmp_path / "a.mp4")             # "auto": no payload camera, no inset
        assert hook.inset is None
    finally:
        backend.close()


# The part of the frame the rig's own geoms cover at the least: the camera gimbal is a solid
# head; the attitude rig an open frame around a small payload.
MIN_COVER = {"camera_gimbal": 0.10, "attitude_rig": 0.04}


@pytest.mark.parametrize("config", ["camera_gimbal", "attitude_rig"])
def test_the_tracking_camera_keeps_the_rig_large_and_in_the_middle(config):
    """Seen by the "track" camera at random joint angles, the rig's own geoms (not floor or
    scenery) cover a good part of the frame, centred, and are never cut off at the top."""
    import mujoco

    from sim.rig import SimRig

    sim = SimRig(load_rig(ROOT / "config" / f"{config}.toml"))
    model = sim.model
    rig_geoms = np.array([model.geom_bodyid[g] != 0 for g in range(model.ngeom)])
    rng = np.random.default_rng(11)
    low, high = np.array([j.limits for j in sim.config.joints]).clip(-np.pi, np.pi).T
    renderer = mujoco.Renderer(model, 180, 320)
    renderer.enable_segmentation_rendering()
    try:
        for theta in rng.uniform(low, high, size=(8, 3)):
            sim.set_joint_positions(theta)
            renderer.update_scene(sim.data, camera="track")
            seg = renderer.render()
            ids, kinds = seg[..., 0], seg[..., 1]
            is_rig = (kinds == int(mujoco.mjtObj.mjOBJ_GEOM)) & (ids >= 0)
            is_rig &= rig_geoms[np.clip(ids, 0, model.ngeom - 1)]
            where = f"{config} at {np.degrees(theta).round()} deg"
            assert is_rig.mean() > MIN_COVER[config], f"{where}: the rig covers {is_rig.mean():.0%} of the frame"
            ys, xs = np.nonzero(is_rig)
            assert 0.3 < xs.mean() / 320 < 0.7 and 0.25 < ys.mean() / 180 < 0.75, where
            assert not is_rig[0].any(), f"{where}: the rig is cut off at the top of the frame"
    finally:
        renderer.close()
