"""Rerun recordings of episodes: both camera streams, the TCP path in 3D, progress over time.

Nothing in TorchRL integrates rerun (notes/torchrl.md section 7), so this module writes
``.rrd`` files directly with a ``rerun.RecordingStream``. Open them with ``rerun file.rrd``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "INTERVENER_STYLE",
    "EpisodeRecorder",
    "EpisodeViews",
    "WorkspaceLimits",
    "episode_frames",
    "read_recording",
    "recording_entities",
]


class EpisodeRecorder:
    """Writes episodes to a rerun ``.rrd`` file.

    Each episode is logged under ``<prefix>/`` (e.g. ``PickEggplant/seed_0``) on the
    ``step`` timeline: camera images as JPEG (``cameras/<name>``), the TCP position as a
    growing point trail and, at the end, a 3D line strip (``tcp_path``), and scalars such as
    ``progress`` (``scalars/<name>``).

    Args:
        path: output ``.rrd`` file (parent folders are created).
        application_id: rerun application id.
        jpeg_quality: JPEG quality of the camera streams (``None`` stores raw images).

    Examples:
        >>> import tempfile, numpy as np
        >>> with tempfile.TemporaryDirectory() as d:
        ...     rec = EpisodeRecorder(f"{d}/demo.rrd")
        ...     rec.log_step("task/seed_0", 0, images={"scene": np.zeros((8, 8, 3), np.uint8)},
        ...                  tcp_pos=np.zeros(3), scalars={"progress": 0.0})
        ...     rec.end_episode("task/seed_0")
        ...     rec.close()
        ...     os.path.getsize(f"{d}/demo.rrd") > 0
        True
    """

    def __init__(self, path: str, application_id: str = "uniintervene_trl", jpeg_quality: int | None = 80):
        import rerun as rr

        self._rr = rr
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self.path = path
        self.jpeg_quality = jpeg_quality
        self.stream = rr.RecordingStream(application_id.replace("/", "_"))
        self.stream.save(path)
        self._paths: dict[str, list[np.ndarray]] = {}

    def log_step(
        self,
        prefix: str,
        step: int,
        *,
        images: Mapping[str, np.ndarray] | None = None,
        tcp_pos: np.ndarray | None = None,
        scalars: Mapping[str, float] | None = None,
    ) -> None:
        """Log one step of an episode."""
        rr, s = self._rr, self.stream
        s.set_time("step", sequence=int(step))
        for name, img in (images or {}).items():
            im = rr.Image(np.ascontiguousarray(img))
            s.log(f"{prefix}/cameras/{name}", im.compress(jpeg_quality=self.jpeg_quality) if self.jpeg_quality else im)
        if tcp_pos is not None:
            trail = self._paths.setdefault(prefix, [])
            trail.append(np.asarray(tcp_pos, dtype=np.float32).copy())
            s.log(f"{prefix}/tcp", rr.Points3D([trail[-1]], radii=0.006))
        for name, value in (scalars or {}).items():
            s.log(f"{prefix}/scalars/{name}", rr.Scalars(float(value)))

    def end_episode(self, prefix: str, color=(30, 144, 255)) -> None:
        """Log the episode's whole TCP path as a 3D line strip."""
        trail = self._paths.pop(prefix, [])
        if len(trail) >= 2:
            self.stream.log(f"{prefix}/tcp_path", self._rr.LineStrips3D([np.stack(trail)], colors=[color]), static=True)

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()


# ---------------------------------------------------------------------------- episode views
#: who acted, by :class:`~ur7e_envs.types.Intervener` value: (name, RGB colour)
INTERVENER_STYLE: dict[int, tuple[str, tuple[int, int, int]]] = {
    0: ("policy", (31, 119, 180)),
    1: ("agentic", (255, 127, 14)),
    2: ("human", (214, 39, 40)),
}


@dataclass(frozen=True)
class WorkspaceLimits:
    """The TCP's position limits of a task: the workspace box and the pose-limit box around its anchor.

    Args:
        low: lower corner of the workspace box (world frame) [m].
        high: upper corner of the workspace box [m].
        anchor_box: ``(low, high)`` offsets of the pose-limit box from the anchor, or ``None``.
        anchor: the episode's anchor the pose limits are measured from (``None``: not known).
        anchor_at_reset: without ``anchor``, whether the anchor is the episode's first TCP
            position (the envs' default; a task may anchor at its goal instead, see
            ``ur7e_envs.control``): then the box is drawn around it, else not at all.

    Examples:
        >>> lim = WorkspaceLimits((0.3, -0.2, 0.0), (0.6, 0.2, 0.3), ((-0.05,) * 3, (0.05,) * 3))
        >>> lim.pose_box(np.array([0.5, 0.0, 0.1]))[1].round(2).tolist()
        [0.55, 0.05, 0.15]
    """

    low: tuple[float, float, float]
    high: tuple[float, float, float]
    anchor_box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    anchor: tuple[float, float, float] | None = None
    anchor_at_reset: bool = True

    @classmethod
    def of_env(cls, env: Any) -> WorkspaceLimits:
        """The limits of a task env's current episode, its anchor included.

        Args:
            env: a Gymnasium task env, a wrapper of one, or a TorchRL env of one (after a reset).
        """
        from ..envs import gym_env_of

        base = env.unwrapped if hasattr(env, "unwrapped") and hasattr(env.unwrapped, "controller") \
            else gym_env_of(env).unwrapped
        ctrl = base.controller
        box = ctrl.config.anchor_box
        return cls(tuple(map(float, ctrl.low)), tuple(map(float, ctrl.high)),
                   None if box is None else (tuple(map(float, box[0])), tuple(map(float, box[1]))),
                   tuple(map(float, ctrl.anchor_pos)))

    def pose_box(self, first_tcp: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``(min, max)`` corners of the pose-limit box of an episode that started at ``first_tcp`` (``None``: unknown)."""
        if self.anchor_box is None or (self.anchor is None and not self.anchor_at_reset):
            return None
        anchor = np.asarray(self.anchor if self.anchor is not None else first_tcp, dtype=np.float64)
        lo = np.maximum(anchor + np.asarray(self.anchor_box[0]), self.low)
        hi = np.minimum(anchor + np.asarray(self.anchor_box[1]), self.high)
        return lo, hi


def _array(td: Any, key: Any, default: Any = None) -> np.ndarray | None:
    if key in td.keys(True, True):
        return td.get(key).detach().cpu().numpy()
    return default


def episode_frames(trajectory: Any, cameras: Mapping[str, np.ndarray] | None = None) -> dict[str, Any]:
    """Per-step arrays of one ``[T]`` episode (a TorchRL rollout, or a collected, tagged episode).

    States ``s = 0..T`` (``o_0`` .. ``o_T``) and steps ``t = 0..T-1`` (the action taken from
    ``o_t``) share one index: arrays over states have ``T + 1`` rows, arrays over steps ``T``.

    Args:
        trajectory: the ``[T]`` TensorDict (root ``o_t``, ``"next"`` ``o_{t+1}``).
        cameras: camera name -> ``[T+1, H, W, 3]`` frames rendered beside the rollout (e.g. by
            :func:`~uniintervene_trl.trainers.evaluate_policy`); default: the pixel observations.

    Returns:
        ``tcp`` ``[T+1, 3]`` (the first three state dims, the TCP position); ``value`` and
        ``progress`` ``[T+1]`` (NaN where the data has none; progress is privileged); per step
        ``intervener`` ``[T]`` (0 policy, 1 agentic, 2 human), ``action`` ``[T, A]`` (executed),
        ``intervention_score`` (``s_int``), ``trigger_score``, ``r_hat`` (the risk head's raw
        ``R_hat``), ``risk`` (``sigmoid(R_hat)``), ``fired`` and ``goal_index`` (-1: none); and
        ``images``, camera name -> ``[T+1, H, W, 3]`` when the observations hold pixels.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> T = 4
        >>> td = TensorDict({"observation": torch.zeros(T, 5), "action": torch.zeros(T, 7),
        ...                  "next": TensorDict({"observation": torch.ones(T, 5),
        ...                                      "intervener": torch.tensor([[0], [1], [1], [2]])}, [T])}, [T])
        >>> f = episode_frames(td)
        >>> f["tcp"].shape, f["intervener"].tolist(), bool(np.isnan(f["value"]).all())
        ((5, 3), [0, 1, 1, 2], True)
    """
    from .._keys import GOAL_INDEX_KEY, INTERVENER_KEY, PIXEL_KEYS

    T = trajectory.shape[0]
    nan_steps, nan_states = np.full(T, np.nan), np.full(T + 1, np.nan)

    def states(key: Any) -> np.ndarray | None:
        root, nxt = _array(trajectory, key), _array(trajectory, ("next", key))
        if nxt is None:
            return None if root is None else np.concatenate([root, root[-1:]])
        first = root[:1] if root is not None else np.full_like(nxt[:1], np.nan, dtype=np.float64)
        return np.concatenate([first, nxt])

    def steps(key: Any, default: np.ndarray = nan_steps) -> np.ndarray:
        out = _array(trajectory, ("next", key))
        return default if out is None else out.reshape(T, -1)[:, 0].astype(np.float64)

    obs = states("observation")
    # who acted at step t is reported under "next" (a raw rollout's root holds step t - 1's, carried
    # by step_mdp; tagged data copies it to the root, see data.replay.tag_transitions)
    who = _array(trajectory, ("next", INTERVENER_KEY))
    if who is None:
        who = _array(trajectory, INTERVENER_KEY, np.zeros((T, 1)))
    value = states("value")
    progress = states("progress")
    r_hat = steps("risk")
    frames: dict[str, Any] = {
        "tcp": obs.reshape(T + 1, -1)[:, :3].astype(np.float32),
        "value": nan_states if value is None else value.reshape(T + 1, -1)[:, 0].astype(np.float64),
        "progress": nan_states if progress is None else progress.reshape(T + 1, -1)[:, 0].astype(np.float64),
        "intervener": who.reshape(T, -1)[:, 0].astype(np.int64),
        "action": _array(trajectory, "action").reshape(T, -1).astype(np.float32),
        "intervention_score": steps("intervention_score"),
        "trigger_score": steps("trigger_score"),
        "r_hat": r_hat,
        "risk": 1.0 / (1.0 + np.exp(-r_hat)),
        "fired": steps("agentic_fired", np.zeros(T)).astype(bool),
        "goal_index": steps(GOAL_INDEX_KEY, np.full(T, -1.0)).astype(np.int64),
        "images": {},
    }
    for key in PIXEL_KEYS:
        img = states(key)
        if img is not None:
            frames["images"][key.removeprefix("pixels_")] = img.astype(np.uint8)
    for name, stack in (cameras or {}).items():
        if len(stack) != T + 1:
            raise ValueError(f"camera {name!r}: {len(stack)} frames for {T} steps (expected T + 1)")
        frames["images"][name] = np.asarray(stack, dtype=np.uint8)
    return frames


class EpisodeViews(EpisodeRecorder):
    """Rerun views of HIL episodes: cameras, TCP path and limits, critic, who acted, recovery goals and chunks.

    Per episode, under ``<prefix>/`` on the ``step`` timeline (``step`` = state ``o_t`` and the
    action taken from it):

    * ``cameras/<name>``: both cameras (when the episode has images);
    * ``world/``: ``workspace`` and ``pose_limits`` (boxes), ``tcp`` (the TCP now, coloured by who
      acted), ``tcp_path`` (the whole path, one strip per stretch of one intervener), ``goal``
      (the retrieved goal's TCP) and ``chunk`` (the TCP path the chunk executed), both shown
      while the chunk runs;
    * ``critic/``: ``value`` (``V(o_t)``), ``intervention_score`` (``s_int``), ``trigger_score``,
      ``r_hat``, ``risk`` (``sigmoid(R_hat)``) and ``threshold``;
    * ``intervener``: a state timeline (policy / agentic / human in three colours);
    * ``privileged/progress``: the simulator's task progress (never an input of any model);
    * ``recovery/``: when a chunk starts, ``goal/observation`` (the goal's state vector, a bar
      chart), ``goal/image`` (the goal's scene camera: from a memory built from pixel
      observations, or rendered by ``goal_images`` for a state-mode memory), ``goal/info``
      (memory index, goal value, source episode and step) and ``chunk`` (the ``H x A`` actions
      the chunk executed, a tensor); cleared when the chunk ends.

    :meth:`close` sends a blueprint laying the views out (one tab per episode) into the
    recording and saves it beside it (``<path>.rbl``).

    Args:
        path: output ``.rrd`` file.
        application_id: rerun application id.
        limits: the task's :class:`WorkspaceLimits` (``None``: no boxes).
        memory: the :class:`~uniintervene_trl.recovery.RecoveryMemory` the goal indices refer to.
        goal_images: renders a goal's cameras from its memory index
            (:class:`~uniintervene_trl.viz.GoalImages`), for memories without images.
        threshold: ``tau_int`` drawn on the critic plot (``None``: none).
        jpeg_quality: JPEG quality of the camera streams (``None``: raw).
        max_tabs: episodes that get a blueprint tab (all are recorded).

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> T = 6
        >>> td = TensorDict({"observation": torch.rand(T, 5), "action": torch.zeros(T, 7),
        ...                  "next": TensorDict({"observation": torch.rand(T, 5),
        ...                                      "intervener": torch.tensor([[0], [1], [1], [0], [2], [2]]),
        ...                                      "agentic_fired": torch.tensor([[0], [1], [0], [0], [0], [0]]).bool(),
        ...                                      }, [T])}, [T])
        >>> with tempfile.TemporaryDirectory() as d:
        ...     views = EpisodeViews(f"{d}/ep.rrd", limits=WorkspaceLimits((0, 0, 0), (1, 1, 1)))
        ...     views.log_episode("Reach/episode_0", episode_frames(td))
        ...     views.close()
        ...     sorted(e for e in recording_entities(f"{d}/ep.rrd") if e.startswith("/Reach/episode_0/world"))
        ['/Reach/episode_0/world/chunk', '/Reach/episode_0/world/goal', '/Reach/episode_0/world/tcp', '/Reach/episode_0/world/tcp_path', '/Reach/episode_0/world/workspace']
    """

    def __init__(self, path: str, application_id: str = "uniintervene_trl", *, limits: WorkspaceLimits | None = None,
                 memory: Any = None, goal_images: Any = None, threshold: float | None = 0.5,
                 jpeg_quality: int | None = 80, max_tabs: int = 12):
        super().__init__(path, application_id, jpeg_quality)
        self.application_id = application_id.replace("/", "_")
        self.limits = limits
        self.memory = memory
        self.goal_images = goal_images
        self.threshold = threshold
        self.max_tabs = max_tabs
        self.episodes: list[tuple[str, tuple[str, ...]]] = []  # (prefix, camera names)

    @classmethod
    def for_task(cls, path: str, task: str, *, env_kwargs: Mapping[str, Any] | None = None,
                 **kwargs: Any) -> EpisodeViews:
        """Views of ``task`` episodes, with the task's workspace and pose limits (read from a probe env).

        The pose-limit box of a task anchored at each episode's goal is drawn only where
        :meth:`log_episode` gets that episode's limits.

        Args:
            path: output ``.rrd`` file.
            task: the task name.
            env_kwargs: the task constructor arguments of the episodes.
            **kwargs: more :class:`EpisodeViews` arguments (``memory``, ``threshold``, ...).
        """
        from ..envs import gym_env_of, make_env

        probe = make_env(task, "state", **dict(env_kwargs or {}))
        try:
            probe.reset()
            limits = WorkspaceLimits.of_env(probe)
            at_reset = bool(np.allclose(limits.anchor, gym_env_of(probe).unwrapped.controller.tcp_pos, atol=1e-6))
        finally:
            probe.close()
        return cls(path, limits=dataclasses.replace(limits, anchor=None, anchor_at_reset=at_reset), **kwargs)

    def record_training(self, trainer: Any, every: int = 25) -> None:
        """Log every ``every``-th training episode of a :class:`~uniintervene_trl.trainers.HILTrainer`.

        Episodes are logged from the collected data (``<task>/<method>/seed_<s>/episode_<n>``):
        cameras only where the observation mode has pixels.
        """
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        cfg = trainer.config
        prefix = f"{cfg.task}/{cfg.method}/seed_{cfg.seed}"

        def hook(episode: Any, row: Mapping[str, Any]) -> None:
            if int(row["episode"]) % every == 0:
                self.log_episode(f"{prefix}/episode_{int(row['episode'])}", episode_frames(episode))

        trainer.episode_hooks.append(hook)

    def log_episode(self, prefix: str, frames: Mapping[str, Any], *, limits: WorkspaceLimits | None = None,
                    step_offset: int = 0) -> None:
        """Log one episode (the arrays of :func:`episode_frames`) under ``prefix``.

        Args:
            prefix: the entity prefix (e.g. ``PickEggplant/uniintervene/episode_0``).
            frames: the episode's arrays.
            limits: this episode's limits (e.g. ``WorkspaceLimits.of_env(env)`` after its rollout);
                default: the views' own.
            step_offset: added to every step.
        """
        rr, s = self._rr, self.stream
        prefix = prefix.strip("/")
        tcp = np.asarray(frames["tcp"], dtype=np.float32)
        who = np.asarray(frames["intervener"], dtype=np.int64)
        T = who.shape[0]
        if tcp.shape[0] != T + 1:
            raise ValueError(f"episode {prefix!r}: {tcp.shape[0]} TCP positions for {T} steps (expected T + 1)")
        self._log_static(prefix, tcp, who, limits or self.limits)
        images = frames.get("images") or {}
        fired = np.asarray(frames.get("fired", np.zeros(T, bool)), dtype=bool)
        goals = np.asarray(frames.get("goal_index", np.full(T, -1)), dtype=np.int64)
        action = np.asarray(frames["action"], dtype=np.float32)
        for t in range(T + 1):
            s.set_time("step", sequence=step_offset + t)
            for name, stack in images.items():
                im = rr.Image(np.ascontiguousarray(stack[t]))
                s.log(f"{prefix}/cameras/{name}", im.compress(jpeg_quality=self.jpeg_quality) if self.jpeg_quality
                      else im)
            actor = int(who[min(t, T - 1)])
            s.log(f"{prefix}/world/tcp", rr.Points3D([tcp[t]], radii=0.008,
                                                     colors=[INTERVENER_STYLE.get(actor, ("?", (128,) * 3))[1]]))
            for name in ("value", "progress"):
                v = float(np.asarray(frames.get(name, [np.nan] * (T + 1)))[t])
                if np.isfinite(v):
                    s.log(f"{prefix}/{'privileged' if name == 'progress' else 'critic'}/{name}", rr.Scalars(v))
            if t == T:
                break
            if t == 0 or who[t] != who[t - 1]:
                s.log(f"{prefix}/intervener", rr.StateChange(state=INTERVENER_STYLE.get(actor, (str(actor),))[0]))
            for name in ("intervention_score", "trigger_score", "r_hat", "risk"):
                v = float(np.asarray(frames.get(name, [np.nan] * T))[t])
                if np.isfinite(v):
                    s.log(f"{prefix}/critic/{name}", rr.Scalars(v))
            if self.threshold is not None:
                s.log(f"{prefix}/critic/threshold", rr.Scalars(float(self.threshold)))
            if fired[t]:
                self._log_chunk(prefix, t, tcp, who, fired, action, int(goals[t]), step_offset)
        self.episodes.append((prefix, tuple(images)))

    def _log_static(self, prefix: str, tcp: np.ndarray, who: np.ndarray, limits: WorkspaceLimits | None) -> None:
        rr, s = self._rr, self.stream
        states = [name for name, _ in INTERVENER_STYLE.values()]
        s.log(f"{prefix}/intervener", rr.StateConfiguration(
            values=states, labels=states, colors=[c for _, c in INTERVENER_STYLE.values()]), static=True)
        for name, color in (("value", (31, 119, 180)), ("intervention_score", (44, 160, 44)),
                            ("trigger_score", (23, 190, 207)), ("r_hat", (148, 103, 189)),
                            ("risk", (227, 119, 194)), ("threshold", (127, 127, 127))):
            s.log(f"{prefix}/critic/{name}", rr.SeriesLines(colors=[color], names=[name]), static=True)
        s.log(f"{prefix}/privileged/progress", rr.SeriesLines(colors=[(140, 86, 75)], names=["progress (privileged)"]),
              static=True)
        if limits is not None:
            lo, hi = np.asarray(limits.low), np.asarray(limits.high)
            s.log(f"{prefix}/world/workspace", rr.Boxes3D(mins=[lo], sizes=[hi - lo], colors=[(150, 150, 150)],
                                                          labels=["workspace"]), static=True)
            box = limits.pose_box(tcp[0])
            if box is not None:
                s.log(f"{prefix}/world/pose_limits", rr.Boxes3D(mins=[box[0]], sizes=[box[1] - box[0]],
                                                                colors=[(230, 200, 0)], labels=["pose limits"]),
                      static=True)
        strips, colors = [], []
        for start, stop in _stretches(who):
            strips.append(tcp[start:stop + 1])
            colors.append(INTERVENER_STYLE.get(int(who[start]), ("?", (128,) * 3))[1])
        if strips:
            s.log(f"{prefix}/world/tcp_path", rr.LineStrips3D(strips, colors=colors, radii=0.002), static=True)

    def _log_chunk(self, prefix: str, t: int, tcp: np.ndarray, who: np.ndarray, fired: np.ndarray,
                   action: np.ndarray, goal: int, step_offset: int) -> None:
        """The chunk that starts at step ``t``: its executed TCP path and actions, and its goal."""
        rr, s = self._rr, self.stream
        stop = t + 1
        while stop < len(who) and who[stop] == 1 and not fired[stop]:  # until the next chunk or takeover
            stop += 1
        s.log(f"{prefix}/world/chunk", rr.LineStrips3D([tcp[t:stop + 1]], colors=[INTERVENER_STYLE[1][1]],
                                                        radii=0.004))
        s.log(f"{prefix}/recovery/chunk", rr.Tensor(action[t:stop], dim_names=["step", "action"]))
        # the chunk's views disappear when it ends (a takeover, the policy, or the next chunk replaces them)
        s.set_time("step", sequence=step_offset + stop)
        for entity in ("world/chunk", "world/goal", "recovery/chunk", "recovery/goal"):
            s.log(f"{prefix}/{entity}", rr.Clear(recursive=True))
        s.set_time("step", sequence=step_offset + t)
        if self.memory is None or goal < 0 or goal >= len(self.memory):
            return
        entry = self.memory.entries[goal]
        g = entry.get("goal")
        state = g.get("observation").detach().cpu().numpy().reshape(-1)
        s.log(f"{prefix}/recovery/goal/observation", rr.BarChart(state))
        s.log(f"{prefix}/world/goal", rr.Points3D([state[:3]], radii=0.012, colors=[(44, 160, 44)], labels=["goal"]))
        image = None
        for key in g.keys():
            if isinstance(key, str) and key.startswith("pixels"):
                image = np.ascontiguousarray(g.get(key).detach().cpu().numpy().astype(np.uint8))
                break
        info = [f"memory entry {goal} of {len(self.memory)}"]
        if image is None and self.goal_images is not None:
            cams = self.goal_images(goal)
            if cams:
                image = cams.get("scene", next(iter(cams.values())))
                dev = getattr(self.goal_images, "deviation", {}).get(goal)
                info.append("image: its source episode replayed" + (f" (state within {dev:.1e})" if dev is not None
                                                                    else ""))
            else:
                info.append("image: none (the replay of its source episode drifted)")
        if image is not None:
            im = rr.Image(image)
            s.log(f"{prefix}/recovery/goal/image", im.compress(jpeg_quality=self.jpeg_quality) if self.jpeg_quality
                  else im)
        for name in ("value_start", "value_goal", "t", "episode_id"):
            if name in entry.keys():
                info.append(f"{name}: {float(entry.get(name).reshape(-1)[0]):.3g}")
        s.log(f"{prefix}/recovery/goal/info", rr.TextDocument("\n".join(info)))

    def blueprint(self) -> Any:
        """The layout: per episode a tab with cameras, the 3-D view, the critic / timeline / progress plots, recovery."""
        rrb = self._rr.blueprint
        tabs = []
        for prefix, cameras in self.episodes[: self.max_tabs]:
            left = [rrb.Spatial2DView(origin=f"{prefix}/cameras/{c}", name=c) for c in cameras]
            middle = rrb.Vertical(
                rrb.TimeSeriesView(origin=f"{prefix}/critic", name="value, s_int, R_hat, risk"),
                rrb.StateTimelineView(origin=f"{prefix}/intervener", name="who acted"),
                rrb.TimeSeriesView(origin=f"{prefix}/privileged", name="progress (privileged)"),
                row_shares=[3, 1, 2])
            recovery = rrb.Vertical(
                rrb.Spatial2DView(origin=f"{prefix}/recovery/goal/image", name="retrieved goal"),
                rrb.BarChartView(origin=f"{prefix}/recovery/goal/observation", name="goal observation"),
                rrb.TensorView(origin=f"{prefix}/recovery/chunk", name="executed chunk"),
                rrb.TextDocumentView(origin=f"{prefix}/recovery/goal/info", name="goal"))
            cols = ([rrb.Vertical(*left)] if left else []) + [
                rrb.Spatial3DView(origin=f"{prefix}/world", name="TCP path and limits"), middle, recovery]
            tabs.append(rrb.Horizontal(*cols, name=prefix))
        return rrb.Blueprint(rrb.Tabs(*tabs) if tabs else rrb.Spatial3DView(), collapse_panels=True)

    def close(self) -> None:
        """Send and save the blueprint, then flush and close the recording."""
        bp = self.blueprint()
        self.stream.send_blueprint(bp)
        base, _ = os.path.splitext(self.path)
        bp.save(self.application_id, base + ".rbl")
        super().close()


def _stretches(who: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each stretch of one value in ``who``."""
    if len(who) == 0:
        return []
    edges = np.flatnonzero(np.diff(who)) + 1
    starts = np.r_[0, edges]
    stops = np.r_[edges, len(who)]
    return list(zip(starts.tolist(), stops.tolist()))


# ---------------------------------------------------------------------------- reading back
def read_recording(path: str) -> dict[str, dict[str, list]]:
    """The data of an ``.rrd`` file through rerun's own reader (``rerun.chunk.RrdReader``).

    Returns:
        entity path -> column name -> one value per logged row, aligned across the columns of an
        entity (``None`` where a row has no value of a column: e.g. a static row's ``step``, or
        the rows of an ``rr.Clear``). Image blobs are ``bytes``.

    Examples:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d:
        ...     rec = EpisodeRecorder(f"{d}/a.rrd")
        ...     rec.log_step("ep", 0, scalars={"progress": 0.5}); rec.close()
        ...     read_recording(f"{d}/a.rrd")["/ep/scalars/progress"]["Scalars:scalars"]
        [[0.5]]
    """
    from rerun.chunk import RrdReader

    if not os.path.isfile(path):
        raise FileNotFoundError(f"no recording at {path!r}")
    out: dict[str, dict[str, list]] = {}
    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        entity = str(chunk.entity_path)
        cols = out.setdefault(entity, {})
        have, n = rows.get(entity, 0), batch.num_rows
        names = [name for name in batch.schema.names if name not in ("rerun.controls.RowId", "log_time")]
        for name in names:
            values = batch.column(name).to_pylist()
            if name.endswith(":blob"):
                values = [_blob(v) for v in values]
            cols.setdefault(name, [None] * have).extend(values)
        for name, values in cols.items():  # columns this chunk lacks: None, so the rows stay aligned
            if name not in names:
                values.extend([None] * n)
        rows[entity] = have + n
    return out


def _blob(value: Any) -> bytes | None:
    """One row of a blob column (a batch of one blob, or the blob's bytes) as ``bytes``."""
    if value is None:
        return None
    if value and isinstance(value[0], list):
        value = value[0]
    return bytes(value)


def recording_entities(path: str) -> list[str]:
    """The entity paths of an ``.rrd`` file (rerun's reader), sorted."""
    return sorted(e for e in read_recording(path) if not e.startswith("/__"))
