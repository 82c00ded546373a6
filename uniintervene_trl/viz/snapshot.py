"""A still of a rerun recording, rendered headless from the recording's own data (for READMEs and reports).

The rerun viewer needs a display; :func:`render_snapshot` reads an ``.rrd`` written by
:class:`~uniintervene_trl.viz.EpisodeViews` back through rerun's reader and draws the same
layout with matplotlib (Agg): the cameras at one step, the TCP path with its limits in 3-D,
the critic's series with who acted shaded, and the privileged progress.
"""

from __future__ import annotations

import io
import os
from typing import Any

import numpy as np

from .recording import INTERVENER_STYLE, read_recording

__all__ = ["recording_episodes", "render_snapshot"]


def recording_episodes(data: dict[str, dict[str, list]]) -> list[str]:
    """The episode prefixes of a :func:`~uniintervene_trl.viz.read_recording` result (entities with a TCP path)."""
    return sorted(e[: -len("/world/tcp_path")] for e in data if e.endswith("/world/tcp_path"))


def _rows(cols: dict[str, list], column: str) -> tuple[np.ndarray, list]:
    """``(steps, values)`` of the rows of one entity that have both a step and a value of ``column``, by step."""
    pairs = sorted(((s, v) for s, v in zip(cols.get("step", []), cols.get(column, [])) if s is not None and v),
                   key=lambda sv: sv[0])
    return np.asarray([s for s, _ in pairs], dtype=np.int64), [v for _, v in pairs]


def _series(data: dict, entity: str) -> tuple[np.ndarray, np.ndarray]:
    steps, vals = _rows(data.get(entity, {}), "Scalars:scalars")
    return steps, np.asarray([v[0] for v in vals], dtype=np.float64)


def _rgb(packed: int) -> tuple[float, float, float]:
    """rerun's packed ``0xRRGGBBAA`` colour as matplotlib RGB."""
    return ((packed >> 24) & 255) / 255, ((packed >> 16) & 255) / 255, ((packed >> 8) & 255) / 255


def _image_at(data: dict, entity: str, step: int) -> np.ndarray | None:
    from PIL import Image

    steps, blobs = _rows(data.get(entity, {}), "EncodedImage:blob")
    if not blobs:
        return None
    i = int(np.argmin(np.abs(steps - step)))
    return np.asarray(Image.open(io.BytesIO(blobs[i])))


def render_snapshot(path: str, out_png: str, *, episode: str | None = None, step: int | None = None,
                    title: str | None = None) -> str:
    """Draw one episode of an ``.rrd`` recording at one step as a PNG, from the recording's data.

    Args:
        path: the ``.rrd`` file (written by :class:`~uniintervene_trl.viz.EpisodeViews`).
        out_png: output PNG path.
        episode: the episode prefix (default: the first with an agentic chunk, else the first).
        step: the step the cameras show (default: two steps into the first chunk, else the middle).
        title: figure title (default: the episode prefix and step).

    Returns:
        ``out_png``.

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from uniintervene_trl.viz import EpisodeViews, episode_frames
        >>> T = 6
        >>> td = TensorDict({"observation": torch.rand(T, 5), "action": torch.zeros(T, 7), "value": torch.rand(T, 1),
        ...                  "next": TensorDict({"observation": torch.rand(T, 5), "value": torch.rand(T, 1),
        ...                                      "intervener": torch.tensor([[0], [1], [1], [0], [2], [2]])}, [T])},
        ...                 [T])
        >>> with tempfile.TemporaryDirectory() as d:
        ...     views = EpisodeViews(f"{d}/ep.rrd"); views.log_episode("Reach/episode_0", episode_frames(td))
        ...     views.close()
        ...     os.path.getsize(render_snapshot(f"{d}/ep.rrd", f"{d}/ep.png")) > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read_recording(path)
    episodes = recording_episodes(data)
    if not episodes:
        raise ValueError(f"{path!r} holds no episode views (no <episode>/world/tcp_path entity)")
    if episode is None:
        episode = next((e for e in episodes if any(data.get(f"{e}/world/chunk", {}).get("LineStrips3D:strips", []))),
                       episodes[0])
    elif episode.rstrip("/") not in episodes and "/" + episode.strip("/") not in episodes:
        raise ValueError(f"{path!r} has no episode {episode!r}; it has {', '.join(episodes)}")
    episode = episode if episode in episodes else "/" + episode.strip("/")
    who_steps, who_states = _intervener(data, episode)
    value_steps, _ = _series(data, f"{episode}/critic/value")
    T = int(value_steps.max()) if value_steps.size else 0
    if step is None:
        chunk = data.get(f"{episode}/world/chunk", {})
        chunk_steps = sorted(s for s, strip in zip(chunk.get("step", []), chunk.get("LineStrips3D:strips", []))
                             if s is not None and strip)
        step = min(int(chunk_steps[0]) + 2, T) if chunk_steps else T // 2
    cameras = sorted(e for e in data if e.startswith(f"{episode}/cameras/"))
    panels = [(cam, _image_at(data, cam, step), f"{cam.rsplit('/', 1)[-1]} camera, step {step}") for cam in cameras]
    goal_steps, goal_images = _rows(data.get(f"{episode}/recovery/goal/image", {}), "EncodedImage:blob")
    if goal_steps.size and (goal_steps <= step).any():  # the goal of the chunk running at (or last before) step
        i = int(np.flatnonzero(goal_steps <= step)[-1])
        from PIL import Image

        panels.append(("goal", np.asarray(Image.open(io.BytesIO(goal_images[i]))),
                       f"retrieved goal (chunk of step {int(goal_steps[i])})"))

    fig = plt.figure(figsize=(15 + 3 * (len(panels) > 2), 7.5))
    grid = fig.add_gridspec(2, max(3, len(panels) + 1), height_ratios=[1.25, 1.0])
    for j, (_, img, label) in enumerate(panels):
        ax = fig.add_subplot(grid[0, j])
        if img is not None:
            ax.imshow(img)
        ax.set_title(label, fontsize=9)
        ax.axis("off")
    ax3 = fig.add_subplot(grid[0, len(panels):], projection="3d")
    _draw_world(ax3, data, episode, step)
    ax = fig.add_subplot(grid[1, :])
    _draw_series(ax, data, episode, who_steps, who_states, T, step)
    fig.suptitle(title or f"{episode.strip('/')} (rerun recording {os.path.basename(path)}, step {step})", fontsize=11)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return out_png


def _intervener(data: dict, episode: str) -> tuple[np.ndarray, list[str]]:
    steps, states = _rows(data.get(f"{episode}/intervener", {}), "StateChange:state")
    return steps, [st[0] for st in states]


def _draw_world(ax: Any, data: dict, episode: str, step: int) -> None:
    from itertools import product

    pose = data.get(f"{episode}/world/pose_limits", {}).get("Boxes3D:centers")
    boxes = (("pose_limits", "goldenrod"),) if pose else (("workspace", "0.6"), ("pose_limits", "goldenrod"))
    for name, color in boxes:  # with pose limits, the view zooms to them (the workspace box is far larger)
        cols = data.get(f"{episode}/world/{name}", {})
        if cols.get("Boxes3D:centers"):
            c, h = np.asarray(cols["Boxes3D:centers"][0][0]), np.asarray(cols["Boxes3D:half_sizes"][0][0])
            corners = np.array([c + h * np.array(s) for s in product((-1, 1), repeat=3)])
            for a, b in product(range(8), repeat=2):
                if a < b and np.sum(np.abs(np.array(list(product((-1, 1), repeat=3))[a])
                                           - np.array(list(product((-1, 1), repeat=3))[b]))) == 2:
                    ax.plot(*corners[[a, b]].T, color=color, lw=0.8)
            ax.plot([], [], color=color, label=name.replace("_", " "))
    cols = data.get(f"{episode}/world/tcp_path", {})
    if cols.get("LineStrips3D:strips"):
        strips, colors = cols["LineStrips3D:strips"][0], cols.get("LineStrips3D:colors", [[]])[0]
        for strip, color in zip(strips, colors or [0x1F77B4FF] * len(strips)):
            xyz = np.asarray(strip)
            ax.plot(*xyz.T, color=_rgb(color), lw=1.5)
    steps, tcp = _rows(data.get(f"{episode}/world/tcp", {}), "Points3D:positions")
    if tcp:
        i = int(np.argmin(np.abs(steps - step)))
        ax.scatter(*np.asarray(tcp[i][0]).reshape(3, 1), color="k", s=30, label=f"TCP at {step}")
    _, goals = _rows(data.get(f"{episode}/world/goal", {}), "Points3D:positions")
    if goals:
        ax.scatter(*np.asarray([p[0] for p in goals]).T, color="tab:green", marker="*", s=60, label="retrieved goals")
    for label, rgb in INTERVENER_STYLE.values():
        ax.plot([], [], color=np.asarray(rgb) / 255, label=f"path: {label}")
    if pose:
        cols = data[f"{episode}/world/pose_limits"]
        c, h = np.asarray(cols["Boxes3D:centers"][0][0]), np.asarray(cols["Boxes3D:half_sizes"][0][0])
        pts = [c - h, c + h] + [np.asarray(p[0]).reshape(-1, 3) for p in goals] + \
            [np.asarray(strip) for strip in (data.get(f"{episode}/world/tcp_path", {}).get("LineStrips3D:strips")
                                             or [[]])[0]]
        allp = np.concatenate([np.asarray(p).reshape(-1, 3) for p in pts])
        lo, hi = allp.min(0) - 0.01, allp.max(0) + 0.01
        half = (hi - lo).max() / 2
        for setter, mid in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), (lo + hi) / 2):
            setter(mid - half, mid + half)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.set_zlabel("z [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title("TCP path and pose limits" if pose else "TCP path and workspace", fontsize=9)


def _draw_series(ax: Any, data: dict, episode: str, who_steps: np.ndarray, who_states: list[str], T: int,
                 step: int) -> None:
    colors = {label: np.asarray(rgb) / 255 for label, rgb in INTERVENER_STYLE.values()}
    ends = np.r_[who_steps[1:], T] if who_steps.size else np.zeros(0)
    shown = set()
    for start, stop, state in zip(who_steps, ends, who_states):
        if state != "policy":
            ax.axvspan(start - 0.5, stop - 0.5, color=colors.get(state, "0.5"), alpha=0.18, lw=0,
                       label=state if state not in shown else None)
            shown.add(state)
    for name, style in (("critic/value", "-"), ("critic/intervention_score", ".-"), ("critic/risk", ":"),
                        ("critic/threshold", "--"), ("privileged/progress", "-")):
        steps, vals = _series(data, f"{episode}/{name}")
        if steps.size:
            gaps = np.flatnonzero(np.diff(steps) > 1) + 1  # unscored steps (inside a chunk): a gap, not a line
            steps, vals = np.insert(steps.astype(float), gaps, np.nan), np.insert(vals, gaps, np.nan)
            label = {"critic/value": "value V(o_t)", "critic/intervention_score": "s_int",
                     "critic/risk": "risk sigmoid(R_hat)", "critic/threshold": "threshold",
                     "privileged/progress": "progress (privileged)"}[name]
            ax.plot(steps, vals, style, ms=3, lw=1.2 if name != "critic/threshold" else 0.8, label=label)
    ax.axvline(step, color="k", lw=0.8, alpha=0.6)
    ax.set_xlim(-0.5, max(T, 1) + 0.5)
    ax.set_ylim(-0.02, 1.05)
    ax.set_xlabel("step")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", ncol=4)
    ax.set_title("critic and who acted (orange: agentic chunk, red: human)", fontsize=9)
