"""Turning an answer text into validated reward code, through the reward-candidate runtime.

:func:`check_answer` extracts the code from an LLM answer (fenced block or bare code) with
:func:`evonav.rewards.loader.extract_code`, loads it with :func:`~evonav.rewards.loader.
load_candidate` (parse + AST allowlist + function lookup) and, unless disabled, runs
:func:`evonav.rewards.sandbox.smoke_test` on it. Failures come back as the runtime's
:class:`~evonav.rewards.errors.CandidateError` one-line feedback, which the LLM proposer sends back
to the model when it asks again.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol


@dataclass(frozen=True)
class CheckResult:
    """Outcome of checking one answer.

    Attributes:
        source: the extracted code ('' when none could be extracted).
        error: one-line feedback (``"<kind>: <message>"``) or None when the code is valid.
        kind: the CandidateError kind, or None.
        func_name: the reward function the loader picked ('' when loading failed).
    """

    source: str
    error: str | None = None
    kind: str | None = None
    func_name: str = ""

    @property
    def ok(self) -> bool:
        return self.error is None


class Checker(Protocol):
    def __call__(self, text: str, func_name: str) -> CheckResult:
        """Extract and validate the code in ``text``."""
        ...


def check_answer(text: str, func_name: str | None = None, *, smoke: bool = True,
                 pool: Any = None) -> CheckResult:
    """Extract, load and (if ``smoke``) smoke-test the reward code in an answer text.

    ``func_name`` forces the reward function; None lets the loader pick it (``compute_reward``,
    ``compute_reward_v2``, ``seed_reward_func``, ... see :func:`evonav.rewards.loader.
    pick_function`). ``pool``: a :class:`evonav.rewards.sandbox.SandboxPool` to run the smoke
    test in (reuses its workers; without one each check starts a fresh worker, seconds)."""
    from evonav.rewards.errors import CandidateError
    from evonav.rewards.loader import extract_code, load_candidate

    source = ""
    try:
        source = extract_code(text)
        cand = load_candidate(source, func_name)
    except CandidateError as e:
        return CheckResult(source=source, error=e.feedback(), kind=e.kind)
    source = cand.source
    if smoke:
        if pool is not None:
            err = pool.smoke_test(cand)
        else:
            from evonav.rewards.sandbox import smoke_test

            err = smoke_test(cand)
        if err is not None:
            return CheckResult(source=source, error=err.feedback(), kind=err.kind,
                               func_name=cand.func_name)
    return CheckResult(source=source, func_name=cand.func_name)


def make_checker(smoke: bool = True, force_name: bool = False, pool: Any = None
                 ) -> Callable[[str, str], CheckResult]:
    """A :class:`Checker` bound to the reward runtime (``smoke`` as in :func:`check_answer`).

    ``force_name``: require the given function name; otherwise the loader picks the reward
    function, so an answer defining ``compute_reward_v2`` is accepted under that name.
    ``pool``: sandbox pool for the smoke tests (see :func:`check_answer`)."""
    def _check(text: str, func_name: str) -> CheckResult:
        return check_answer(text, func_name if force_name else None, smoke=smoke, pool=pool)
    return _check
