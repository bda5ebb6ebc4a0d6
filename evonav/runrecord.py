"""Run records: every stage creates its output folder through :func:`start_run` and ends with
``run.json`` describing exactly how the artifact was made (preset, resolved params, git revision,
seeds, timing, package versions, host).

Usage::

    with start_run("out/stage1", stage="stage1", params=p) as run:
        run.log("scoring generation 0")
        ...
        run.seeds["search"] = 3
    # run.json written on exit, with status "ok" or "failed: <error>"
"""

from __future__ import annotations

import json
import logging
import os
import platform
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any, Iterator

from evonav import __version__
from evonav import progress as _progress
from evonav.kernels import kernel_info

#: Packages whose versions every run.json lists.
TRACKED_PACKAGES = (
    "numpy", "scipy", "pandas", "matplotlib", "torch", "gymnasium", "stable-baselines3",
    "sb3-contrib", "numba", "papermill", "dvc", "openai", "pyyaml", "tqdm",
)


def package_versions(names: tuple[str, ...] = TRACKED_PACKAGES) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = None
    return out


def git_revision(cwd: str | os.PathLike | None = None) -> dict[str, Any]:
    """Commit hash and whether the work tree has uncommitted changes (None outside git)."""
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True,
                             text=True, timeout=10).stdout.strip() or None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=10).stdout.strip() != ""
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": rev, "dirty": dirty if rev else None}


def host_info() -> dict[str, Any]:
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
    }


@dataclass
class Run:
    """An open run: its folder, logger, and the fields that end up in run.json."""

    outdir: Path
    stage: str
    preset: str
    params: dict[str, Any]
    seeds: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    logger: logging.Logger = field(default=None)  # type: ignore[assignment]

    def log(self, msg: str, *args: Any) -> None:
        self.logger.info(msg, *args)

    def path(self, *parts: str) -> Path:
        p = self.outdir.joinpath(*parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p


def _json_default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(o, Path):
        return str(o)
    return repr(o)


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write JSON atomically (temp file + rename), so a killed run never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_json_default))
    os.replace(tmp, path)


@contextmanager
def start_run(outdir: str | os.PathLike, *, stage: str, params: dict[str, Any] | None = None,
              preset: str | None = None) -> Iterator[Run]:
    """Create ``outdir`` (and parents), log to ``outdir/log.txt``, write ``run.json`` at the end.

    ``params`` is the full resolved parameter dict (usually :func:`evonav.params.load_params`);
    ``preset`` defaults to ``params["preset"]``. The run.json is written even when the body
    raises, with ``status`` naming the error, and the exception propagates.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    params = dict(params or {})
    preset = preset or str(params.get("preset", "unknown"))
    logger = logging.getLogger(f"evonav.{stage}")
    logger.setLevel(logging.INFO)
    handler = logging.FileHandler(outdir / "log.txt", mode="a")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logger.addHandler(handler)
    run = Run(outdir=outdir, stage=stage, preset=preset, params=params, logger=logger)
    t0, c0 = time.time(), time.process_time()
    started = datetime.now(timezone.utc).isoformat()
    status = "ok"
    try:
        run.log("start stage=%s preset=%s outdir=%s", stage, preset, outdir)
        _progress.begin(stage)
        yield run
    except BaseException as e:  # record, then re-raise
        status = f"failed: {type(e).__name__}: {e}"
        run.logger.error(status)
        raise
    finally:
        _progress.end(stage, status)
        try:
            import resource

            ru_self = resource.getrusage(resource.RUSAGE_SELF)
            ru_child = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu_children = ru_child.ru_utime + ru_child.ru_stime
            max_rss_mb = ru_self.ru_maxrss / 1024.0
        except (ImportError, OSError):  # pragma: no cover
            cpu_children, max_rss_mb = None, None
        record = {
            "stage": stage,
            "status": status,
            "preset": preset,
            "params": params,
            "seeds": run.seeds,
            "git": git_revision(),
            "evonav_version": __version__,
            "started": started,
            "ended": datetime.now(timezone.utc).isoformat(),
            "wall_s": round(time.time() - t0, 3),
            "cpu_s": round(time.process_time() - c0, 3),
            "cpu_children_s": None if cpu_children is None else round(cpu_children, 3),
            "max_rss_mb": None if max_rss_mb is None else round(max_rss_mb, 1),
            "packages": package_versions(),
            "host": host_info(),
            "compute": kernel_info(),
            "extra": run.extra,
        }
        write_json(outdir / "run.json", record)
        logger.removeHandler(handler)
        handler.close()


def progress(iterable: Any = None, **kwargs: Any) -> Any:
    """tqdm progress bar that stays quiet when stderr is not a terminal (CI, papermill)."""
    from tqdm.auto import tqdm

    kwargs.setdefault("disable", not sys.stderr.isatty())
    kwargs.setdefault("leave", False)
    return tqdm(iterable, **kwargs)
