"""From LLM text to a checked :class:`Candidate`: extract the code, validate it, pick the reward
function.

Extraction (:func:`extract_code`): the fenced block (```` ```python ```` or a plain fence; an
unterminated fence at the end of a truncated answer counts) that defines the reward function;
without fences, the text from the first ``import`` / ``from`` / ``def`` line on, with trailing
prose dropped until it parses. A top-level ``if __name__ == "__main__":`` block (LLMs like to add
a usage example) is blanked out, keeping line numbers.

Picking (:func:`pick_function`): among top-level functions that no other top-level function
calls, prefer names containing ``reward``; among those the highest ``_vN`` suffix, then the one
defined last. So ``compute_reward``, ``compute_reward_v2`` (next to its parent), and the
paper's ``seed_reward_func`` are all found, and helpers are never picked.
"""

from __future__ import annotations

import ast
import hashlib
import re
from dataclasses import dataclass
from typing import Any, Mapping

from evonav.rewards.errors import CandidateError
from evonav.rewards.validate import SourceInfo, parse_source, parse_text, validate_source

_FENCE = re.compile(r"^[ \t]*(`{3,}|~{3,})[ \t]*([\w+-]*)[^\n]*$", re.M)
_CODE_START = re.compile(r"^(def |import |from |async def |class |@)", re.M)
_VERSION = re.compile(r"_v(\d+)$")
_DEF = re.compile(r"^\s*(?:async\s+)?def\s", re.M)

#: Largest LLM answer (characters) that is looked at at all; longer answers are rejected
#: before any extraction or parsing (the code itself is limited to ``MAX_SOURCE_CHARS``).
MAX_ANSWER_CHARS = 200_000
#: How many trailing prose lines :func:`_strip_prose` drops at most (each try is a parse).
_MAX_PROSE_TRIES = 40


def _normalise(text: str) -> str:
    return text.replace("\r\n", "\n").replace("\r", "\n").lstrip("\ufeff")


def _fenced_blocks(text: str) -> list[str]:
    """Contents of fenced code blocks, in order (an unterminated last fence runs to the end)."""
    blocks: list[str] = []
    marks = list(_FENCE.finditer(text))
    i = 0
    while i < len(marks):
        open_m = marks[i]
        fence = open_m.group(1)
        j = i + 1
        while j < len(marks) and not (marks[j].group(1).startswith(fence[0])
                                      and len(marks[j].group(1)) >= len(fence)
                                      and not marks[j].group(2)):
            j += 1
        start = open_m.end() + 1
        if j < len(marks):
            blocks.append(text[start:marks[j].start()])
            i = j + 1
        else:
            blocks.append(text[start:])
            break
    return blocks


def _parses(code: str) -> bool:
    try:
        parse_text(code)
        return True
    except (SyntaxError, ValueError, RecursionError, MemoryError, SystemError):
        return False


def _strip_prose(code: str) -> str:
    """Drop trailing lines until the code parses (prose after a bare definition)."""
    lines = code.split("\n")
    for end in range(len(lines), 0, -1):
        cand = "\n".join(lines[:end])
        if _DEF.search(cand) and _parses(cand):
            return cand
        if len(lines) - end > _MAX_PROSE_TRIES:
            break
    return code


def extract_code(text: str) -> str:
    """Extract the candidate's Python source from an LLM answer.

    Args:
        text: the raw answer (markdown with fences, or bare code, possibly with prose).

    Returns:
        The source text (stripped of surrounding blank lines; line 1 is the block's first line).

    Raises:
        CandidateError: ``no_function`` when the text contains no function definition;
            ``syntax`` if ``text`` is not a ``str``.
    """
    if not isinstance(text, str):
        raise CandidateError("syntax", f"expected text, got {type(text).__name__}")
    if len(text) > MAX_ANSWER_CHARS:  # before any regex or parse: a huge answer costs nothing
        raise CandidateError("forbidden", f"the answer is {len(text):,} characters; the limit is "
                                          f"{MAX_ANSWER_CHARS:,} (return one short code block)")
    text = _normalise(text)
    blocks = [b for b in _fenced_blocks(text) if _DEF.search(b)]
    if blocks:
        reward_blocks = [b for b in blocks if re.search(r"^def \w*reward\w*\s*\(", b, re.M)]
        code = (reward_blocks or blocks)[-1]
    else:
        if _parses(text) and _DEF.search(text):
            code = text
        else:
            m = _CODE_START.search(text)
            if m is None or not _DEF.search(text[m.start():]):
                raise CandidateError("no_function", "no Python function definition found in the "
                                     "answer; return one fenced ```python block with "
                                     "def compute_reward(inst, traj)")
            code = _strip_prose(text[m.start():])
    code = code.strip("\n")
    if not _DEF.search(code):
        raise CandidateError("no_function", "no Python function definition found in the answer")
    lines = code.split("\n")
    # dedent if the whole block is indented (fences inside lists)
    indents = [len(ln) - len(ln.lstrip()) for ln in lines if ln.strip()]
    if indents and min(indents) > 0:
        k = min(indents)
        lines = [ln[k:] if ln.strip() else "" for ln in lines]
    return "\n".join(lines) + "\n"


def strip_main_guard(source: str) -> str:
    """Blank out top-level ``if __name__ == "__main__":`` blocks (line numbers are kept)."""
    try:
        tree = parse_text(source)
    except (SyntaxError, ValueError, RecursionError, MemoryError, SystemError):
        return source
    spans = []
    for stmt in tree.body:
        if isinstance(stmt, ast.If) and isinstance(stmt.test, ast.Compare):
            t = stmt.test
            names = [t.left] + list(t.comparators)
            if any(isinstance(n, ast.Name) and n.id == "__name__" for n in names) and any(
                    isinstance(n, ast.Constant) and n.value == "__main__" for n in names):
                spans.append((stmt.lineno, stmt.end_lineno or stmt.lineno))
    if not spans:
        return source
    lines = source.split("\n")
    for a, b in spans:
        for k in range(a - 1, min(b, len(lines))):
            lines[k] = ""
    return "\n".join(lines).rstrip("\n") + "\n"


@dataclass(frozen=True)
class Candidate:
    """A checked reward candidate.

    Attributes:
        source: Python source (validated against the allowlist; line numbers in errors refer to it).
        func_name: the reward function inside ``source`` (called as ``func_name(inst, traj)``).
    """

    source: str
    func_name: str

    @property
    def digest(self) -> str:
        """sha256 hex of function name and source: identical code gives the same digest."""
        return hashlib.sha256(f"{self.func_name}\n{self.source}".encode()).hexdigest()

    def to_dict(self) -> dict[str, str]:
        return {"source": self.source, "func_name": self.func_name, "digest": self.digest}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Candidate":
        """Rebuild (and re-validate) a candidate from :meth:`to_dict` output."""
        return load_candidate(str(d["source"]), func_name=str(d["func_name"]))


def pick_function(info: SourceInfo, func_name: str | None = None) -> str:
    """Choose the reward function among the top-level functions (see module docstring).

    Raises:
        CandidateError: ``no_function`` if there is none, ``func_name`` is missing, or the chosen
            function cannot be called as ``f(inst, traj)``.
    """
    funcs = info.functions
    if not funcs:
        raise CandidateError("no_function", "no top-level function defined; define "
                             "def compute_reward(inst, traj)")
    if func_name is not None:
        f = info.function(func_name)
        if f is None:
            raise CandidateError("no_function", f"function '{func_name}' not found (defined: "
                                 + ", ".join(x.name for x in funcs) + ")")
    else:
        called = set().union(*(x.references - {x.name} for x in funcs))
        roots = [x for x in funcs if x.name not in called] or list(funcs)
        pool = [x for x in roots if "reward" in x.name.lower()] or roots
        order = {x.name: k for k, x in enumerate(funcs)}

        def version(x: Any) -> int:
            m = _VERSION.search(x.name)
            return int(m.group(1)) if m else 1 if "reward" in x.name.lower() else 0

        f = max(pool, key=lambda x: (version(x), order[x.name]))
    ok = ((f.n_positional >= 2 or f.has_varargs) and f.n_required <= 2 and f.required_kwonly == 0)
    if not ok:
        raise CandidateError("no_function", f"line {f.lineno}: function '{f.name}' must be callable "
                             "as f(inst, traj) (two positional parameters)")
    return f.name


def load_candidate(text_or_source: str, func_name: str | None = None) -> Candidate:
    """Extract, validate and pick: the whole load-time path.

    Args:
        text_or_source: an LLM answer or plain source.
        func_name: force this function instead of picking one.

    Returns:
        A :class:`Candidate` whose source passed every static check.

    Raises:
        CandidateError: ``no_function``, ``syntax``, ``import`` or ``forbidden``.
    """
    try:
        code = strip_main_guard(extract_code(text_or_source))
        parse_source(code)
        info = validate_source(code)
    except (SystemError, RecursionError, MemoryError) as e:  # the checks' own limits
        raise CandidateError("syntax", f"source cannot be checked: {type(e).__name__}: "
                             f"{str(e)[:200]}") from None
    return Candidate(source=code, func_name=pick_function(info, func_name))
