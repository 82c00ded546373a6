"""Common Gymnasium environment of the UR7e tasks: model, control loop, observations, safety.

Each task subclasses :class:`UR7eTaskEnv` and provides the scene (``_scene_xml``), the
randomized reset (``_reset_task``), the object features (``_task_features``), the success /
progress / failure evaluation (``_evaluate``) and a closed-loop scripted expert
(``expert_action``) that acts through the same 7-D interface as a policy.

Observation modes (``obs_mode``):

* ``"state"``: ``{"state": proprio + object features}`` (the CPU default);
* ``"pixels"``: ``{"pixels_scene", "pixels_wrist", "state": proprio}``;
* ``"state+pixels"``: both cameras and the full state vector.

Proprio (22 dims): TCP position (3), TCP orientation as the first two columns of its rotation
matrix (6; the continuous 6-D representation of Zhou et al. 2019: a sign-canonicalized
quaternion jumps between ``q`` and ``-q`` wherever its canonical component crosses zero, which
for a tool pointing down happens every few steps), TCP linear velocity (3), TCP angular
velocity (3), gripper width (1), wrist force / 10 N (3), wrist torque / 1 N m (3).

``info`` always carries ``success``, ``progress`` (privileged, never in the observation),
``sim_error``, the task's failure flags and ``instruction``. MuJoCo instability (a solver
warning or a non-finite state) ends the episode as truncated with ``info["sim_error"] =
True`` and returns the last valid observation.

Snapshots: :meth:`UR7eTaskEnv.get_state` / :meth:`UR7eTaskEnv.set_state` save and restore
everything that decides the env's future (physics, controller, step counter, task
bookkeeping, RNG), so that a restored env replays the original trajectory bit for bit; see
:mod:`ur7e_envs.snapshot` for restoring into a wrapped env (``TimeLimit``).
"""

from __future__ import annotations

import abc
import copy
import dataclasses
import logging
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from .control import ACTION_DIM, CartesianController, ControlConfig
from .robot import FINGER_TRAVEL, build_model_xml, solve_ik

__all__ = ["ObsMode", "OBS_MODES", "PROPRIO_DIM", "SNAPSHOT_PHYSICS", "SNAPSHOT_VERSION", "TaskStatus",
           "UR7eTaskEnv", "top_down_mat", "upgrade_quaternion_state"]

logger = logging.getLogger(__name__)

ObsMode = Literal["state", "pixels", "state+pixels"]
OBS_MODES: tuple[str, ...] = ("state", "pixels", "state+pixels")
PROPRIO_DIM = 22
CAMERAS = ("scene_cam", "wrist_cam")
_SIM_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_CONTACTFULL,
    mujoco.mjtWarning.mjWARN_CNSTRFULL,
)
#: the MuJoCo state a snapshot holds: every input of ``mj_step`` (time, qpos, qvel, act,
#: actuator history, qacc_warmstart, ctrl, qfrc_applied, xfrc_applied, eq_active, mocap pose,
#: userdata, plugin state, plastic state)
SNAPSHOT_PHYSICS = mujoco.mjtState.mjSTATE_INTEGRATION
#: layout version of :meth:`UR7eTaskEnv.get_state` dicts
SNAPSHOT_VERSION = 1
#: model sizes a snapshot must match
_SNAPSHOT_SIZES = ("nq", "nv", "nu", "na", "nbody", "ngeom", "nsite", "nmocap", "neq", "nsensordata")
#: mjData arrays computed *from* the state (kinematics, velocities, forces, sensors). Between
#: steps they are those of the last substep's forward pass (one substep older than ``qpos``),
#: and the controller, the task hooks and the experts read them before the next physics step,
#: so a snapshot keeps them as they are instead of recomputing them.
_DERIVED_FIELDS = (
    "xpos", "xquat", "xmat", "xipos", "ximat", "xanchor", "xaxis", "geom_xpos", "geom_xmat",
    "geom_xquat", "site_xpos", "site_xmat", "site_xquat", "cam_xpos", "cam_xmat", "light_xpos",
    "light_xdir", "subtree_com", "cdof", "cinert", "flexvert_xpos", "flexedge_length", "ten_length",
    "actuator_length", "cvel", "cdof_dot", "flexedge_velocity", "ten_velocity", "actuator_velocity",
    "subtree_linvel", "subtree_angmom", "qfrc_bias", "qfrc_spring", "qfrc_damper", "qfrc_gravcomp",
    "qfrc_fluid", "qfrc_passive", "qfrc_actuator", "actuator_force", "act_dot", "qfrc_smooth",
    "qacc_smooth", "qfrc_constraint", "qacc", "cacc", "cfrc_int", "cfrc_ext", "sensordata", "energy",
)


def top_down_mat(yaw: float = 0.0) -> np.ndarray:
    """Rotation of a tool pointing straight down (-z), fingers closing along ``Rz(yaw) @ y``."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def upgrade_quaternion_state(state: np.ndarray) -> np.ndarray:
    """Convert state vectors of the former layout (TCP quaternion ``w, x, y, z`` at ``[3:7]``)
    to the current one (two rotation-matrix columns at ``[3:9]``), over the last axis.

    The conversion is exact: ``q`` and ``-q`` give the same matrix, so states logged before the
    change read as if the current env had produced them.

    Examples:
        >>> old = np.concatenate([[0.1, 0.2, 0.3], [0.0, 1.0, 0.0, 0.0], np.zeros(13)])
        >>> new = upgrade_quaternion_state(old)
        >>> new.shape, new[3:9].tolist()  # tool pointing down: x axis +x, y axis -y
        ((22,), [1.0, 0.0, 0.0, 0.0, -1.0, 0.0])
    """
    state = np.asarray(state)
    if state.shape[-1] < PROPRIO_DIM - 2:
        raise ValueError(f"a former-layout state has >= {PROPRIO_DIM - 2} dims, got {state.shape[-1]}")
    w, x, y, z = (state[..., 3 + i] for i in range(4))
    col0 = [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)]
    col1 = [2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)]
    rot6 = np.stack(col0 + col1, axis=-1).astype(state.dtype)
    return np.concatenate([state[..., :3], rot6, state[..., 7:]], axis=-1)


@dataclass
class TaskStatus:
    """What a task reports after each step.

    Args:
        success: the task's success criterion holds.
        progress: privileged task progress in ``[0, 1]``.
        flags: task failure / stage flags (bools or floats), copied into ``info``.
        unsafe: a safety limit is violated (the simulated operator reacts at once).
    """

    success: bool
    progress: float
    flags: dict[str, Any] = field(default_factory=dict)
    unsafe: bool = False


class UR7eTaskEnv(gym.Env, abc.ABC):
    """Base class of the five UR7e tasks.

    Args:
        obs_mode: ``"state"``, ``"pixels"`` or ``"state+pixels"``.
        image_size: camera resolution (square) in pixel modes.
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the scene camera).
        control: override of the task's :class:`~ur7e_envs.control.ControlConfig`.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 10}
    task_name: ClassVar[str] = "base"
    instruction: ClassVar[str] = ""
    horizon: ClassVar[int] = 100
    default_control: ClassVar[ControlConfig] = ControlConfig()
    task_feature_dim: ClassVar[int] = 0
    #: whether the task needs the gripper button (``False``: the gripper dimension is not part of
    #: :attr:`active_action_dims`, e.g. a tool held for the whole episode)
    uses_gripper: ClassVar[bool] = True
    #: physics steps run in Python one by one and ``_substep`` is called after each
    needs_substep_hook: ClassVar[bool] = False
    #: ``(position, look-at point)`` of the third-person camera (``None``: the default view)
    scene_camera: ClassVar[tuple[tuple[float, float, float], tuple[float, float, float]] | None] = None
    #: task attributes that change during an episode (set in ``_reset_task``, the physics hooks,
    #: ``_evaluate`` or the expert); :meth:`get_state` deep-copies them (``_task_state``)
    _snapshot_attrs: ClassVar[tuple[str, ...]] = ()
    #: MjModel arrays the task rewrites at run time (object placement, welds, visibility);
    #: :meth:`get_state` copies them whole. ``eq_data``: :meth:`activate_weld` rewrites it
    _snapshot_model_fields: ClassVar[tuple[str, ...]] = ("eq_data",)
    #: constructor options a snapshot must match (e.g. ``allow_release``)
    _snapshot_config_attrs: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        obs_mode: ObsMode = "state",
        image_size: int = 128,
        render_mode: str | None = None,
        control: ControlConfig | None = None,
    ):
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {obs_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if int(image_size) < 16:
            raise ValueError(f"image_size must be >= 16, got {image_size}")
        self.obs_mode: str = obs_mode
        self.image_size = int(image_size)
        self.render_mode = render_mode
        self.control = control or self.default_control
        xml = self._scene_xml()
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.model.opt.timestep = self.control.timestep
        self.data = mujoco.MjData(self.model)
        self.controller = CartesianController(self.model, self.data, self.control)
        self._renderer: mujoco.Renderer | None = None
        self._cam_ids = {c: self.model.camera(c).id for c in CAMERAS}
        self._ft_adr = self.model.sensor("wrist_force").adr[0], self.model.sensor("wrist_torque").adr[0]
        self._last_obs: dict[str, np.ndarray] | None = None
        self._status = TaskStatus(False, 0.0)
        self._steps = 0
        self._task_setup()
        # snapshot bookkeeping: the physics state (and rewritable model arrays) before the last
        # substep of the last step, and the physics state at the end of that step
        n_state = mujoco.mj_stateSize(self.model, SNAPSHOT_PHYSICS)
        self._pre_substep = np.zeros(n_state)
        self._pre_substep_model = {k: np.array(getattr(self.model, k)) for k in self._snapshot_model_fields}
        self._step_end = np.zeros(n_state)
        self._replay_valid = False
        state_dim = PROPRIO_DIM + (self.task_feature_dim if obs_mode != "pixels" else 0)
        obs_spaces: dict[str, spaces.Space] = {
            "state": spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
        }
        if obs_mode != "state":
            shape = (self.image_size, self.image_size, 3)
            obs_spaces["pixels_scene"] = spaces.Box(0, 255, shape, np.uint8)
            obs_spaces["pixels_wrist"] = spaces.Box(0, 255, shape, np.uint8)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

    # ------------------------------------------------------------ task hooks
    def _scene_parts(self) -> dict[str, str]:
        """MJCF fragments of the task (keys of :func:`build_model_xml`)."""
        return {}

    def _scene_xml(self) -> str:
        extra = {"scene_camera": self.scene_camera} if self.scene_camera is not None else {}
        return build_model_xml(
            name=self.task_name,
            gains=self.control.gains,
            timestep=self.control.timestep,
            image_size=self.image_size,
            **extra,
            **self._scene_parts(),
        )

    def _task_setup(self) -> None:
        """Cache ids after the model is compiled."""

    @abc.abstractmethod
    def _reset_task(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        """Randomize the scene; return the initial TCP ``(position, rotation, gripper)``."""

    def _after_arm_reset(self, rng: np.random.Generator) -> None:
        """Called once the arm is at its initial pose (e.g. to put an object in the hand)."""

    def _pose_anchor(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(position, rotation)`` the pose limits are measured from (``None``: the reset TCP pose)."""
        return None

    def _task_features(self) -> np.ndarray:
        return np.zeros(0)

    @abc.abstractmethod
    def _evaluate(self) -> TaskStatus:
        """Success, progress, failure flags and safety of the current state."""

    def _before_physics(self, action: np.ndarray) -> None:
        """Called after the action is applied, before the physics steps."""

    def _substep(self) -> None:
        """Called after every physics step when ``needs_substep_hook`` is set."""

    def _after_physics(self) -> None:
        """Called after the physics steps, before evaluation (grasp / latch bookkeeping)."""

    @abc.abstractmethod
    def expert_action(self) -> np.ndarray:
        """The closed-loop scripted expert's action for the current state.

        It must work from any state a policy may leave (the simulated operator takes over
        mid-episode), so it chooses its phase from the current state, not from a timer.
        """

    # --------------------------------------------------------------- helpers
    @property
    def status(self) -> TaskStatus:
        """The task status after the last reset / step."""
        return self._status

    def activate_weld(self, eq_name: str) -> None:
        """Switch on a weld equality, holding body2 at its *current* pose relative to body1."""
        m, d = self.model, self.data
        e = m.equality(eq_name).id
        b1, b2 = m.eq_obj1id[e], m.eq_obj2id[e]
        r1 = d.xmat[b1].reshape(3, 3)
        m.eq_data[e, 0:3] = 0.0
        m.eq_data[e, 3:6] = r1.T @ (d.xpos[b2] - d.xpos[b1])
        q1inv = np.zeros(4)
        mujoco.mju_negQuat(q1inv, d.xquat[b1])
        rel = np.zeros(4)
        mujoco.mju_mulQuat(rel, q1inv, d.xquat[b2])
        m.eq_data[e, 6:10] = rel
        m.eq_data[e, 10] = 1.0
        d.eq_active[e] = 1

    def deactivate_eq(self, eq_name: str) -> None:
        self.data.eq_active[self.model.equality(eq_name).id] = 0

    def eq_is_active(self, eq_name: str) -> bool:
        return bool(self.data.eq_active[self.model.equality(eq_name).id])

    def set_free_body_pose(self, body: str, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
        """Place a free-jointed body and zero its velocity."""
        j = self.model.body(body).jntadr[0]
        qa, va = self.model.jnt_qposadr[j], self.model.jnt_dofadr[j]
        self.data.qpos[qa : qa + 3] = pos
        self.data.qpos[qa + 3 : qa + 7] = quat
        self.data.qvel[va : va + 6] = 0.0

    def contact_force_between(self, geoms_a, geoms_b) -> float:
        """Summed normal force of active contacts between two geom-id sets [N]."""
        a, b = set(np.atleast_1d(geoms_a).tolist()), set(np.atleast_1d(geoms_b).tolist())
        total, f = 0.0, np.zeros(6)
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if c.efc_address < 0:
                continue
            if (c.geom1 in a and c.geom2 in b) or (c.geom1 in b and c.geom2 in a):
                mujoco.mj_contactForce(self.model, self.data, i, f)
                total += f[0]
        return total

    @property
    def active_action_dims(self) -> tuple[int, ...]:
        """Action dimensions the task uses: xyz, the rotations its pose limits leave free
        (limits above :data:`~ur7e_envs.control.ACTIVE_ROT_LIMIT`) and the gripper if it needs it.
        SAC's default target entropy is ``-len(active_action_dims) / 2``."""
        return (0, 1, 2, *self.control.active_rotation_dims, *((6,) if self.uses_gripper else ()))

    @property
    def gripper_closed_command(self) -> bool:
        """Whether the gripper is commanded closed (the action's button state, held)."""
        return self.controller.gripper_command_closed

    # ----------------------------------------------------------- observation
    def _proprio(self) -> np.ndarray:
        c = self.controller
        rot6 = c.tcp_mat[:, :2].T.reshape(6)  # the TCP's x and y axes in the world frame
        fa, ta = self._ft_adr
        ft = np.concatenate([self.data.sensordata[fa : fa + 3] / 10.0, self.data.sensordata[ta : ta + 3]])
        return np.concatenate([c.tcp_pos, rot6, c.tcp_velocity(), [c.gripper_width], ft])

    def _render_cameras(self) -> dict[str, np.ndarray]:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
            flags = self._renderer.scene.flags
            for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                      mujoco.mjtRndFlag.mjRND_SKYBOX):
                flags[f] = 0
            self._vopt = mujoco.MjvOption()
            self._vopt.sitegroup[:] = 0
        out = {}
        for key, cam in (("pixels_scene", "scene_cam"), ("pixels_wrist", "wrist_cam")):
            self._renderer.update_scene(self.data, camera=self._cam_ids[cam], scene_option=self._vopt)
            out[key] = self._renderer.render().copy()
        return out

    def _observation(self) -> dict[str, np.ndarray]:
        proprio = self._proprio()
        if self.obs_mode == "pixels":
            state = proprio
        else:
            state = np.concatenate([proprio, np.asarray(self._task_features(), dtype=np.float64)])
        obs: dict[str, np.ndarray] = {"state": state.astype(np.float32)}
        if self.obs_mode != "state":
            obs.update(self._render_cameras())
        return obs

    def _info(self, sim_error: bool = False) -> dict[str, Any]:
        s = self._status
        info = {
            "success": bool(s.success),
            "progress": float(np.clip(s.progress, 0.0, 1.0)),
            "unsafe": bool(s.unsafe),
            "sim_error": bool(sim_error),
            "instruction": self.instruction,
        }
        info.update(s.flags)
        return info

    # ------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.eq_active[:] = m.eq_active0
        pos, mat, gripper = self._reset_task(rng)
        solve_ik(m, d, pos, mat)
        d.qvel[:] = 0.0
        fq = self.controller.finger_qadr
        d.qpos[fq] = FINGER_TRAVEL if gripper > 0 else 0.0
        mujoco.mj_forward(m, d)
        self.controller.reset_target(gripper)
        self._after_arm_reset(rng)
        mujoco.mj_forward(m, d)
        anchor = self._pose_anchor()
        if anchor is not None:
            self.controller.set_anchor(*anchor)
        self._steps = 0
        self._replay_valid = False  # the derived data are those of mj_forward at this state
        self._status = self._evaluate()
        self._last_obs = self._observation()
        return self._last_obs, self._info()

    def _record_last_substep(self) -> None:
        """Keep the physics state (and rewritable model arrays) the last substep starts from."""
        mujoco.mj_getState(self.model, self.data, self._pre_substep, SNAPSHOT_PHYSICS)
        for k, v in self._pre_substep_model.items():
            np.copyto(v, getattr(self.model, k))

    def _physics(self) -> bool:
        """Run one control period; returns True if the simulation became unstable."""
        m, d = self.model, self.data
        before = [d.warning[w].number for w in _SIM_WARNINGS]
        n = self.control.substeps
        if self.needs_substep_hook:
            for i in range(n):
                if i == n - 1:
                    self._record_last_substep()
                mujoco.mj_step(m, d)
                self._substep()
        else:
            if n > 1:
                mujoco.mj_step(m, d, nstep=n - 1)
            self._record_last_substep()
            mujoco.mj_step(m, d)
        unstable = any(d.warning[w].number > b for w, b in zip(_SIM_WARNINGS, before))
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            unstable = True
        return unstable

    def step(self, action):
        if self._last_obs is None:
            raise RuntimeError("call reset() before step()")
        a = self.controller.apply(action)
        self._before_physics(a)
        sim_error = self._physics()
        if sim_error:
            self._replay_valid = False
            logger.warning("%s: MuJoCo instability at step %d; episode truncated", self.task_name, self._steps)
            return self._last_obs_copy(), 0.0, False, True, self._info(sim_error=True)
        self._after_physics()
        mujoco.mj_getState(self.model, self.data, self._step_end, SNAPSHOT_PHYSICS)
        self._replay_valid = True
        self._steps += 1
        self._status = self._evaluate()
        obs = self._observation()
        if not all(np.isfinite(v).all() for v in obs.values() if v.dtype.kind == "f"):
            logger.warning("%s: non-finite observation at step %d; episode truncated", self.task_name, self._steps)
            return self._last_obs_copy(), 0.0, False, True, self._info(sim_error=True)
        self._last_obs = obs
        success = bool(self._status.success)
        return obs, float(success), success, False, self._info()

    def last_observation(self) -> dict[str, np.ndarray]:
        """A copy of the current observation (after ``reset``, ``step`` or :meth:`set_state`).

        Examples:
            >>> import ur7e_envs
            >>> env = ur7e_envs.make("Reach").unwrapped
            >>> obs, _ = env.reset(seed=0)
            >>> bool((env.last_observation()["state"] == obs["state"]).all())
            True
        """
        if self._last_obs is None:
            raise RuntimeError("call reset() or set_state() before last_observation()")
        return self._last_obs_copy()

    def _last_obs_copy(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self._last_obs.items()}

    # -------------------------------------------------------------- snapshot
    def _task_state(self) -> dict[str, Any]:
        """The task's bookkeeping for :meth:`get_state`: deep copies of :attr:`_snapshot_attrs`.

        Override (extending ``super()``'s dict) for state that is not a plain attribute.
        """
        return {k: copy.deepcopy(getattr(self, k)) for k in self._snapshot_attrs}

    def _set_task_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`_task_state` dict (deep-copied, so the snapshot stays reusable)."""
        for k in self._snapshot_attrs:
            setattr(self, k, copy.deepcopy(state[k]))

    def _snapshot_config(self) -> dict[str, Any]:
        """Construction options that change the dynamics or the observation."""
        cfg: dict[str, Any] = {"control": dataclasses.asdict(self.control)}
        if self.obs_mode != "state":
            cfg["image_size"] = self.image_size
        cfg.update({k: copy.deepcopy(getattr(self, k)) for k in self._snapshot_config_attrs})
        return cfg

    def get_state(self) -> dict[str, Any]:
        """Snapshot of everything that decides the env's future, as a plain picklable dict.

        Restoring it with :meth:`set_state` and stepping with the same actions reproduces the
        original observations, rewards, ``terminated`` / ``truncated`` and ``info`` exactly
        (and the scripted expert's actions). The dict holds copies (numpy arrays, Python
        scalars, dicts); stepping or mutating the env afterwards does not change it.

        Contents: ``physics`` (``mj_getState`` with :data:`SNAPSHOT_PHYSICS`: time, qpos, qvel,
        act, qacc_warmstart, ctrl, applied forces, eq_active, mocap pose, userdata, plugin
        state); ``model`` (the MjModel arrays the task rewrites at run time, e.g. weld
        ``eq_data``, object placement and visibility); ``derived`` (kinematics, velocities and
        sensors as the last physics step left them, one substep older than ``qpos``);
        ``last_substep`` (the state that substep started from, to recompute its contacts; ``None``
        after a reset); ``controller`` (pose-limit anchor; its target and gripper command are the
        mocap pose and ``ctrl``); ``steps``, ``status``, ``last_obs``; ``rng`` (``np_random``'s
        bit generator state); ``task_state`` (the task's bookkeeping, :meth:`_task_state`); and
        what :meth:`set_state` checks: ``version``, ``task``, ``obs_mode``, ``sizes`` (nq, nv,
        nmocap, neq, ...) and ``config`` (control parameters, task options).

        It covers this env only: wrappers keep their own state (``TimeLimit``'s elapsed steps:
        use :func:`ur7e_envs.snapshot.capture` / :func:`~ur7e_envs.snapshot.restore`; the
        simulated operator's state is not included).

        Returns:
            The snapshot dict.

        Raises:
            RuntimeError: before the first :meth:`reset`.

        Examples:
            >>> import ur7e_envs
            >>> env = ur7e_envs.make("Reach").unwrapped
            >>> _ = env.reset(seed=0)
            >>> snap = env.get_state()
            >>> a = [0.5, 0.0, -0.5, 0.0, 0.0, 0.0, 0.0]
            >>> first = [env.step(a)[0]["state"] for _ in range(3)]
            >>> env.set_state(snap)
            >>> again = [env.step(a)[0]["state"] for _ in range(3)]
            >>> all((x == y).all() for x, y in zip(first, again)), snap["task"], snap["steps"]
            (True, 'Reach', 0)
        """
        if self._last_obs is None:
            raise RuntimeError("call reset() before get_state()")
        m, d = self.model, self.data
        physics = np.zeros(mujoco.mj_stateSize(m, SNAPSHOT_PHYSICS))
        mujoco.mj_getState(m, d, physics, SNAPSHOT_PHYSICS)
        # the last substep can be recomputed if nothing touched the state since the step
        replay = self._replay_valid and np.array_equal(physics, self._step_end)
        rng = None
        if self._np_random is not None:
            bg = self._np_random.bit_generator
            rng = {"bit_generator": type(bg).__name__, "state": copy.deepcopy(bg.state),
                   "seed": copy.deepcopy(getattr(self, "_np_random_seed", None))}
        return {
            "version": SNAPSHOT_VERSION,
            "task": self.task_name,
            "obs_mode": self.obs_mode,
            "sizes": {k: int(getattr(m, k)) for k in _SNAPSHOT_SIZES},
            "config": self._snapshot_config(),
            "physics_spec": int(SNAPSHOT_PHYSICS),
            "physics": physics,
            "model": {k: np.array(getattr(m, k)) for k in self._snapshot_model_fields},
            "last_substep": (
                {"physics": self._pre_substep.copy(),
                 "model": {k: v.copy() for k, v in self._pre_substep_model.items()}}
                if replay else None
            ),
            "derived": {k: np.array(getattr(d, k)) for k in _DERIVED_FIELDS if hasattr(d, k)},
            "controller": self.controller.get_state(),
            "steps": int(self._steps),
            "status": dataclasses.asdict(self._status),  # deep copy
            "last_obs": {k: v.copy() for k, v in self._last_obs.items()},
            "rng": rng,
            "task_state": self._task_state(),
        }

    def _snapshot_problems(self, state: Any) -> list[str]:
        """Why ``state`` cannot be restored into this env (empty: it can)."""
        keys = ("version", "task", "obs_mode", "sizes", "config", "physics_spec", "physics", "model",
                "last_substep", "derived", "controller", "steps", "status", "last_obs", "rng", "task_state")
        if not isinstance(state, dict) or any(k not in state for k in keys):
            missing = [k for k in keys if not isinstance(state, dict) or k not in state]
            return [f"not a get_state() dict (missing {', '.join(missing)})"]
        m = self.model
        out = []
        if state["version"] != SNAPSHOT_VERSION:
            out.append(f"layout version {state['version']!r} (this code reads {SNAPSHOT_VERSION})")
        if state["task"] != self.task_name:
            out.append(f"task {state['task']!r} (this env: {self.task_name!r})")
        if state["obs_mode"] != self.obs_mode:
            out.append(f"obs_mode {state['obs_mode']!r} (this env: {self.obs_mode!r})")
        for k in _SNAPSHOT_SIZES:
            if state["sizes"].get(k) != int(getattr(m, k)):
                out.append(f"model size {k}={state['sizes'].get(k)} (this env: {int(getattr(m, k))})")
        n = mujoco.mj_stateSize(m, SNAPSHOT_PHYSICS)
        if state["physics_spec"] != int(SNAPSHOT_PHYSICS) or np.shape(state["physics"]) != (n,):
            out.append(f"physics state spec {state['physics_spec']} / size {np.shape(state['physics'])} "
                       f"(this env: {int(SNAPSHOT_PHYSICS)} / ({n},))")
        cfg = self._snapshot_config()
        for k in sorted(set(cfg) | set(state["config"])):
            if state["config"].get(k) != cfg.get(k):
                out.append(f"config {k}={state['config'].get(k)!r} (this env: {cfg.get(k)!r})")
        if set(state["model"]) != set(self._snapshot_model_fields):
            out.append(f"model fields {sorted(state['model'])} (this env: {sorted(self._snapshot_model_fields)})")
        for k, v in {**state["model"], **state["derived"]}.items():
            cur = getattr(m, k, None) if k in state["model"] else getattr(self.data, k, None)
            if cur is None or np.shape(v) != np.shape(cur):
                out.append(f"array {k} of shape {np.shape(v)} (this env: {np.shape(cur) if cur is not None else 'none'})")
        return out

    def set_state(self, state: dict[str, Any]) -> None:
        """Put the env back into a :meth:`get_state` snapshot.

        The env may have been reset with another seed, stepped, or never reset: afterwards
        :meth:`step` continues exactly as it did from the snapshot. The snapshot is copied, not
        referenced, so it can be restored any number of times. Physics: ``mj_setState`` of the
        snapshot's state, then its derived arrays (kinematics, sensors as the last step left
        them) and contacts (the last substep's forward pass recomputed from the state it
        started from; ``mj_forward`` for a snapshot taken right after a reset).

        Args:
            state: a dict returned by :meth:`get_state` of an env of the same task, obs mode,
                model and configuration (possibly pickled and loaded).

        Raises:
            ValueError: the snapshot does not fit this env (another task, obs mode, model size,
                control configuration or task option; the message names each mismatch).

        Examples:
            >>> import ur7e_envs
            >>> env = ur7e_envs.make("Reach").unwrapped
            >>> _ = env.reset(seed=0); _ = env.step(env.expert_action())
            >>> snap = env.get_state()
            >>> other = ur7e_envs.make("Reach").unwrapped; _ = other.reset(seed=1)
            >>> other.set_state(snap)
            >>> a = env.expert_action()
            >>> bool((env.step(a)[0]["state"] == other.step(a)[0]["state"]).all())
            True
            >>> ur7e_envs.make("PickEggplant").unwrapped.set_state(snap)  # doctest: +ELLIPSIS
            Traceback (most recent call last):
            ...
            ValueError: PickEggplant.set_state: the snapshot does not fit this env: task 'Reach' (this env: 'PickEggplant'); ...
        """
        problems = self._snapshot_problems(state)
        if problems:
            raise ValueError(f"{self.task_name}.set_state: the snapshot does not fit this env: " + "; ".join(problems))
        m, d = self.model, self.data
        last = state["last_substep"]
        if last is not None:
            # recompute the last substep's forward pass from the state it started from: it
            # rebuilds the contacts and constraint forces (arena data no array copy restores)
            self._set_model_arrays(last["model"])
            mujoco.mj_setState(m, d, np.ascontiguousarray(last["physics"], dtype=np.float64), SNAPSHOT_PHYSICS)
            mujoco.mj_forward(m, d)
        self._set_model_arrays(state["model"])
        mujoco.mj_setState(m, d, np.ascontiguousarray(state["physics"], dtype=np.float64), SNAPSHOT_PHYSICS)
        if last is None:
            mujoco.mj_forward(m, d)
        for k, v in state["derived"].items():
            getattr(d, k)[...] = v
        self.controller.set_state(state["controller"])
        self._steps = int(state["steps"])
        self._status = TaskStatus(**copy.deepcopy(state["status"]))
        self._last_obs = {k: np.array(v) for k, v in state["last_obs"].items()}
        rng = state["rng"]
        if rng is None:
            self._np_random = None
        else:
            gen = np.random.Generator(getattr(np.random, rng["bit_generator"])())
            gen.bit_generator.state = copy.deepcopy(rng["state"])
            self._np_random = gen
            self._np_random_seed = copy.deepcopy(rng["seed"])
        self._set_task_state(state["task_state"])
        # a get_state() right away gives an equivalent snapshot
        if last is not None:
            self._pre_substep[:] = last["physics"]
            for k, v in self._pre_substep_model.items():
                np.copyto(v, last["model"][k])
        mujoco.mj_getState(m, d, self._step_end, SNAPSHOT_PHYSICS)
        self._replay_valid = last is not None

    def _set_model_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        for k, v in arrays.items():
            getattr(self.model, k)[...] = v

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._render_cameras()["pixels_scene"]

    def render_cameras(self) -> dict[str, np.ndarray]:
        """Both camera images (``pixels_scene``, ``pixels_wrist``), whatever the obs mode."""
        return self._render_cameras()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
