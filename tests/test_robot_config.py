"""RobotConfig validation and the external-MJCF path."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from adapters.robot.scene import build_scene_xml, load_model, write_scene
from adapters.robot.sim import RobotSim
from daemon.config import ConfigError, RobotConfig, parse_config


def test_every_field_is_documented():
    for name, field in RobotConfig.model_fields.items():
        assert field.description, name


def test_defaults_are_the_iiwa7_datasheet():
    c = RobotConfig()
    assert c.joint_limits_deg == (170, 120, 170, 120, 170, 120, 175)
    assert c.max_velocity_deg_s == (98, 98, 100, 130, 140, 180, 180)


@pytest.mark.parametrize(
    "bad",
    [
        {"unknown": 1},
        {"stale_after_s": 0},
        {"joint_limits_deg": [170, 120]},
        {"max_velocity_deg_s": [98, 98, 100, 130, 140, 180, -1]},
        {"tracking_error_soft_rad": 0.2, "tracking_error_hard_rad": 0.1},
        {"home_q_deg": [0, 119, 0, 0, 0, 0, 0]},
        {"attractor_matrix": np.eye(6).tolist()},  # positive definite: diverges
        {"attractor_matrix": [[-1.0] * 5] * 6},
        {"control_hz": 250},
        {"retarget_policy": "always"},
    ],
)
def test_invalid_values_are_refused(bad):
    with pytest.raises(ValidationError):
        RobotConfig(**bad)


def test_env_override_and_error_names_the_key():
    cfg = parse_config({}, environ={"INTENTD__ROBOT__RETARGET_POLICY": "ignore"})
    assert cfg.robot.retarget_policy == "ignore"
    with pytest.raises(ConfigError, match="robot.stale_after_s"):
        parse_config({"robot": {"stale_after_s": -1}}, environ={})


def test_attractor_matrix_is_used():
    a = (-2.0 * np.eye(6)).tolist()
    sim = RobotSim(RobotConfig(attractor_matrix=a))
    assert np.allclose(sim.controller.A, a)


def test_kinematics_match_the_datasheet():
    import mujoco

    sim = RobotSim(RobotConfig())
    m = sim.model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)  # all joints at zero: the arm stands straight up
    base = d.xpos[m.body("iiwa_base").id][2]
    height = {n: d.xanchor[m.joint(f"joint{n}").id][2] - base for n in (2, 4, 6)}
    assert height == pytest.approx({2: 0.34, 4: 0.74, 6: 1.14})
    flange = d.xpos[m.body("gripper").id][2] - base
    assert flange == pytest.approx(1.14 + 0.126)
    # joint ranges in radians (compiler angle="degree" converted them), servo ranges inherited
    lim = np.radians(RobotConfig().joint_limits_deg)
    assert np.allclose([m.joint(f"joint{n}").range[1] for n in range(1, 8)], lim)
    assert np.allclose(m.actuator_ctrlrange[sim.info.servo, 1], lim)
    vmax = np.radians(RobotConfig().max_velocity_deg_s)
    assert np.allclose(m.actuator_ctrlrange[sim.info.feedforward, 1], vmax, atol=1e-6)


def test_external_mjcf_path(tmp_path):
    path = write_scene(RobotConfig(), tmp_path / "scene.xml")
    model, info = load_model(RobotConfig(mjcf_path=str(path)))
    assert model.nu == len(info.servo) * 3 + 2
    broken = tmp_path / "broken.xml"
    broken.write_text(build_scene_xml(RobotConfig()).replace('name="tcp"', 'name="flange"'))
    with pytest.raises(ValueError, match="tcp"):
        load_model(RobotConfig(mjcf_path=str(broken)))


def test_servos_found_by_joint_when_not_named(tmp_path):
    """Menagerie-style actuator names (actuator<n>) work without renaming."""
    xml = build_scene_xml(RobotConfig())
    for n in range(1, 8):
        xml = xml.replace(f'name="servo{n}"', f'name="actuator{n}"')
    path = tmp_path / "menagerie_style.xml"
    path.write_text(xml)
    model, info = load_model(RobotConfig(mjcf_path=str(path)))
    assert [model.actuator(int(a)).name for a in info.servo] == [f"actuator{n}" for n in range(1, 8)]
