"""The channel between a training worker and the host: a pipe the host created and owns.

The worker writes frames (8-byte big-endian length + JSON); the host reads them without ever
blocking (:class:`FrameReader`: a non-blocking descriptor, a byte cap per frame and in total,
JSON checked for size and nesting). The worker sends exactly two frames: ``confined`` right
after its confinement and *before* any candidate code runs (so its content is the trusted
worker's, and it tells the host when to measure the process from outside), and ``result`` at
the end. A candidate that took over its process can write to the pipe too; what it can forge
that way is its own result only, and the host re-derives every field it relies on
(:func:`evonav.rl.isolated.collect_result`). Nothing is read from files the worker could write.
"""

from __future__ import annotations

import json
import os
import struct
from typing import Any

from evonav.untrusted import json_depth_ok

_LEN = struct.Struct(">Q")
#: Largest frame the host accepts (a result with its learning curve is ~100 kB), bytes.
MAX_FRAME_BYTES = 16 << 20
#: Most frames the host reads from one worker (two are expected).
MAX_FRAMES = 4
#: Deepest JSON nesting accepted in a frame.
MAX_DEPTH = 32


def send_frame(fd: int, obj: Any) -> None:
    """Write one frame (worker side; blocking)."""
    data = json.dumps(obj, default=str).encode()
    view = memoryview(_LEN.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view):]


class FrameReader:
    """Host side of one worker's channel: :meth:`pump` reads what is there (never blocks) and
    parses complete frames into :attr:`frames`; a frame that is too large, malformed JSON, too
    deep or past :data:`MAX_FRAMES` sets :attr:`error` and stops reading."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)
        self.buf = bytearray()
        self.frames: list[Any] = []
        self.error: str | None = None
        self.eof = False

    def pump(self) -> None:
        while not (self.eof or self.error):
            try:
                b = os.read(self.fd, 1 << 20)
            except BlockingIOError:
                break
            except OSError as e:
                self.error = f"channel read failed: {e}"
                break
            if not b:
                self.eof = True
                break
            self.buf += b
            self._parse()

    def _parse(self) -> None:
        while len(self.buf) >= 8 and not self.error:
            n = _LEN.unpack(self.buf[:8])[0]
            if n > MAX_FRAME_BYTES:
                self.error = f"the worker sent a frame of {n} bytes (> {MAX_FRAME_BYTES})"
                return
            if len(self.buf) < 8 + n:
                return
            raw = bytes(self.buf[8:8 + n])
            del self.buf[:8 + n]
            if len(self.frames) >= MAX_FRAMES:
                self.error = "the worker sent more frames than expected"
                return
            try:
                obj = json.loads(raw)
            except (ValueError, RecursionError):
                self.error = "the worker sent a malformed frame"
                return
            if not isinstance(obj, dict) or not json_depth_ok(obj, MAX_DEPTH):
                self.error = "the worker sent a malformed frame"
                return
            self.frames.append(obj)

    def first(self, kind: str) -> dict[str, Any] | None:
        """The first complete frame of ``kind`` ("confined" / "result"), or None."""
        for f in self.frames:
            if f.get("frame") == kind:
                return f
        return None

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


__all__ = ["MAX_FRAME_BYTES", "MAX_FRAMES", "send_frame", "FrameReader"]
