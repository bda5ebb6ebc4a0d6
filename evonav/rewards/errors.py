"""Typed failures of reward candidates.

Every way a candidate can fail (it does not parse, it uses a forbidden construct, it raises, it
loops, it eats memory, it returns garbage, it kills its worker) is reported as one
:class:`CandidateError` with a ``kind`` from :data:`KINDS`, a one-line ``message`` written for the
LLM (line numbers refer to the candidate's own source) and an optional longer ``detail``.
"""

from __future__ import annotations

from typing import Any, Mapping

#: The failure kinds, in the order a candidate meets them (load time first, run time after).
KINDS: tuple[str, ...] = (
    "syntax",       # the text does not parse as Python
    "forbidden",    # a construct outside the allowlist (which one, where)
    "import",       # an import other than math / numpy
    "no_function",  # no usable reward function found in the text
    "exception",    # the candidate raised (trimmed traceback in detail)
    "timeout",      # a call or the whole evaluation ran past its wall-clock / CPU budget
    "memory",       # the candidate ran out of its memory allowance
    "non_finite",   # it returned NaN or +-inf
    "wrong_type",   # it returned something that is not a real scalar
    "magnitude",    # it returned a finite number larger than the allowed magnitude
    "crash",        # the worker process died (signal, interpreter failure)
)

#: Kinds that are detected before the candidate runs.
LOAD_KINDS: frozenset[str] = frozenset({"syntax", "forbidden", "import", "no_function"})

_MAX_MESSAGE = 300
_MAX_DETAIL = 4000


def _one_line(text: str, limit: int = _MAX_MESSAGE) -> str:
    line = " ".join(str(text).split())
    if len(line) > limit:
        line = line[: limit - 3] + "..."
    return line


class CandidateError(Exception):
    """A reward candidate failed.

    Args:
        kind: one of :data:`KINDS`.
        message: one line fit to show an LLM, e.g. ``"line 7: call to forbidden name 'open'"``.
            Newlines are folded and the text is trimmed to 300 characters.
        detail: longer text (a trimmed traceback into the candidate's own lines), may be ``""``.
            Trimmed to 4000 characters.

    Raises:
        ValueError: if ``kind`` is not one of :data:`KINDS`.
    """

    def __init__(self, kind: str, message: str, detail: str = "") -> None:
        if kind not in KINDS:
            raise ValueError(f"unknown CandidateError kind {kind!r}; expected one of {KINDS}")
        self.kind: str = kind
        self.message: str = _one_line(message)
        detail = str(detail)
        if len(detail) > _MAX_DETAIL:
            detail = detail[: _MAX_DETAIL - 20] + "\n... (trimmed)"
        self.detail: str = detail
        super().__init__(f"[{kind}] {self.message}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (CandidateError, (self.kind, self.message, self.detail))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CandidateError):
            return NotImplemented
        return (self.kind, self.message, self.detail) == (other.kind, other.message, other.detail)

    def __hash__(self) -> int:
        return hash((self.kind, self.message, self.detail))

    def __repr__(self) -> str:
        return f"CandidateError({self.kind!r}, {self.message!r})"

    @property
    def at_load(self) -> bool:
        """True when the failure was found before the candidate ran (syntax, AST checks)."""
        return self.kind in LOAD_KINDS

    def feedback(self) -> str:
        """The one-line text for LLM feedback: ``"<kind>: <message>"``."""
        return f"{self.kind}: {self.message}"

    def to_dict(self) -> dict[str, str]:
        """JSON-ready ``{"kind", "message", "detail"}``."""
        return {"kind": self.kind, "message": self.message, "detail": self.detail}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CandidateError":
        """Inverse of :meth:`to_dict`.

        Raises:
            ValueError: if ``d`` lacks ``kind`` or ``message`` or has an unknown kind.
        """
        if not isinstance(d, Mapping) or "kind" not in d or "message" not in d:
            raise ValueError(f"not a CandidateError dict (needs 'kind' and 'message'): {d!r}")
        return cls(str(d["kind"]), str(d["message"]), str(d.get("detail", "")))
