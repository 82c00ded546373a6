"""Rerun recordings of episodes: both camera streams, the TCP path in 3D, progress over time.

Nothing in TorchRL integrates rerun (notes/torchrl.md section 7), so this module writes
``.rrd`` files directly with a ``rerun.RecordingStream``. Open them with ``rerun file.rrd``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

__all__ = ["EpisodeRecorder"]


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
