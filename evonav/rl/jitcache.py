"""numba's on-disk cache in a confined training process: read it, never fail writing it.

The simulator's kernels are ``@njit(cache=True)``: numba keeps each compiled specialisation in
memory and also saves it next to the source (``evonav/sim/__pycache__/*.nbi|*.nbc``). A
confined training worker (:func:`evonav.rl.confinement.confine_training`: Landlock writes only
beneath its run and scratch folders, possibly another uid) may still *load* those files, but
numba's save of a kernel (or a new type specialisation) first compiled inside the worker raises
``PermissionError`` -- numba swallows such errors only on Windows -- and would fail the training.

:func:`readonly_jit_cache` (called right after confinement) makes every cache save tolerant of
``OSError``: the in-memory compilation is kept (numba adds the overload before it saves it), the
file is simply not written. Kernels decorated only after confinement get
``numba.config.CACHE_DIR`` = the worker's own scratch folder, so their decoration finds a writable
locator instead of raising "no locator available". Nothing outside the folders the confinement
already allows becomes writable. The worker also imports and warms the simulator before
confinement (:func:`evonav.rl.isolated.warm_simulator`), so the common kernels come from (or
land in) the project's cache; this module only makes the rest harmless.
"""

from __future__ import annotations

import functools
import os
from typing import Any

#: Attribute marking numba's patched ``Cache.save_overload`` (idempotence).
_MARK = "_evonav_readonly"


def readonly_jit_cache(scratch_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Make numba cache saves in this process best-effort (an ``OSError`` skips the file, the
    compiled code stays in memory); with ``scratch_dir``, functions decorated from now on cache
    into ``scratch_dir/numba``. Idempotent; process-wide and meant for a confined worker.

    Returns ``{"patched": bool, "cache_dir": str | None}`` (patched False when numba is absent).
    """
    try:
        from numba.core import caching
    except ImportError:  # pragma: no cover - numba is a dependency of the simulator
        return {"patched": False, "cache_dir": None}
    cls = caching.Cache
    if not getattr(cls.save_overload, _MARK, False):
        original = cls.save_overload

        @functools.wraps(original)
        def save_overload(self: Any, sig: Any, data: Any) -> None:
            try:
                original(self, sig, data)
            except OSError as e:
                fn = getattr(getattr(self, "_py_func", None), "__qualname__", "?")
                _SKIPPED.append(f"{fn}: {type(e).__name__}")

        setattr(save_overload, _MARK, True)
        cls.save_overload = save_overload
    cache_dir = None
    if scratch_dir is not None:
        import numba

        cache_dir = os.path.join(os.fspath(scratch_dir), "numba")
        numba.config.CACHE_DIR = cache_dir
    return {"patched": True, "cache_dir": cache_dir}


#: Cache saves skipped in this process ("<function>: <error type>"), for diagnostics and tests.
_SKIPPED: list[str] = []


def skipped_saves() -> list[str]:
    """The cache saves :func:`readonly_jit_cache` skipped so far in this process."""
    return list(_SKIPPED)


__all__ = ["readonly_jit_cache", "skipped_saves"]
