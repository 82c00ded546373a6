"""Small shared helpers (private)."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator

__all__ = ["atomic_dir"]


@contextlib.contextmanager
def atomic_dir(path: str) -> Iterator[str]:
    """Write a folder atomically: fill the yielded temporary folder, it then replaces ``path``.

    On an exception the temporary folder is removed and ``path`` is left as it was.

    Examples:
        >>> d = tempfile.mkdtemp()
        >>> with atomic_dir(os.path.join(d, "ckpt")) as tmp:
        ...     open(os.path.join(tmp, "a.txt"), "w").close()
        >>> os.listdir(os.path.join(d, "ckpt"))
        ['a.txt']
    """
    parent = os.path.dirname(os.path.abspath(path))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".tmp_" + os.path.basename(path) + "_", dir=parent)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = path + ".old"
    if os.path.exists(old):
        shutil.rmtree(old)
    if os.path.exists(path):
        os.replace(path, old)
    os.replace(tmp, path)
    if os.path.exists(old):
        shutil.rmtree(old)
