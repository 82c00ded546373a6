"""Intervention-tagged replay: a demo buffer and an online buffer, HIL-SERL routing.

Every stored transition carries ``action`` (the EXECUTED action, what SAC trains on),
``policy_action`` (what the learner's policy proposed) and ``intervener`` (0 policy,
1 agentic recovery, 2 human) at the root, next to the usual TorchRL keys.
:func:`tag_transitions` puts collected env data (whose tags live under ``"next"``, as read
from the env info) into that form.

:class:`InterventionReplayBuffer` follows HIL-SERL (``train_rlpd.py``): every online
transition goes to the online buffer and human-takeover transitions also go to the demo
buffer, which is pre-filled with the demonstrations. Batches are drawn
``demo_fraction`` from the demo buffer and the rest from the online buffer (RLPD 50/50 by
default), through :class:`torchrl.data.OfflineToOnlineReplayBuffer`.
"""

from __future__ import annotations

import json
import os
import tempfile
from typing import Literal

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import OfflineToOnlineReplayBuffer

from .._keys import ACTION_KEY, EXECUTED_ACTION_KEY, INTERVENER_KEY, POLICY_ACTION_KEY, Intervener
from .._utils import atomic_dir

__all__ = ["POLICY", "AGENT", "HUMAN", "Intervener", "tag_transitions", "InterventionReplayBuffer"]

#: the ``intervener`` tags (members of :class:`~uniintervene_trl._keys.Intervener`)
POLICY, AGENT, HUMAN = Intervener.POLICY, Intervener.AGENT, Intervener.HUMAN


def tag_transitions(
    data: TensorDictBase,
    *,
    executed_key: NestedKey = ("next", EXECUTED_ACTION_KEY),
    policy_action_key: NestedKey = ("next", POLICY_ACTION_KEY),
    intervener_key: NestedKey = ("next", INTERVENER_KEY),
) -> TensorDictBase:
    """Write the per-transition tags at the root: ``action`` = executed action, etc.

    The env reports, for the transition t -> t+1, the executed action, the policy's action
    and who acted under ``"next"`` (they are read from the info of that step). This sets
    ``data["action"]``, ``data["policy_action"]`` and ``data["intervener"]`` from them, in
    place, and returns ``data``.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"action": torch.zeros(2, 7), "next": {
        ...     "executed_action": torch.ones(2, 7), "policy_action": torch.zeros(2, 7),
        ...     "intervener": torch.tensor([[0], [2]])}}, [2])
        >>> tag_transitions(td)["action"][:, 0].tolist(), td["intervener"].squeeze(-1).tolist()
        ([1.0, 1.0], [0, 2])
    """
    keys = data.keys(True, True)
    if executed_key in keys:
        data.set(ACTION_KEY, data.get(executed_key).to(data.get(ACTION_KEY).dtype))
    if policy_action_key in keys:
        data.set(POLICY_ACTION_KEY, data.get(policy_action_key))
    elif POLICY_ACTION_KEY not in keys:
        data.set(POLICY_ACTION_KEY, data.get(ACTION_KEY).clone())
    if intervener_key in keys:
        data.set(INTERVENER_KEY, data.get(intervener_key).to(torch.int64))
    elif INTERVENER_KEY not in keys:
        data.set(INTERVENER_KEY, torch.full((*data.shape, 1), int(Intervener.POLICY), dtype=torch.int64))
    return data


def _storage(kind: str, capacity: int, scratch_dir: str | None):
    if kind == "memory":
        return LazyTensorStorage(capacity)
    if kind == "disk":
        return LazyMemmapStorage(capacity, scratch_dir=scratch_dir)
    raise ValueError(f"storage must be 'memory' or 'disk', got {kind!r}")


class InterventionReplayBuffer:
    """Demo + online replay with HIL-SERL routing of human takeovers and mixed sampling.

    Args:
        capacity: capacity of each of the two buffers (transitions).
        batch_size: default sample size.
        demo_fraction: fraction of each batch drawn from the demo buffer (HIL-SERL: 0.5).
            0 or 1 sample from one buffer only.
        storage: ``"memory"`` (``LazyTensorStorage``) or ``"disk"``
            (``LazyMemmapStorage`` under ``scratch_dir``).
        scratch_dir: folder of the disk storage (``<scratch_dir>/demo``, ``/online``).
        route_to_demo: interveners whose transitions are also added to the demo buffer
            (HIL-SERL: human takeovers only).
        demo_only: interveners (among ``route_to_demo``) whose transitions go to the demo
            buffer only, not to the online buffer (default none: HIL-SERL adds takeovers to
            both, so most of each batch is then operator data).

    Examples:
        >>> from tensordict import TensorDict
        >>> rb = InterventionReplayBuffer(capacity=100, batch_size=8)
        >>> demo = TensorDict({"observation": torch.zeros(10, 3), "intervener": torch.full((10, 1), 2)}, [10])
        >>> rb.add_demos(demo)
        >>> online = TensorDict({"observation": torch.ones(10, 3),
        ...                      "intervener": torch.tensor([0] * 8 + [2] * 2)[:, None]}, [10])
        >>> rb.extend(online)
        >>> len(rb.demo), len(rb.online)
        (12, 10)
        >>> rb.demo[10:12]["observation"][:, 0].tolist()  # the two human steps, routed
        [1.0, 1.0]
        >>> rb.sample().shape  # 4 from the demo buffer, then 4 online
        torch.Size([8])
    """

    def __init__(
        self,
        capacity: int = 200_000,
        batch_size: int = 256,
        demo_fraction: float = 0.5,
        storage: Literal["memory", "disk"] = "memory",
        scratch_dir: str | None = None,
        route_to_demo: tuple[int, ...] = (HUMAN,),
        intervener_key: NestedKey = INTERVENER_KEY,
        demo_only: tuple[int, ...] = (),
    ):
        if not 0.0 <= demo_fraction <= 1.0:
            raise ValueError(f"demo_fraction must be in [0, 1], got {demo_fraction}")
        if capacity < 1 or batch_size < 1:
            raise ValueError("capacity and batch_size must be >= 1")
        if storage == "disk" and scratch_dir is None:
            scratch_dir = tempfile.mkdtemp(prefix="uniintervene_rb_")
        self.capacity, self.batch_size, self.storage_kind = capacity, batch_size, storage
        self.scratch_dir = scratch_dir
        self.demo_fraction = float(demo_fraction)
        self.route_to_demo = tuple(route_to_demo)
        self.demo_only = tuple(demo_only)
        if not set(self.demo_only) <= set(self.route_to_demo):
            raise ValueError(f"demo_only {self.demo_only} must be among route_to_demo {self.route_to_demo}: "
                             "their transitions would be stored nowhere")
        self.intervener_key = intervener_key
        sub = (lambda name: os.path.join(scratch_dir, name)) if scratch_dir else (lambda name: None)
        self.demo = ReplayBuffer(storage=_storage(storage, capacity, sub("demo")))
        self.online = ReplayBuffer(storage=_storage(storage, capacity, sub("online")))
        self._mixer = None
        if 0.0 < self.demo_fraction < 1.0:
            self._mixer = OfflineToOnlineReplayBuffer(
                self.demo, online_storage=self.online.storage, offline_fraction=self.demo_fraction,
                batch_size=batch_size,
            )
            self._mixer._online_buffer = self.online  # one online buffer, shared

    def __len__(self) -> int:
        return len(self.demo) + len(self.online)

    def add_demos(self, data: TensorDictBase) -> None:
        """Add demonstration transitions to the demo buffer."""
        data = data.reshape(-1)
        if data.numel():
            self.demo.extend(data)

    def extend(self, data: TensorDictBase) -> None:
        """Add online transitions; those of ``route_to_demo`` interveners also go to the demo buffer
        (and only there for ``demo_only`` interveners)."""
        data = data.reshape(-1)
        if not data.numel():
            return
        if self.intervener_key not in data.keys(True, True):
            raise KeyError(
                f"online transitions need an {self.intervener_key!r} tag (see tag_transitions)"
            )
        tag = data.get(self.intervener_key).reshape(data.shape[0], -1)[:, 0]
        route = torch.zeros_like(tag, dtype=torch.bool)
        for who in self.route_to_demo:
            route |= tag == who
        online = torch.ones_like(route)
        for who in self.demo_only:
            online &= tag != who
        if online.all():
            self.online.extend(data)
        elif online.any():
            self.online.extend(data[online])
        if route.any():
            self.demo.extend(data[route])

    def sample(self, batch_size: int | None = None) -> TensorDictBase:
        """A batch: ``demo_fraction`` from the demo buffer (first), the rest online."""
        n = batch_size or self.batch_size
        if len(self.demo) == 0 and len(self.online) == 0:
            raise RuntimeError("cannot sample from an empty InterventionReplayBuffer")
        if self._mixer is not None and len(self.demo) and len(self.online):
            return self._mixer.sample(n)
        if (self.demo_fraction > 0 and len(self.demo)) or len(self.online) == 0:
            return self.demo.sample(n)
        return self.online.sample(n)

    # ------------------------------------------------------------------ persistence
    def dumps(self, path: str) -> None:
        """Write both buffers (memmap + metadata) to ``path`` atomically."""
        with atomic_dir(path) as tmp:
            for name, rb in (("demo", self.demo), ("online", self.online)):
                if len(rb):
                    rb.dumps(os.path.join(tmp, name))
            meta = {"demo": len(self.demo), "online": len(self.online), "capacity": self.capacity,
                    "demo_fraction": self.demo_fraction, "route_to_demo": list(self.route_to_demo)}
            with open(os.path.join(tmp, "meta.json"), "w") as f:
                json.dump(meta, f)

    def loads(self, path: str) -> None:
        """Restore both buffers from :meth:`dumps` output."""
        meta_path = os.path.join(path, "meta.json")
        if not os.path.isfile(meta_path):
            raise FileNotFoundError(f"no replay buffer at {path!r} (missing meta.json)")
        with open(meta_path) as f:
            meta = json.load(f)
        for name, rb in (("demo", self.demo), ("online", self.online)):
            if meta[name]:
                rb.loads(os.path.join(path, name))
            if len(rb) != meta[name]:
                raise RuntimeError(f"replay buffer {name!r} at {path!r} has {len(rb)} items, expected {meta[name]}")
