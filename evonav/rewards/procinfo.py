"""Confinement of a candidate process as seen from outside it.

:func:`measure` reads ``/proc/<pid>/status`` (uids, ``NoNewPrivs``, ``Seccomp``),
``/proc/<pid>/limits`` (soft and hard rlimits) and the process's namespaces, from the process
that started it (the Stage I fork server, the training host). What goes into ``run.json`` as
the active protections comes from here, not from anything the candidate's process says about
itself: a candidate that took over its process can write whatever it likes into its reply, but
cannot change what the kernel shows of it. Landlock is not visible in ``/proc``; it is taken
from the report the process made *before* any candidate code ran (see the callers).
"""

from __future__ import annotations

import os
from typing import Any

#: ``/proc/<pid>/limits`` rows kept (name in the file -> key).
_LIMITS = {"Max cpu time": "cpu", "Max file size": "fsize", "Max processes": "nproc",
           "Max open files": "nofile", "Max address space": "as", "Max core file size": "core"}


def _read(path: str, limit: int = 1 << 16) -> str | None:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        return os.read(fd, limit).decode("ascii", "replace")
    except OSError:
        return None
    finally:
        os.close(fd)


def _limit(v: str) -> int | None:
    return None if v == "unlimited" else int(v)


def read_limits(pid: int) -> dict[str, list[int | None]] | None:
    """``{key: [soft, hard]}`` from ``/proc/<pid>/limits`` (None: unreadable; None values:
    unlimited)."""
    text = _read(f"/proc/{pid}/limits")
    if text is None:
        return None
    out: dict[str, list[int | None]] = {}
    for line in text.splitlines()[1:]:
        for name, key in _LIMITS.items():
            if line.startswith(name):
                cells = line[len(name):].split()
                try:
                    out[key] = [_limit(cells[0]), _limit(cells[1])]
                except (IndexError, ValueError):
                    pass
    return out


def _ns(pid: int | str, name: str) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/ns/{name}")
    except OSError:
        return None


def measure(pid: int, expect_uid: int | None = None) -> dict[str, Any]:
    """What the kernel shows of process ``pid``'s confinement. Keys: ``uid`` (real, effective,
    saved, fs), ``no_new_privs``, ``seccomp`` (0 none, 1 strict, 2 filter),
    ``seccomp_filters``, ``limits`` (:func:`read_limits`), ``own_netns`` / ``own_mntns``
    (namespace differs from the measuring process's), ``layers`` (the layers these show active)
    and ``measured: False`` when the process could not be read (it is gone)."""
    status = _read(f"/proc/{pid}/status")
    if status is None:
        return {"measured": False, "pid": int(pid)}
    fields: dict[str, str] = {}
    for line in status.splitlines():
        k, _, v = line.partition(":")
        fields[k.strip()] = v.strip()

    def num(k: str) -> int | None:
        try:
            return int(fields[k].split()[0])
        except (KeyError, IndexError, ValueError):
            return None

    try:
        uids = [int(x) for x in fields.get("Uid", "").split()]
    except ValueError:
        uids = []
    rec: dict[str, Any] = {
        "measured": True, "pid": int(pid), "by": "host, /proc/<pid>/status and limits",
        "uid": uids, "no_new_privs": num("NoNewPrivs"), "seccomp": num("Seccomp"),
        "seccomp_filters": num("Seccomp_filters"), "limits": read_limits(pid),
        "own_netns": _ns(pid, "net") not in (None, _ns("self", "net")),
        "own_mntns": _ns(pid, "mnt") not in (None, _ns("self", "mnt")),
    }
    layers = []
    lim = rec["limits"] or {}
    if lim.get("core") == [0, 0] and all(len(v) == 2 and v[0] == v[1]
                                         for k, v in lim.items() if k in ("fsize", "nofile")):
        layers.append("rlimits")
    if rec["own_netns"]:
        layers.append("netns")
    if uids and 0 not in uids and (expect_uid is None or set(uids) == {int(expect_uid)}):
        layers.append("uid")
    if rec["no_new_privs"] == 1:
        layers.append("no_new_privs")
    if rec["seccomp"] == 2:
        layers.append("seccomp")
    rec["layers"] = layers
    return rec


def protections(measured: dict[str, Any] | None, before: dict[str, Any] | None,
                layers: tuple[str, ...]) -> dict[str, Any]:
    """The record of one candidate process for ``run.json``: layers measured from outside
    (:func:`measure`), plus Landlock (and the notes) from ``before``, the process's own report
    made before any candidate code ran in it. Shaped like a ``ConfineReport`` dict
    (``active`` / ``missing`` / ``notes``, ``uid``, ``limits`` as ``/proc`` shows them) plus
    ``measured`` and ``landlock_from``."""
    active = set((measured or {}).get("layers") or [])
    before = before if isinstance(before, dict) else {}
    if "landlock" in (before.get("active") or []):
        active.add("landlock")
    notes = [str(n)[:300] for n in (before.get("notes") or [])][:50]
    uids = (measured or {}).get("uid") or []
    out = {"active": [k for k in layers if k in active],
           "uid": int(uids[1]) if len(uids) > 1 else -1,  # effective uid, as the kernel says
           "limits": (measured or {}).get("limits"),
           "missing": [k for k in layers if k not in active], "notes": notes,
           "measured": measured, "landlock_from": "the process's report before candidate code",
           "landlock_abi": before.get("landlock_abi"), "seconds": before.get("seconds")}
    if not (measured or {}).get("measured"):
        out["notes"] = notes + ["the process could not be measured from outside (it had ended)"]
    return out


__all__ = ["measure", "read_limits", "protections"]
