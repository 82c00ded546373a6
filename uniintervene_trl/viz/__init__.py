"""Views of HIL episodes and results: rerun recordings (:mod:`.recording`) and static figures (:mod:`.figures`).

Nothing in TorchRL integrates rerun (notes/torchrl.md section 7); :mod:`.recording` writes
``.rrd`` files with a ``rerun.RecordingStream`` (open them with ``rerun file.rrd``).
:mod:`.figures` draws matplotlib PNGs with the Agg backend (no display needed).
"""

from __future__ import annotations

from .figures import plot_learning_curves, plot_value_trigger
from .recording import EpisodeRecorder

__all__ = ["EpisodeRecorder", "plot_learning_curves", "plot_value_trigger"]
