"""Model-free proposer: genetic programming over a library of reward components.

``components`` (the term library), ``transforms`` (AST rewrites of foreign code), ``genome``
(candidate <-> code), ``operators`` (mutation, crossover, refinement, reflection), ``proposer``
(:class:`OfflineProposer`).
"""

from evonav.llm.offline.proposer import OFFLINE_MODEL, OfflineEngine, OfflineProposer

__all__ = ["OFFLINE_MODEL", "OfflineEngine", "OfflineProposer"]
