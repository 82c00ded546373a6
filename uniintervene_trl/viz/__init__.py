"""Views of HIL episodes and results: rerun recordings (:mod:`.recording`) and static figures (:mod:`.figures`).

Nothing in TorchRL integrates rerun (notes/torchrl.md section 7); :mod:`.recording` writes
``.rrd`` files with a ``rerun.RecordingStream`` (open them with ``rerun file.rrd``):
:class:`EpisodeViews` lays out cameras, the TCP path and limits, the critic, who acted, the
privileged progress and the recovery goals and chunks per episode, in a saved blueprint;
:func:`read_recording` reads one back through rerun's reader and :mod:`.snapshot` renders a
still of it headless (docs/viz.md).
:mod:`.figures` draws matplotlib PNGs with the Agg backend (no display needed); the README figures
are drawn from the dicts :mod:`.figure_data` exports from ``runs/`` (``recipes/make_table.py
--export-figures`` / ``--figures``).
"""

from __future__ import annotations

from .figure_data import (
    export_learning_curves,
    export_memory_map,
    export_trigger_cases,
    export_value_overlays,
    merge_learning_curves,
)
from .figures import (
    plot_learning_curves,
    plot_memory_map,
    plot_method_curves,
    plot_trigger_cases,
    plot_value_overlays,
    plot_value_trigger,
)
from .goal_images import GoalImages, goal_images_of
from .recording import (
    INTERVENER_STYLE,
    EpisodeRecorder,
    EpisodeViews,
    WorkspaceLimits,
    episode_frames,
    read_recording,
    recording_entities,
)
from .snapshot import recording_episodes, render_snapshot

__all__ = [
    "INTERVENER_STYLE",
    "EpisodeRecorder",
    "EpisodeViews",
    "GoalImages",
    "WorkspaceLimits",
    "episode_frames",
    "goal_images_of",
    "export_learning_curves",
    "export_memory_map",
    "export_trigger_cases",
    "export_value_overlays",
    "merge_learning_curves",
    "plot_learning_curves",
    "plot_memory_map",
    "plot_method_curves",
    "plot_trigger_cases",
    "plot_value_overlays",
    "plot_value_trigger",
    "read_recording",
    "recording_entities",
    "recording_episodes",
    "render_snapshot",
]
