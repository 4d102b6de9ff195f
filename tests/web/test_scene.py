"""The browser's rig, read from the MJCF model: the same bodies, geoms and poses MuJoCo computes
(forward kinematics from the joint angles), the payload where the config's kinematics puts it;
addresses and read-outs as a person types and reads them."""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from controller.config import load_rig  # noqa: E402
from controller.rotation import angle_between  # noqa: E402
from controller.web import RigModel, SceneError, WebError, margin_colour, parse_address  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "config").glob("*.toml"))


@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.stem)
def test_body_poses_are_mujocos_for_random_joint_angles(config):
    cfg = load_rig(config)
    model = RigModel.from_config(cfg)
    m = mujoco.MjModel.from_xml_path(str(cfg.model_path))
    d = mujoco.MjData(m)
    qadr = [m.jnt_qposadr[m.joint(n).id] for n in cfg.joint_names]
    rng = np.random.default_rng(5)
    for theta in rng.uniform(-3, 3, size=(25, 3)):
        d.qpos[qadr] = theta
        mujoco.mj_kinematics(m, d)
        poses = model.body_poses(theta)
        for b in range(1, m.nbody):
            pos, quat = poses[m.body(b).name]
            np.testing.assert_allclose(pos, d.xpos[b], atol=1e-12)
            assert float(angle_between(quat, d.xquat[b])) < 1e-9
        # the payload's attitude is the config's forward kinematics
        assert float(angle_between(model.payload_pose(theta)[1], cfg.gimbal.forward(theta))) < 1e-6


@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.stem)
def test_every_geom_of_the_model_is_drawn_with_its_size_and_colour(config):
    cfg = load_rig(config)
    model = RigModel.from_config(cfg)
    m = mujoco.MjModel.from_xml_path(str(cfg.model_path))
    assert len(model.geoms) == m.ngeom
    for g, geom in zip(range(m.ngeom), model.geoms):
        assert geom.size == pytest.approx(tuple(m.geom_size[g]))
        mat = m.geom_matid[g]
        assert geom.rgba == pytest.approx(tuple(m.mat_rgba[mat] if mat >= 0 else m.geom_rgba[g]))
    kinds = {g.kind for g in model.geoms}
    assert {"box", "plane"} <= kinds


def test_a_model_without_the_configs_joint_is_refused_naming_the_file(tmp_path):
    cfg = load_rig(ROOT / "config" / "camera_gimbal.toml")
    text = cfg.model_path.read_text().replace('name="roll"', 'name="tilt"')
    bad = tmp_path / "bad.xml"
    bad.write_text(text)
    with pytest.raises(SceneError, match=r"bad\.xml: no joint named 'roll'"):
        RigModel.from_file(bad, cfg.joint_names)
    with pytest.raises(SceneError, match="not found"):
        RigModel.from_file(tmp_path / "none.xml", cfg.joint_names)


@pytest.mark.parametrize("text, expected", [("8080", ("127.0.0.1", 8080)), (":9000", ("127.0.0.1", 9000)),
                                            ("0.0.0.0:81", ("0.0.0.0", 81)), ("[::1]:82", ("::1", 82)),
                                            ("localhost:0", ("localhost", 0))])
def test_web_addresses_default_to_loopback(text, expected):
    assert parse_address(text) == expected


@pytest.mark.parametrize("text", ["eighty", "127.0.0.1:x", "70000", "1.2.3.4:-1"])
def test_a_bad_web_address_is_one_line_naming_it(text):
    with pytest.raises(WebError, match="--web") as info:
        parse_address(text)
    assert "\n" not in str(info.value)


def test_margin_reads_green_clear_orange_near_red_inside():
    assert [margin_colour(m, 10.0) for m in (45.0, 15.0, 5.0, float("nan"))] == ["green", "orange", "red", "gray"]
