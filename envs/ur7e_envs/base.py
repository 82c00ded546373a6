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
``sim_error``, the task's failure flags, ``failure`` and ``instruction``. ``failure`` is
``True`` when any of the task's discrete failure events (:attr:`UR7eTaskEnv.FAILURE_FLAGS`,
a subset of its flags) holds on the step (the labels of the FA-RL baseline's failure
predictor, :mod:`uniintervene_trl.data.failure_events`). MuJoCo instability (a solver
warning or a non-finite state) ends the episode as truncated with ``info["sim_error"] =
True`` and returns the last valid observation.

Snapshots: ``get_state()`` / ``set_state()`` (:class:`~ur7e_envs.snapshot.SnapshotMixin`) save
and restore everything that decides the env's future (physics, controller, step counter, task
bookkeeping, RNG), so that a restored env replays the original trajectory bit for bit; see
:mod:`ur7e_envs.snapshot` for restoring into a wrapped env (``TimeLimit``).
"""

from __future__ import annotations

import abc
import logging
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from .control import ACTION_DIM, CartesianController, ControlConfig
from .robot import FINGER_TRAVEL, build_model_xml, solve_ik
from .rotations import top_down_mat
from .snapshot import SNAPSHOT_PHYSICS, SNAPSHOT_VERSION, SnapshotMixin
from .types import CAMERAS, OBS_MODES, PIXEL_KEYS, STATE_KEY, ObsMode

__all__ = ["HeldToolTaskEnv", "ObsMode", "OBS_MODES", "PROPRIO_DIM", "SNAPSHOT_PHYSICS", "SNAPSHOT_VERSION",
           "TaskStatus", "UR7eTaskEnv", "top_down_mat", "upgrade_quaternion_state"]

logger = logging.getLogger(__name__)

PROPRIO_DIM = 22
_SIM_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_CONTACTFULL,
    mujoco.mjtWarning.mjWARN_CNSTRFULL,
)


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


class UR7eTaskEnv(SnapshotMixin, gym.Env, abc.ABC):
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
    #: ``(start, stop)`` of the task frame's origin, a world position, in the task features (the
    #: object the task is about: eggplant, tube port, RAM slot, wipe region, towel centroid);
    #: the full state's index is ``PROPRIO_DIM + start``. ``None``: no task frame.
    task_frame_features: ClassVar[tuple[int, int] | None] = None
    #: whether the task needs the gripper button (``False``: the gripper dimension is not part of
    #: :attr:`active_action_dims`, e.g. a tool held for the whole episode)
    uses_gripper: ClassVar[bool] = True
    #: physics steps run in Python one by one and ``_substep`` is called after each
    needs_substep_hook: ClassVar[bool] = False
    #: the task's discrete failure events: the boolean flags whose OR is ``info["failure"]``
    FAILURE_FLAGS: ClassVar[tuple[str, ...]] = ()
    #: ``(position, look-at point)`` of the third-person camera (``None``: the default view)
    scene_camera: ClassVar[tuple[tuple[float, float, float], tuple[float, float, float]] | None] = None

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
        self._init_snapshot()
        state_dim = PROPRIO_DIM + (self.task_feature_dim if obs_mode != "pixels" else 0)
        obs_spaces: dict[str, spaces.Space] = {
            STATE_KEY: spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
        }
        if obs_mode != "state":
            shape = (self.image_size, self.image_size, 3)
            for key in PIXEL_KEYS:
                obs_spaces[key] = spaces.Box(0, 255, shape, np.uint8)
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
        for key, cam in zip(PIXEL_KEYS, CAMERAS):
            self._renderer.update_scene(self.data, camera=self._cam_ids[cam], scene_option=self._vopt)
            out[key] = self._renderer.render().copy()
        return out

    def _observation(self) -> dict[str, np.ndarray]:
        proprio = self._proprio()
        if self.obs_mode == "pixels":
            state = proprio
        else:
            state = np.concatenate([proprio, np.asarray(self._task_features(), dtype=np.float64)])
        obs: dict[str, np.ndarray] = {STATE_KEY: state.astype(np.float32)}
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
        info["failure"] = any(bool(s.flags.get(k, False)) for k in self.FAILURE_FLAGS)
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
        # a copy: callers (TorchRL's GymWrapper) convert the returned dict's arrays in place
        return self._last_obs_copy(), self._info()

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
        return self._last_obs_copy(), float(success), success, False, self._info()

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


class HeldToolTaskEnv(UR7eTaskEnv):
    """Base class of the tasks whose tool starts in the closed hand (plug, RAM module, eraser).

    By default the hand stays closed on the tool whatever the gripper command (HIL-SERL's
    ``GripperCloseEnv``), so the gripper is not an action dimension of the task; with
    ``allow_release=True`` an opening command lets go of it (each task defines how).

    Args:
        obs_mode, image_size, render_mode, control: as :class:`UR7eTaskEnv`.
        allow_release: an opening gripper command releases the tool.
    """

    _snapshot_config_attrs: ClassVar[tuple[str, ...]] = ("allow_release",)

    def __init__(self, obs_mode: ObsMode = "state", image_size: int = 128, render_mode: str | None = None,
                 control: ControlConfig | None = None, *, allow_release: bool = False):
        self.allow_release = bool(allow_release)
        super().__init__(obs_mode=obs_mode, image_size=image_size, render_mode=render_mode, control=control)

    @property
    def uses_gripper(self) -> bool:  # type: ignore[override]
        """The gripper matters only if opening it releases the tool (``allow_release``)."""
        return self.allow_release
