"""The Stage I host and fork server against their candidates (issue 28): parsing in parallel
threads never raises out of the host (finding 6)."""

from __future__ import annotations

import gc
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

from evonav.rewards.errors import CandidateError
from evonav.rewards.loader import load_candidate

#: Nested deep enough that the AST constructor recurses, shallow enough for the allowlist.
NESTED = ("def compute_reward(inst, traj):\n"
          + ("    x = " + "[" * 60 + "1" + "]" * 60 + "\n") * 10 + "    return 0.0\n")


class _Finaliser:
    def __del__(self) -> None:  # Python code run by the GC: a thread switch can happen here
        sum(range(50))


def _garbage() -> None:
    for _ in range(200):
        a, b = _Finaliser(), _Finaliser()
        a.o, b.o = b, a


def test_parallel_parsing_never_raises_from_the_host():
    """Finding 6: CPython 3.11 shares the AST constructor's recursion counter between threads;
    candidates checked in parallel (``SandboxPool.evaluate_many``) must each get a typed result,
    never ``SystemError: AST constructor recursion depth mismatch``."""
    def one(_: int) -> str:
        _garbage()
        try:
            load_candidate(NESTED)
        except CandidateError as e:
            return e.kind
        except BaseException as e:  # noqa: BLE001 - what the test looks for
            return f"{type(e).__name__}: {e}"
        return "ok"

    old_sw, old_th = sys.getswitchinterval(), gc.get_threshold()
    sys.setswitchinterval(1e-6)
    gc.set_threshold(50, 5, 5)
    try:
        with ThreadPoolExecutor(8) as ex:
            out = list(ex.map(one, range(80)))
    finally:
        sys.setswitchinterval(old_sw)
        gc.set_threshold(*old_th)
    assert set(out) == {"ok"}, sorted(set(out))


@pytest.mark.parametrize("exc", [SystemError("AST constructor recursion depth mismatch"),
                                 RecursionError("deep"), MemoryError()])
def test_checker_errors_are_typed_candidate_failures(monkeypatch, exc):
    """Whatever the checks raise on a candidate's text is a failure of that candidate."""
    from evonav.rewards import loader, pool

    def boom(_code: str) -> None:
        raise exc

    monkeypatch.setattr(loader, "validate_source", boom)
    with pytest.raises(CandidateError) as e:
        load_candidate("def compute_reward(inst, traj):\n    return 0.0\n")
    assert e.value.kind == "syntax"
    monkeypatch.setattr(pool, "load_candidate", lambda _t: (_ for _ in ()).throw(exc))
    got = pool._load("def compute_reward(inst, traj):\n    return 0.0\n")
    assert isinstance(got, CandidateError) and got.kind == "syntax"
