"""Host-side reads of files that a worker running candidate code could have touched.

A training worker (and so, with the Python layers bypassed, its candidate) can write anything
beneath its own run folder: a symlink to a root-only file, a FIFO that blocks whoever opens it,
a file that keeps growing, a directory where a file is expected. Every read the host makes of
such a folder goes through this module:

* the path is given as a trusted ``root`` (a folder the host made, or whose parent the worker
  cannot write) and a relative path beneath it (no ``..``, no absolute part);
* each component is opened relative to its parent's descriptor with ``O_NOFOLLOW`` (a symlinked
  folder or file is refused, never followed), the file with ``O_NONBLOCK`` (a FIFO or device
  cannot block the open) and ``O_NOCTTY``;
* the opened descriptor must be a regular file (``fstat``) of at most ``max_bytes``, and a read
  never returns more than ``max_bytes`` even when the file grows meanwhile.

A refusal is :class:`UntrustedFileError` (an ``OSError``), which callers turn into a typed failure
of that task. A utility with no evonav dependency (any layer may use it).
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import PurePosixPath
from typing import Any, BinaryIO

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
_FILE_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC
_CHUNK = 1 << 20


class UntrustedFileError(OSError):
    """A worker-written file was refused (a link, not a regular file, too large, outside its
    folder) or could not be opened."""


def _parts(rel: str | os.PathLike) -> list[str]:
    p = PurePosixPath(os.fspath(rel))
    parts = list(p.parts)
    if not parts or p.is_absolute() or any(x in ("..", ".", "") for x in parts):
        raise UntrustedFileError(errno.EINVAL, f"not a plain relative path: {os.fspath(rel)!r}")
    return parts


def open_under(root: str | os.PathLike, rel: str | os.PathLike, max_bytes: int) -> int:
    """A read-only descriptor of the regular file ``root/rel`` (see the module docstring);
    the caller closes it. Raises :class:`UntrustedFileError`."""
    parts = _parts(rel)
    try:
        fd = os.open(os.fspath(root), _DIR_FLAGS)
    except OSError as e:
        raise UntrustedFileError(e.errno, f"cannot open folder {os.fspath(root)!r}: "
                                 f"{e.strerror}") from None
    try:
        for name in parts[:-1]:
            try:
                nxt = os.open(name, _DIR_FLAGS, dir_fd=fd)
            except OSError as e:
                raise UntrustedFileError(e.errno, f"{name!r} in {os.fspath(rel)!r} is not a "
                                         f"plain folder ({e.strerror})") from None
            os.close(fd)
            fd = nxt
        try:
            ffd = os.open(parts[-1], _FILE_FLAGS, dir_fd=fd)
        except OSError as e:
            why = "a symbolic link" if e.errno == errno.ELOOP else e.strerror
            raise UntrustedFileError(e.errno, f"{os.fspath(rel)!r}: {why}") from None
    finally:
        os.close(fd)
    try:
        st = os.fstat(ffd)
        if not stat.S_ISREG(st.st_mode):
            raise UntrustedFileError(errno.EINVAL, f"{os.fspath(rel)!r} is not a regular file")
        if st.st_size > max_bytes:
            raise UntrustedFileError(errno.EFBIG, f"{os.fspath(rel)!r} is larger than "
                                     f"{max_bytes} bytes")
        os.set_blocking(ffd, True)  # a regular file: blocking reads are what we want
    except BaseException:
        os.close(ffd)
        raise
    return ffd


def open_path(path: str | os.PathLike, max_bytes: int) -> int:
    """:func:`open_under` for ``path``'s folder (trusted) and its last component."""
    path = os.fspath(path)
    return open_under(os.path.dirname(path) or ".", os.path.basename(path), max_bytes)


def read_fd(fd: int, max_bytes: int) -> bytes:
    """At most ``max_bytes`` from ``fd`` (more raises :class:`UntrustedFileError`)."""
    buf = bytearray()
    while True:
        b = os.read(fd, min(_CHUNK, max_bytes + 1 - len(buf)))
        if not b:
            return bytes(buf)
        buf += b
        if len(buf) > max_bytes:
            raise UntrustedFileError(errno.EFBIG, f"more than {max_bytes} bytes")


def read_under(root: str | os.PathLike, rel: str | os.PathLike, max_bytes: int) -> bytes:
    """The bytes of ``root/rel`` (checked as in :func:`open_under`)."""
    fd = open_under(root, rel, max_bytes)
    try:
        return read_fd(fd, max_bytes)
    finally:
        os.close(fd)


def open_file(root: str | os.PathLike, rel: str | os.PathLike, max_bytes: int) -> BinaryIO:
    """``root/rel`` as a binary file object (seekable; for ``zipfile``)."""
    return os.fdopen(open_under(root, rel, max_bytes), "rb")


def copy_under(root: str | os.PathLike, rel: str | os.PathLike, dst: str | os.PathLike,
               max_bytes: int) -> int:
    """Copy ``root/rel`` (checked as in :func:`open_under`) to ``dst``, a path the host owns
    (an existing entry there is replaced, never written through); returns the bytes copied."""
    src = open_under(root, rel, max_bytes)
    dst = os.fspath(dst)
    try:
        try:
            os.unlink(dst)
        except FileNotFoundError:
            pass
        out = os.open(dst, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC,
                      0o644)
        n = 0
        try:
            while True:
                b = os.read(src, _CHUNK)
                if not b:
                    return n
                n += len(b)
                if n > max_bytes:
                    raise UntrustedFileError(errno.EFBIG, f"{os.fspath(rel)!r} grew past "
                                             f"{max_bytes} bytes")
                _write_all(out, b)
        except BaseException:
            os.close(out)
            out = -1
            os.unlink(dst)
            raise
        finally:
            if out >= 0:
                os.close(out)
    finally:
        os.close(src)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def json_depth_ok(x: Any, limit: int) -> bool:
    """True when ``x`` (parsed JSON from an untrusted peer) nests no deeper than ``limit``
    (checked without recursion, so a deep document cannot exhaust the host's stack)."""
    stack = [(x, 0)]
    while stack:
        v, d = stack.pop()
        if d > limit:
            return False
        if isinstance(v, dict):
            stack.extend((u, d + 1) for u in v.values())
        elif isinstance(v, list):
            stack.extend((u, d + 1) for u in v)
    return True


__all__ = ["json_depth_ok", "UntrustedFileError", "open_under", "open_path", "read_fd", "read_under",
           "open_file",
           "copy_under"]
