"""The simulated UR7e arm: MJCF generated from the DH table, gripper, cameras, scene assembly.

UR7e has the UR5e's kinematics and link masses (it is a payload re-rating of the UR5e;
see ``../shared/notes/mujoco.md`` section 1). The arm is built from primitive geometry
straight from the DH table, so no mesh assets are needed:

* body ``i`` carries joint ``i`` about its local z axis;
* the child of body ``i`` sits at ``(a_i, 0, d_i)`` rotated by ``Rx(alpha_i)``
  (the standard DH transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``).

The world frame is the robot base frame turned 180 degrees about z (as in MuJoCo
Menagerie's UR5e), so that the arm's zero configuration reaches along +x, over the table.
The table top is the plane z = 0; the base stands on it.

The gripper is a 2F-85-sized parallel jaw: two slide fingers with 42.5 mm travel each
(85 mm stroke), coupled by a joint equality and driven by one position actuator with a
capped grip force. The ``tcp`` site lies between the finger pads; ``wrist_cam`` looks
along the tool axis and ``scene_cam`` is a fixed third-person camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = [
    "DH_A",
    "DH_D",
    "DH_ALPHA",
    "LINK_MASSES",
    "JOINT_NAMES",
    "ARM_BODIES",
    "GRIPPER_STROKE",
    "TCP_OFFSET",
    "HOME_QPOS",
    "ImpedanceGains",
    "dh_forward_kinematics",
    "build_model_xml",
    "camera_xyaxes",
    "solve_ik",
]

# UR5e / UR7e DH table (universal-robots.com, "DH parameters for calculations of kinematics").
DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
LINK_MASSES = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
JOINT_NAMES = (
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
)
ARM_BODIES = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
# Joint limits (ur_description joint_limits.yaml): +-360 deg, elbow +-180 deg.
JOINT_RANGES = ((-2 * math.pi, 2 * math.pi),) * 2 + ((-math.pi, math.pi),) + ((-2 * math.pi, 2 * math.pi),) * 3
# Size-3 drives (base, shoulder, elbow) and size-1 wrists.
JOINT_ARMATURE = (0.1, 0.1, 0.1, 0.05, 0.05, 0.05)
JOINT_DAMPING = (2.0, 2.0, 2.0, 0.5, 0.5, 0.5)

GRIPPER_STROKE = 0.085  # 2F-85: 85 mm between open pads
FINGER_TRAVEL = GRIPPER_STROKE / 2
TCP_OFFSET = 0.135  # flange -> tcp (between the pads), along the tool axis
GRIPPER_MASS = 0.9  # 2F-85 is ~0.9 kg

# A configuration with the tool pointing straight down over the table (tcp ~ (0.45, 0, 0.25)).
HOME_QPOS = (0.0, -1.9, 1.9, -1.571, -1.571, 0.0)

# Collision bits: 1 = static world (table), 2 = arm links, 4 = objects, fixtures and gripper.
_TABLE = 'contype="1" conaffinity="7"'
_ARM = 'contype="2" conaffinity="0"'
_GRIP = 'contype="4" conaffinity="5"'


@dataclass(frozen=True)
class ImpedanceGains:
    """Gains of the MuJoCo-native Cartesian impedance (site actuators + refsite).

    Args:
        stiffness: translational stiffness K [N/m].
        damping: translational damping [N s/m].
        force_cap: per-axis force limit [N]; with the target held within
            ``max_pos_error`` of the TCP this caps the contact force.
        rot_stiffness: rotational stiffness [N m/rad].
        rot_damping: rotational damping [N m s/rad].
        torque_cap: per-axis torque limit [N m].
        grip_force: gripper actuator force limit [N].
    """

    stiffness: float = 1000.0
    damping: float = 80.0
    force_cap: float = 25.0
    rot_stiffness: float = 60.0
    rot_damping: float = 6.0
    torque_cap: float = 10.0
    grip_force: float = 40.0


def camera_xyaxes(pos, lookat, up=(0.0, 0.0, 1.0)) -> str:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``lookat`` (cameras look along -z)."""
    pos, lookat, up = (np.asarray(v, dtype=np.float64) for v in (pos, lookat, up))
    fwd = lookat - pos
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return " ".join(f"{v:.5f}" for v in (*x, *y))


def _rx_quat(alpha: float) -> str:
    return f"{math.cos(alpha / 2):.12g} {math.sin(alpha / 2):.12g} 0 0"


def dh_forward_kinematics(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Analytic forward kinematics of the flange in the world frame.

    Args:
        q: joint angles, shape ``[6]``.

    Returns:
        ``(position [3], rotation matrix [3, 3])`` of the flange (tool0) frame.

    Examples:
        >>> p, R = dh_forward_kinematics(np.zeros(6))
        >>> bool(np.allclose(p, [0.8172, 0.2329, 0.0628], atol=1e-4))
        True
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (6,):
        raise ValueError(f"q must have shape (6,), got {q.shape}")
    # world = base turned by pi about z
    T = np.diag([-1.0, -1.0, 1.0, 1.0])
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        A = np.array(
            [
                [ct, -st * ca, st * sa, DH_A[i] * ct],
                [st, ct * ca, -ct * sa, DH_A[i] * st],
                [0.0, sa, ca, DH_D[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ A
    return T[:3, 3].copy(), T[:3, :3].copy()


def _link_geoms(i: int) -> str:
    """Capsule from the joint axis to the next frame, plus a joint housing cylinder."""
    a, d = DH_A[i], DH_D[i]
    r = 0.06 if i < 3 else 0.045
    mass = LINK_MASSES[i]
    s = (
        f'<inertial pos="{a / 2:.6g} 0 {d / 2:.6g}" mass="{mass}" '
        f'diaginertia="{0.01 * mass:.4g} {0.01 * mass:.4g} {0.01 * mass:.4g}"/>'
        f'<geom type="cylinder" pos="0 0 {0.1 if i == 0 else 0:.3g}" size="{r:.3g} {r:.3g}" '
        f'rgba="0.35 0.55 0.75 1" {_ARM}/>'
    )
    if abs(a) > 1e-9:
        s += (
            f'<geom type="capsule" fromto="0 0 0 {a:.6g} 0 0" size="{r * 0.75:.3g}" '
            f'rgba="0.75 0.78 0.8 1" {_ARM}/>'
        )
    if abs(d) > 1e-9 and i != 5:
        s += (
            f'<geom type="capsule" fromto="0 0 0 0 0 {d * 0.9:.6g}" size="{r * 0.75:.3g}" '
            f'rgba="0.75 0.78 0.8 1" {_ARM}/>'
        )
    return s


def _gripper_xml(pad_friction: str = "1.5 0.02 0.001") -> str:
    """2F-85-sized parallel-jaw gripper mounted on the flange; tool axis = local +z."""
    half = FINGER_TRAVEL
    pad_z = TCP_OFFSET
    return f"""
<body name="gripper" pos="0 0 0" gravcomp="1">
  <inertial pos="0 0 0.05" mass="{GRIPPER_MASS}" diaginertia="0.002 0.002 0.001"/>
  <site name="ft_site" pos="0 0 0" size="0.005" group="4"/>
  <geom name="coupling" type="cylinder" pos="0 0 0.008" size="0.038 0.008" rgba="0.15 0.15 0.15 1" {_GRIP}/>
  <geom name="palm" type="box" pos="0 0 0.05" size="0.03 0.045 0.034" rgba="0.2 0.2 0.22 1" {_GRIP}/>
  <camera name="wrist_cam" pos="0.06 0 0.08" xyaxes="{camera_xyaxes((0.06, 0, 0.08), (0.0, 0, 0.32), up=(1, 0, 0))}" fovy="75"/>
  <site name="tcp" pos="0 0 {pad_z}" size="0.004" rgba="1 0 0 1" group="4"/>
  <body name="finger_left" pos="0 {half + 0.008:.5f} 0.106" gravcomp="1">
    <joint name="finger_left" type="slide" axis="0 -1 0" range="0 {half}" damping="5" armature="0.01"/>
    <inertial pos="0 0 0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
    <geom name="finger_left" type="box" pos="0 0.004 0.02" size="0.011 0.004 0.024" rgba="0.25 0.25 0.27 1" {_GRIP}/>
    <geom name="pad_left" type="box" pos="0 -0.004 {pad_z - 0.106:.4f}" size="0.010 0.004 0.016"
          rgba="0.1 0.1 0.1 1" friction="{pad_friction}" condim="4" solref="0.01 1" solimp="0.95 0.99 0.001" priority="1" {_GRIP}/>
  </body>
  <body name="finger_right" pos="0 {-(half + 0.008):.5f} 0.106" gravcomp="1">
    <joint name="finger_right" type="slide" axis="0 1 0" range="0 {half}" damping="5" armature="0.01"/>
    <inertial pos="0 0 0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
    <geom name="finger_right" type="box" pos="0 -0.004 0.02" size="0.011 0.004 0.024" rgba="0.25 0.25 0.27 1" {_GRIP}/>
    <geom name="pad_right" type="box" pos="0 0.004 {pad_z - 0.106:.4f}" size="0.010 0.004 0.016"
          rgba="0.1 0.1 0.1 1" friction="{pad_friction}" condim="4" solref="0.01 1" solimp="0.95 0.99 0.001" priority="1" {_GRIP}/>
  </body>
</body>"""


def _arm_xml(gripper: str) -> str:
    s = '<body name="base" pos="0 0 0" quat="0 0 0 1" gravcomp="1">'
    s += (
        '<inertial pos="0 0 0.03" mass="4.0" diaginertia="0.01 0.01 0.01"/>'
        f'<geom type="cylinder" pos="0 0 0.03" size="0.075 0.03" rgba="0.2 0.2 0.22 1" {_ARM}/>'
    )
    close = 1
    parent_a, parent_d, parent_alpha = 0.0, 0.0, 0.0
    for i in range(6):
        pos = f"{parent_a:.6g} 0 {parent_d:.6g}"
        lo, hi = JOINT_RANGES[i]
        s += (
            f'<body name="{ARM_BODIES[i]}" pos="{pos}" quat="{_rx_quat(parent_alpha)}" gravcomp="1">'
            f'<joint name="{JOINT_NAMES[i]}" axis="0 0 1" range="{lo:.6g} {hi:.6g}" '
            f'armature="{JOINT_ARMATURE[i]}" damping="{JOINT_DAMPING[i]}"/>'
        )
        s += _link_geoms(i)
        close += 1
        parent_a, parent_d, parent_alpha = DH_A[i], DH_D[i], DH_ALPHA[i]
    s += (
        f'<body name="flange" pos="{parent_a:.6g} 0 {parent_d:.6g}" quat="{_rx_quat(parent_alpha)}" gravcomp="1">'
        '<inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>'
    )
    s += gripper
    s += "</body>"  # flange
    s += "</body>" * close
    return s


def _impedance_actuators(g: ImpedanceGains) -> str:
    s = ""
    for i in range(6):
        gear = ["0"] * 6
        gear[i] = "1"
        if i < 3:
            k, dmp, cap = g.stiffness, g.damping, g.force_cap
        else:
            k, dmp, cap = g.rot_stiffness, g.rot_damping, g.torque_cap
        s += (
            f'<general name="imp_{"xyzabc"[i]}" site="tcp" refsite="target_site" gear="{" ".join(gear)}" '
            f'biastype="affine" gainprm="{k}" biasprm="0 {-k} {-dmp}" ctrllimited="true" ctrlrange="-1 1" '
            f'forcelimited="true" forcerange="{-cap} {cap}"/>'
        )
    kp = 400.0
    s += (
        f'<general name="gripper" joint="finger_left" biastype="affine" gainprm="{kp}" '
        f'biasprm="0 {-kp} -20" ctrllimited="true" ctrlrange="0 {FINGER_TRAVEL}" '
        f'forcelimited="true" forcerange="{-g.grip_force} {g.grip_force}"/>'
    )
    return s


def build_model_xml(
    *,
    name: str = "ur7e",
    worldbody: str = "",
    assets: str = "",
    equality: str = "",
    contact: str = "",
    sensors: str = "",
    actuators: str = "",
    extensions: str = "",
    gains: ImpedanceGains | None = None,
    timestep: float = 0.002,
    integrator: str = "implicitfast",
    image_size: int = 128,
    scene_camera: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (1.3, -0.75, 0.85),
        (0.42, 0.0, 0.12),
    ),
    table_friction: str = "0.8 0.005 0.0001",
    extra_option: str = "",
) -> str:
    """Assemble the full MJCF of a task scene: table, UR7e + gripper, cameras and task parts.

    The arm is driven by six ``general`` site actuators on ``tcp`` with ``refsite`` on the
    mocap body ``target`` (MuJoCo-native Cartesian impedance, notes/mujoco.md section 2),
    every body has ``gravcomp="1"``; rendering is tuned for CPU (no shadows, MSAA, skybox or
    reflections).

    Args:
        name: model name.
        worldbody: task bodies, inserted in ``<worldbody>``.
        assets: task ``<asset>`` children.
        equality: task ``<equality>`` children.
        contact: task ``<contact>`` children (pairs, excludes).
        sensors: task ``<sensor>`` children.
        actuators: task ``<actuator>`` children (after the arm's seven).
        extensions: top-level elements (e.g. ``<deformable>``).
        gains: Cartesian impedance gains of the task.
        timestep: physics step [s].
        integrator: MuJoCo integrator.
        image_size: offscreen buffer size (max camera resolution).
        scene_camera: ``(position, look-at point)`` of the fixed third-person camera.
        table_friction: friction of the table plane.
        extra_option: extra ``<option>`` attributes.

    Returns:
        The MJCF string.

    Examples:
        >>> m = mujoco.MjModel.from_xml_string(build_model_xml())
        >>> m.nu, m.nmocap
        (7, 1)
    """
    g = gains or ImpedanceGains()
    size = max(int(image_size), 64)
    arm = _arm_xml(_gripper_xml())
    return f"""<mujoco model="{name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="{integrator}" cone="elliptic" impratio="10" {extra_option}/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{size}" offheight="{size}"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <rgba haze="0 0 0 0"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.62 0.58 0.52" rgb2="0.58 0.54 0.48" width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="8 8" reflectance="0"/>
    {assets}
  </asset>
  {extensions}
  <worldbody>
    <light name="top" pos="0.4 0 1.5" dir="0 0 -1" castshadow="false" diffuse="0.5 0.5 0.5"/>
    <geom name="table" type="plane" size="1.5 1.5 0.05" material="table" friction="{table_friction}" {_TABLE}/>
    <camera name="scene_cam" pos="{" ".join(map(str, scene_camera[0]))}" xyaxes="{camera_xyaxes(*scene_camera)}" fovy="50"/>
    <body name="target" mocap="true" pos="0.45 0 0.25">
      <site name="target_site" size="0.006" rgba="0 1 0 0.4" group="4"/>
    </body>
    {arm}
    {worldbody}
  </worldbody>
  <equality>
    <joint name="finger_coupling" joint1="finger_right" joint2="finger_left" polycoef="0 1 0 0 0"/>
    {equality}
  </equality>
  <contact>
    <exclude body1="finger_left" body2="finger_right"/>
    <exclude body1="world" body2="shoulder_link"/>
    {contact}
  </contact>
  <actuator>
    {_impedance_actuators(g)}
    {actuators}
  </actuator>
  <sensor>
    <force name="wrist_force" site="ft_site"/>
    <torque name="wrist_torque" site="ft_site"/>
    {sensors}
  </sensor>
</mujoco>"""


def solve_ik(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    target_pos: np.ndarray,
    target_mat: np.ndarray,
    *,
    site: str = "tcp",
    q_init: np.ndarray | None = None,
    iters: int = 60,
    damping: float = 1e-3,
    tol: float = 1e-6,
) -> np.ndarray:
    """Damped-least-squares IK of the arm's six joints for a site pose (used at reset).

    Works on ``data`` in place (its ``qpos`` is overwritten); returns the arm joint angles.

    Args:
        model: the compiled model.
        data: scratch data; arm joints are written.
        target_pos: desired site position ``[3]``.
        target_mat: desired site rotation ``[3, 3]``.
        site: site name.
        q_init: initial arm joints (default: :data:`HOME_QPOS`).
        iters: maximum Gauss-Newton iterations.
        damping: DLS damping.
        tol: stop when the pose error norm is below this.
    """
    sid = model.site(site).id
    qadr = np.array([model.joint(n).qposadr[0] for n in JOINT_NAMES])
    dadr = np.array([model.joint(n).dofadr[0] for n in JOINT_NAMES])
    data.qpos[qadr] = HOME_QPOS if q_init is None else q_init
    jp = np.zeros((3, model.nv))
    jr = np.zeros((3, model.nv))
    quat_t = np.zeros(4)
    mujoco.mju_mat2Quat(quat_t, np.asarray(target_mat, dtype=np.float64).reshape(9))
    quat_c = np.zeros(4)
    quat_e = np.zeros(4)
    neg = np.zeros(4)
    rot_err = np.zeros(3)
    for _ in range(iters):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err_p = np.asarray(target_pos) - data.site_xpos[sid]
        mujoco.mju_mat2Quat(quat_c, data.site_xmat[sid])
        mujoco.mju_negQuat(neg, quat_c)
        mujoco.mju_mulQuat(quat_e, quat_t, neg)
        mujoco.mju_quat2Vel(rot_err, quat_e, 1.0)
        err = np.concatenate([err_p, rot_err])
        if np.linalg.norm(err) < tol:
            break
        mujoco.mj_jacSite(model, data, jp, jr, sid)
        J = np.vstack([jp[:, dadr], jr[:, dadr]])
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        data.qpos[qadr] += dq
    return data.qpos[qadr].copy()
