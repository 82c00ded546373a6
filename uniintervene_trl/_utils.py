"""Small shared helpers (private)."""

from __future__ import annotations

import contextlib
import importlib
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping
from typing import Any

__all__ = ["atomic_dir", "lazy_names", "ray_init_kwargs"]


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


def lazy_names(module: str, homes: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that imports some of ``module``'s public names on first access (PEP 562).

    ``homes`` maps each such name to the module that defines it; the first access imports that
    module and caches the object in ``module``'s namespace, so importing ``module`` itself stays
    light (e.g. :mod:`uniintervene_trl.metrics` without torch).

    Examples:
        >>> import types
        >>> light = sys.modules["light_home"] = types.ModuleType("light_home")
        >>> light.__getattr__ = lazy_names("light_home", {"dedent": "textwrap"})
        >>> from light_home import dedent
        >>> dedent.__module__, "dedent" in vars(light)
        ('textwrap', True)
        >>> del sys.modules["light_home"]
    """

    def __getattr__(name: str) -> Any:
        if name not in homes:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(homes[name]), name)
        setattr(sys.modules[module], name, value)
        return value

    return __getattr__


def ray_init_kwargs(address: str | None, num_cpus: int) -> dict[str, Any]:
    """``ray.init`` arguments of this package's Ray work: the cluster at ``address``, or a local one of ``num_cpus``.

    The workers run one thread each (``OMP_NUM_THREADS=1``) with this process's ``MUJOCO_GL``. For a
    local cluster ``RAY_worker_niceness=0`` is set (if unset): Ray starts its workers at niceness 15,
    and beside any other job on the machine they would starve.

    Examples:
        >>> sorted(ray_init_kwargs(None, 2))
        ['include_dashboard', 'log_to_driver', 'num_cpus', 'runtime_env']
    """
    if not address:
        os.environ.setdefault("RAY_worker_niceness", "0")
    env_vars = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    where = {"address": address} if address else {"num_cpus": num_cpus, "include_dashboard": False}
    return {"runtime_env": {"env_vars": env_vars}, "log_to_driver": False, **where}

