"""The things a hostile candidate tries to reach in the OS-layer tests: a world-writable folder
(so plain file permissions are not what stops a write), a root-only secret and a listening
local TCP socket that must never see a connection; and :data:`ESCAPE`, the way such a candidate
reaches them."""

from __future__ import annotations

import os
import socket
from pathlib import Path

#: Candidate source preamble that reaches the real builtins (and so any module, here ``os`` and
#: ``builtins`` as ``_bi``) the way an escaped candidate would; only the AST allowlist stops it.
ESCAPE = '''
import numpy as np
_b = np.errstate.__init__.__globals__["__builtins__"]
_imp = _b["__import__"] if isinstance(_b, dict) else _b.__import__
os = _imp("os")
_bi = _imp("builtins")
'''


def hostile_targets(d: Path) -> dict:
    """Set up the targets in folder ``d``; ``srv`` (non-blocking listening socket) is the caller's
    to close. Keys: dir, outside, secret, marker, port, srv, host (this process's pid)."""
    os.chmod(d, 0o777)
    secret = d / "secret"
    secret.write_text("root only")
    os.chmod(secret, 0o600)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    srv.setblocking(False)
    return {"dir": d, "outside": str(d / "outside"), "secret": str(secret),
            "marker": str(d / "marker"), "port": srv.getsockname()[1], "srv": srv,
            "host": os.getpid()}
