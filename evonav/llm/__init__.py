"""The LLM layer: proposers (LLM-backed and offline), the OpenAI-compatible backend, prompt
templates, record/replay of every exchange, and token/cost accounting. See ``docs/llm.md``.

Heavy modules (``backend`` imports the openai SDK) load on first use.
"""

from evonav.llm.base import (METRIC_DIRECTIONS, OPERATIONS, CandidateView, Feedback, OpContext,
                             Proposal, Proposer, Ranking, fallback_order, pareto_ranks)
from evonav.llm.errors import (LLMError, LLMRequestError, LLMResponseError, LLMUnavailableError,
                               ReplayMissError)
from evonav.llm.factory import make_proposer
from evonav.llm.record import ExchangeStore, RecordedBackend
from evonav.llm.usage import UsageLedger

__all__ = [
    "METRIC_DIRECTIONS", "OPERATIONS", "CandidateView", "Feedback", "OpContext", "Proposal",
    "Proposer", "Ranking", "fallback_order", "pareto_ranks", "LLMError", "LLMRequestError",
    "LLMResponseError", "LLMUnavailableError", "ReplayMissError", "make_proposer",
    "ExchangeStore", "RecordedBackend", "UsageLedger",
]
