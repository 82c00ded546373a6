"""Views of HIL episodes and results: rerun recordings (:mod:`.recording`) and static figures (:mod:`.figures`).

Nothing in TorchRL integrates rerun (notes/torchrl.md section 7); :mod:`.recording` writes
``.rrd`` files with a ``rerun.RecordingStream`` (open them with ``rerun file.rrd``).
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
)
from .figures import (
    plot_learning_curves,
    plot_memory_map,
    plot_method_curves,
    plot_trigger_cases,
    plot_value_overlays,
    plot_value_trigger,
)
from .recording import EpisodeRecorder

__all__ = ["EpisodeRecorder", "export_learning_curves", "export_memory_map", "export_trigger_cases",
           "export_value_overlays", "plot_learning_curves", "plot_memory_map", "plot_method_curves",
           "plot_trigger_cases", "plot_value_overlays", "plot_value_trigger"]
