"""Clean start-up of a training worker, before anything of its task runs (worker side).

A training worker is forked from the multiprocessing forkserver (a fresh ``exec`` of Python that
preloaded torch / SB3 / the simulator and never runs candidate code). What it inherits from
there is closed or replaced by :func:`clean_start`:

* a new session (``setsid``): no controlling terminal, its own process group (the host ends the
  whole group);
* stdin from ``/dev/null``, stdout and stderr into a log file in its own result folder (so no
  escape sequence reaches the user's terminal and no ``tcsetattr`` changes it);
* every other inherited descriptor closed except the host's channel: the forkserver's "alive"
  pipe, the parent sentinel and the multiprocessing **resource tracker** pipe, through which a
  candidate could make the (root) tracker delete any file in ``/dev/shm`` at exit;
* the resource tracker disabled for the rest of the process (nothing in a training needs it), so
  no new tracker is started either.
"""

from __future__ import annotations

import os


class _NoTracker:
    """Stands in for multiprocessing's resource tracker in a training worker."""

    _fd = None

    def _refuse(self, *a: object, **k: object) -> None:
        raise OSError("no multiprocessing resource tracker in a confined training worker")

    ensure_running = register = unregister = _refuse

    def getfd(self) -> None:
        self._refuse()


def _disable_tracker() -> None:
    from multiprocessing import resource_tracker

    t = _NoTracker()
    resource_tracker._resource_tracker = t  # type: ignore[assignment]
    resource_tracker.ensure_running = t.ensure_running
    resource_tracker.register = t.register
    resource_tracker.unregister = t.unregister
    resource_tracker.getfd = t.getfd
    try:
        from multiprocessing import forkserver

        forkserver._forkserver._forkserver_alive_fd = None
        forkserver._forkserver._inherited_fds = []
    except (ImportError, AttributeError):  # pragma: no cover
        pass


def inherited_fds() -> list[int]:
    """Descriptors open in this process."""
    try:
        return sorted(int(x) for x in os.listdir("/proc/self/fd"))
    except OSError:  # pragma: no cover
        return list(range(3, 256))


def clean_start(keep_fd: int, log_path: str) -> list[int]:
    """Start this worker cleanly (module docstring); ``keep_fd`` is the host's channel. Returns
    the descriptors that were closed (for the log)."""
    try:
        os.setsid()
    except OSError:  # already a session leader
        pass
    null = os.open("/dev/null", os.O_RDONLY | os.O_CLOEXEC)
    log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW
                  | os.O_CLOEXEC, 0o600)
    os.dup2(null, 0)
    os.dup2(log, 1)
    os.dup2(log, 2)
    keep = {0, 1, 2, int(keep_fd)}
    closed = []
    _disable_tracker()
    for fd in inherited_fds():
        if fd not in keep:
            try:
                os.close(fd)
                closed.append(fd)
            except OSError:
                pass
    return closed


__all__ = ["clean_start", "inherited_fds"]
