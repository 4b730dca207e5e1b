"""The MuJoCo scene: a KUKA LBR iiwa 7 R800 with a parallel gripper, a table, two objects and a person.

The arm is built from the public kinematics (0.34 m base to joint 2, 0.40 m to joint 4, 0.40 m to
joint 6, 0.126 m to the flange) with capsule links, not meshes: the geometry only has to be
plausible, the kinematics and limits must be right. Every name the rest of the adapter relies on
is in :data:`NAMES`; an external MJCF (``robot.mjcf_path``, e.g. a wrapper around MuJoCo
Menagerie's iiwa) must use the same names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from daemon.config.robot import RobotConfig

N_JOINTS = 7
SIDES = ("left", "right")

NAMES = {
    "joints": [f"joint{i}" for i in range(1, N_JOINTS + 1)],
    "servos": [f"servo{i}" for i in range(1, N_JOINTS + 1)],  # position actuators
    "feedforward": [f"ff{i}" for i in range(1, N_JOINTS + 1)],  # velocity actuators (optional)
    "torque_ff": [f"tff{i}" for i in range(1, N_JOINTS + 1)],  # motor actuators (optional)
    "fingers": ["finger_left", "finger_right"],  # slide joints, 0 = closed
    "grip": ["grip_left", "grip_right"],  # finger position actuators
    "pads": ["finger_left_pad", "finger_right_pad"],  # finger geoms
    "tcp": "tcp",  # site between the finger pads; z axis = approach direction
    "objects": {"left": "object_left", "right": "object_right"},  # free bodies
    "handover": "handover",  # site at the hand-over point
    "camera": "overview",
}

TABLE_TOP = 0.70  # m; the robot stands on a pedestal at table height
FINGER_OPEN = 0.04  # m per finger (8 cm aperture)
# Link masses (kg) roughly as the iiwa 7's; inertia follows from the capsule shapes.
_LINK_MASS = (3.4, 3.4, 3.4, 2.7, 1.7, 1.8, 0.3)
# Servo gains per joint: position (N m / rad) and velocity feed-forward (N m s / rad).
_KP = (2500, 2500, 1500, 1500, 600, 400, 200)
_KV = (120, 120, 70, 70, 25, 15, 6)
_TORQUE = (176, 176, 110, 110, 110, 40, 40)  # iiwa 7 joint torque limits, N m


def _arm_xml(cfg: RobotConfig) -> str:
    lim = cfg.joint_limits_deg
    vmax = np.radians(cfg.max_velocity_deg_s)
    # (body offset from the previous joint along z, joint axis, capsule half-length, radius)
    links = [
        (0.1575, "0 0 1", 0.09, 0.065),
        (0.1825, "0 1 0", 0.10, 0.065),
        (0.2000, "0 0 1", 0.10, 0.060),
        (0.2000, "0 -1 0", 0.10, 0.060),
        (0.2000, "0 0 1", 0.10, 0.055),
        (0.2000, "0 1 0", 0.03, 0.050),
        (0.0600, "0 0 1", 0.02, 0.040),
    ]
    opened = []
    for i, (dz, axis, half, radius) in enumerate(links):
        n = i + 1
        rgba = "1 0.45 0.05 1" if n % 2 else "0.85 0.85 0.85 1"
        opened.append(
            f'<body name="link{n}" pos="0 0 {dz}" gravcomp="1">'
            f'<joint name="joint{n}" axis="{axis}" range="{-lim[i]} {lim[i]}" '
            f'actuatorfrcrange="{-_TORQUE[i]} {_TORQUE[i]}" armature="0.1" damping="0.5"/>'
            f'<geom type="capsule" fromto="0 0 0 0 0 {2 * half if n in (2, 4, 6) else dz + 0.02}" '
            f'size="{radius}" mass="{_LINK_MASS[i]}" rgba="{rgba}" contype="0" conaffinity="0"/>'
        )
    half_obj = cfg.object_size_m / 2
    tcp_z = 0.075
    gripper = f"""
      <body name="gripper" pos="0 0 0.066" gravcomp="1">
        <geom type="cylinder" size="0.04 0.004" pos="0 0 0.004" mass="0.1" rgba="0.2 0.2 0.2 1" contype="0" conaffinity="0"/>
        <geom type="box" size="0.02 0.065 0.012" pos="0 0 0.02" mass="0.3" rgba="0.25 0.25 0.25 1"/>
        <site name="tcp" pos="0 0 {tcp_z}" size="0.006" rgba="0 1 0 0.6"/>
        <body name="finger_left_body" pos="0 0.006 0.06" gravcomp="1">
          <joint name="finger_left" type="slide" axis="0 1 0" range="0 {FINGER_OPEN}" damping="5" armature="0.01"/>
          <geom name="finger_left_pad" type="box" size="0.012 0.006 0.03" mass="0.05" rgba="0.1 0.1 0.1 1"
                friction="1.5 0.02 0.001" condim="4" solref="0.02 1"/>
        </body>
        <body name="finger_right_body" pos="0 -0.006 0.06" gravcomp="1">
          <joint name="finger_right" type="slide" axis="0 -1 0" range="0 {FINGER_OPEN}" damping="5" armature="0.01"/>
          <geom name="finger_right_pad" type="box" size="0.012 0.006 0.03" mass="0.05" rgba="0.1 0.1 0.1 1"
                friction="1.5 0.02 0.001" condim="4" solref="0.02 1"/>
        </body>
      </body>"""
    arm = "".join(opened) + gripper + "</body>" * len(links)
    actuators = []
    for i in range(N_JOINTS):
        n = i + 1
        # inheritrange: ctrlrange from the joint range; compiler angle="degree" would NOT convert
        # an explicit actuator ctrlrange, which is a classic MJCF pitfall.
        actuators.append(f'<position name="servo{n}" joint="joint{n}" kp="{_KP[i]}" inheritrange="1"/>')
        actuators.append(
            f'<velocity name="ff{n}" joint="joint{n}" kv="{_KV[i]}" ctrlrange="{-vmax[i]:.6f} {vmax[i]:.6f}"/>'
        )
        # Torque feed-forward M(q) qdd_ref: with it the servo tracks the reference without lag.
        actuators.append(f'<motor name="tff{n}" joint="joint{n}" ctrlrange="{-_TORQUE[i]} {_TORQUE[i]}"/>')
    f = cfg.gripper_force_n
    for side in ("left", "right"):
        actuators.append(
            f'<position name="grip_{side}" joint="finger_{side}" kp="300" kv="30" '
            f'inheritrange="1" forcerange="{-f} {f}"/>'
        )
    del half_obj
    return arm, "\n    ".join(actuators)


def build_scene_xml(cfg: RobotConfig) -> str:
    """MJCF text of the built-in scene for ``cfg`` (deterministic for a given config)."""
    arm, actuators = _arm_xml(cfg)
    dt = 1.0 / (cfg.control_hz * cfg.physics_substeps)
    h = cfg.object_size_m / 2
    objects = []
    for side, (x, y), rgba in (
        ("left", cfg.object_left_xy, "0.15 0.45 0.95 1"),
        ("right", cfg.object_right_xy, "0.95 0.2 0.2 1"),
    ):
        objects.append(
            f'<body name="object_{side}" pos="{x} {y} {TABLE_TOP + h + 0.0005}">'
            f'<freejoint name="object_{side}_free"/>'
            f'<geom name="object_{side}_geom" type="box" size="{h} {h} {h}" mass="{cfg.object_mass_kg}" '
            f'rgba="{rgba}" friction="1.2 0.02 0.001" condim="4"/></body>'
        )
    hx, hy, hz = cfg.handover_pos
    px, py = cfg.person_xy
    palm_top = hz - h - 0.002
    return f"""<mujoco model="intentd_iiwa7_fetch">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="{dt:.6f}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual><global offwidth="1920" offheight="1080"/><quality shadowsize="2048"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.82" rgb2="0.72 0.72 0.72" width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="wood" rgba="0.62 0.46 0.3 1"/>
  </asset>
  <worldbody>
    <light pos="0.5 0 3" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="-1 -1 2.5" dir="1 1 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <camera name="overview" pos="0.45 -2.1 2.0" xyaxes="1 0 0 0 0.55 0.835" fovy="50"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor"/>
    <geom name="pedestal" type="cylinder" size="0.12 {TABLE_TOP / 2}" pos="0 0 {TABLE_TOP / 2}" rgba="0.3 0.3 0.35 1"/>
    <geom name="table" type="box" size="0.4 0.6 0.02" pos="0.6 0 {TABLE_TOP - 0.02}" material="wood"/>
    <body name="iiwa_base" pos="0 0 {TABLE_TOP}">
      <geom type="cylinder" size="0.1 0.04" pos="0 0 0.04" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>
      {arm}
    </body>
    {"".join(objects)}
    <body name="person" pos="{px} {py} 0">
      <geom type="capsule" fromto="0 0 0.85 0 0 1.3" size="0.17" rgba="0.35 0.55 0.45 1" contype="0" conaffinity="0"/>
      <geom type="sphere" pos="0 0 1.5" size="0.11" rgba="0.95 0.8 0.68 1" contype="0" conaffinity="0"/>
      <geom type="box" size="0.2 0.2 0.22" pos="0.05 0 0.22" rgba="0.3 0.3 0.35 1" contype="0" conaffinity="0"/>
    </body>
    <geom name="forearm" type="capsule" fromto="{px - 0.05} {hy + 0.05} 1.1 {hx + 0.06} {hy} {palm_top - 0.012}" size="0.035"
          rgba="0.95 0.8 0.68 1" contype="0" conaffinity="0"/>
    <geom name="palm" type="box" size="0.05 0.045 0.01" pos="{hx} {hy} {palm_top - 0.01}" rgba="0.95 0.8 0.68 1"/>
    <site name="handover" pos="{hx} {hy} {hz}" size="0.008" rgba="1 1 0 0.5"/>
  </worldbody>
  <contact>
    <exclude body1="iiwa_base" body2="link1"/>
  </contact>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""


@dataclass(frozen=True)
class SceneInfo:
    """Indices into the model of everything the adapter touches."""

    qpos: np.ndarray  # qpos addresses of the 7 arm joints
    dof: np.ndarray  # dof addresses of the 7 arm joints
    servo: np.ndarray  # actuator ids of the position servos
    feedforward: np.ndarray | None  # actuator ids of the velocity feed-forward, if present
    torque_ff: np.ndarray | None  # actuator ids of the torque feed-forward, if present
    grip: np.ndarray  # actuator ids of the two finger servos
    finger_qpos: np.ndarray
    pads: np.ndarray  # geom ids of the finger pads
    tcp: int  # site id
    handover: int  # site id
    object_body: dict[str, int]
    object_geom: dict[str, int]
    object_qpos: dict[str, int]  # qpos address of each free joint (7 values: pos, quat)
    finger_open: float


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise ValueError(f"MJCF has no {kind.name.removeprefix('mjOBJ_').lower()} named {name!r} (see docs/robot.md)")
    return int(i)


def _servo(model: mujoco.MjModel, name: str, joint: int) -> int:
    """Actuator ``name``, else the first actuator driving ``joint`` (e.g. Menagerie's
    ``actuator<n>``, which are position servos)."""
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
    if i >= 0:
        return int(i)
    for a in range(model.nu):
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and model.actuator_trnid[a, 0] == joint:
            return a
    raise ValueError(f"MJCF has no actuator named {name!r} nor any actuator on its joint (see docs/robot.md)")


def load_model(cfg: RobotConfig) -> tuple[mujoco.MjModel, SceneInfo]:
    """Compile the built-in scene, or ``cfg.mjcf_path`` if given, and resolve the names."""
    if cfg.mjcf_path:
        model = mujoco.MjModel.from_xml_path(str(Path(cfg.mjcf_path)))
    else:
        model = mujoco.MjModel.from_xml_string(build_scene_xml(cfg))
    J, A, G, S, B = (
        mujoco.mjtObj.mjOBJ_JOINT,
        mujoco.mjtObj.mjOBJ_ACTUATOR,
        mujoco.mjtObj.mjOBJ_GEOM,
        mujoco.mjtObj.mjOBJ_SITE,
        mujoco.mjtObj.mjOBJ_BODY,
    )
    joints = [_id(model, J, n) for n in NAMES["joints"]]
    ff_ids = [mujoco.mj_name2id(model, A, n) for n in NAMES["feedforward"]]
    tff_ids = [mujoco.mj_name2id(model, A, n) for n in NAMES["torque_ff"]]
    fingers = [_id(model, J, n) for n in NAMES["fingers"]]
    objects = NAMES["objects"]
    obj_joint = {s: int(model.body_jntadr[_id(model, B, objects[s])]) for s in SIDES}
    info = SceneInfo(
        qpos=np.array([model.jnt_qposadr[j] for j in joints]),
        dof=np.array([model.jnt_dofadr[j] for j in joints]),
        servo=np.array([_servo(model, n, j) for n, j in zip(NAMES["servos"], joints, strict=True)]),
        feedforward=np.array(ff_ids) if all(i >= 0 for i in ff_ids) else None,
        torque_ff=np.array(tff_ids) if all(i >= 0 for i in tff_ids) else None,
        grip=np.array([_id(model, A, n) for n in NAMES["grip"]]),
        finger_qpos=np.array([model.jnt_qposadr[j] for j in fingers]),
        pads=np.array([_id(model, G, n) for n in NAMES["pads"]]),
        tcp=_id(model, S, NAMES["tcp"]),
        handover=_id(model, S, NAMES["handover"]),
        object_body={s: _id(model, B, objects[s]) for s in SIDES},
        object_geom={s: _id(model, G, f"{objects[s]}_geom") for s in SIDES},
        object_qpos={s: int(model.jnt_qposadr[obj_joint[s]]) for s in SIDES},
        finger_open=float(model.jnt_range[fingers[0], 1]),
    )
    if min(info.object_qpos.values()) < 0 or any(model.body_jntnum[info.object_body[s]] != 1 for s in SIDES):
        raise ValueError("each object body needs exactly one free joint")
    return model, info


def write_scene(cfg: RobotConfig, path: str | Path) -> Path:
    """Write the built-in scene to ``path`` (a starting point for a custom ``mjcf_path``)."""
    p = Path(path)
    p.write_text(build_scene_xml(cfg), encoding="utf-8")
    return p
