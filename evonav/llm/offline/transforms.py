"""AST-level program transformations on reward code that the offline proposer did not write
(the seed, LLM candidates): locating the reward function, renaming it, turning a module into an
embeddable *base* part, and perturbing its numeric constants (weights, radii, thresholds).
"""

from __future__ import annotations

import ast
import math
import random
from dataclasses import dataclass

#: Name the embedded base reward gets inside an offline candidate.
BASE_FUNC = "_base_reward"

#: Imports every offline candidate starts with (dropped from an embedded base to avoid repeats).
HEADER_IMPORTS = ("import math", "import numpy as np")


class TransformError(ValueError):
    """The code cannot be transformed (does not parse, has no reward function)."""


def parse(source: str) -> ast.Module:
    try:
        return ast.parse(source)
    except SyntaxError as e:
        raise TransformError(f"reward code does not parse: line {e.lineno}: {e.msg}") from None


def find_reward_function(tree: ast.Module, preferred: str = "compute_reward") -> ast.FunctionDef:
    """The top-level function named ``preferred``, else the last top-level function taking at
    least two positional arguments (``inst, traj``).

    Raises:
        TransformError: no such function.
    """
    defs = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
    for d in defs:
        if d.name == preferred:
            return d
    cands = [d for d in defs if len(d.args.posonlyargs) + len(d.args.args) >= 2]
    if not cands:
        raise TransformError(f"no reward function found (expected def {preferred}(inst, traj))")
    return cands[-1]


class _Renamer(ast.NodeTransformer):
    def __init__(self, old: str, new: str) -> None:
        self.old, self.new = old, new

    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.AST:
        if node.name == self.old:
            node.name = self.new
        self.generic_visit(node)
        return node

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id == self.old:
            node.id = self.new
        return node


def rename_function(source: str, old: str, new: str) -> str:
    """Rename function ``old`` (definition and every reference) to ``new``; returns unparsed code."""
    tree = parse(source)
    tree = _Renamer(old, new).visit(tree)
    return ast.unparse(ast.fix_missing_locations(tree))


def _is_header_import(node: ast.stmt) -> bool:
    return isinstance(node, ast.Import) and ast.unparse(node) in HEADER_IMPORTS


def as_base_module(source: str, func_name: str = "compute_reward") -> str:
    """``source`` rewritten so that its reward function is called :data:`BASE_FUNC`, without the
    standard header imports; canonical ``ast.unparse`` text (comments are dropped).

    Raises:
        TransformError: the code does not parse or has no reward function.
    """
    tree = parse(source)
    fn = find_reward_function(tree, func_name)
    tree = _Renamer(fn.name, BASE_FUNC).visit(tree)
    body = [n for n in tree.body if not _is_header_import(n)]
    return ast.unparse(ast.fix_missing_locations(ast.Module(body=body, type_ignores=[])))


def split_base(source: str, func_name: str = "compute_reward") -> str:
    """Inverse of embedding: everything except the header imports and ``func_name``'s
    definition, unparsed (used to recover the base part of an offline candidate)."""
    tree = parse(source)
    body = [n for n in tree.body if not _is_header_import(n)
            and not (isinstance(n, ast.FunctionDef) and n.name == func_name)]
    return ast.unparse(ast.Module(body=body, type_ignores=[]))


def round_sig(v: float, digits: int = 4) -> float:
    """``v`` rounded to ``digits`` significant digits."""
    return float(f"{v:.{digits}g}")


@dataclass(frozen=True)
class ConstantChange:
    """One rewritten literal: line in the transformed text, old and new value."""

    line: int
    old: float
    new: float


_SKIP_CALLS = {"range", "len", "reshape", "int", "round", "zeros", "ones", "full", "arange",
               "empty", "eye", "tile", "repeat", "expand_dims", "take", "roll"}
_INT_PARENTS = (ast.Assign, ast.AnnAssign, ast.AugAssign, ast.Return)


class _ConstPerturber(ast.NodeTransformer):
    """Rewrite numeric literals that act as tunable values (see :func:`perturb_constants`)."""

    def __init__(self, rng: random.Random, sigma: float, prob: float, only: str | None) -> None:
        self.rng, self.sigma, self.prob, self.only = rng, sigma, prob, only
        self.stack: list[ast.AST] = []
        self.changes: list[ConstantChange] = []
        self._in_scope = only is None

    def generic_visit(self, node: ast.AST) -> ast.AST:
        self.stack.append(node)
        try:
            return super().generic_visit(node)
        finally:
            self.stack.pop()

    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.AST:
        if self.only is not None and node.name == self.only:
            prev, self._in_scope = self._in_scope, True
            try:
                return self.generic_visit(node)
            finally:
                self._in_scope = prev
        # defaults of arguments are never touched
        return self.generic_visit(node)

    def _eligible(self, node: ast.Constant, is_int: bool) -> bool:
        if not self._in_scope:
            return False
        parent = self.stack[-1] if self.stack else None
        if isinstance(parent, ast.arguments):
            return False
        chain = [*self.stack, node]
        for j in range(len(chain) - 1):
            anc = chain[j]
            if isinstance(anc, ast.BinOp) and isinstance(anc.op, ast.Pow) \
                    and anc.right is chain[j + 1]:
                return False  # exponents (x ** 2, 2 ** (k + 2)) are structure, not weights
        for anc in reversed(self.stack):
            if isinstance(anc, (ast.Subscript, ast.Slice, ast.keyword, ast.arguments)):
                return False
            if isinstance(anc, ast.Call):
                f = anc.func
                name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
                if name in _SKIP_CALLS:
                    return False
            if isinstance(anc, (ast.FunctionDef, ast.Lambda)):
                break
        if is_int:
            p = parent
            i = len(self.stack) - 1
            while isinstance(p, ast.UnaryOp) and i > 0:
                i -= 1
                p = self.stack[i]
            ok = isinstance(p, _INT_PARENTS) or (
                isinstance(p, ast.BinOp) and isinstance(p.op, (ast.Mult, ast.Div, ast.Add,
                                                               ast.Sub)))
            if not ok:
                return False
        return True

    def visit_Constant(self, node: ast.Constant) -> ast.AST:
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return node
        if v == 0 or not math.isfinite(float(v)):
            return node
        if not self._eligible(node, isinstance(v, int)):
            return node
        if self.rng.random() >= self.prob:
            return node
        new = round_sig(float(v) * math.exp(self.rng.gauss(0.0, self.sigma)))
        if new == float(v):
            new = round_sig(float(v) * (1.1 if self.rng.random() < 0.5 else 0.9))
        self.changes.append(ConstantChange(getattr(node, "lineno", 0), float(v), new))
        return ast.copy_location(ast.Constant(new), node)


def perturb_constants(source: str, rng: random.Random, *, sigma: float = 0.3, prob: float = 0.5,
                      only: str | None = None, at_least_one: bool = True
                      ) -> tuple[str, list[ConstantChange]]:
    """Multiply tunable numeric literals by ``exp(N(0, sigma))`` (sign kept, 4 significant digits).

    Tunable literals: non-zero floats anywhere, and non-zero ints that are assigned, returned or
    an operand of ``+ - * /``; never indices/slices, keyword arguments (``axis=1``), exponents,
    argument defaults, or arguments of ``range``/``len``/``reshape``/array constructors.

    Args:
        source: the code.
        rng: random source.
        sigma: log-normal scale of the factor.
        prob: chance that each eligible literal changes.
        only: restrict to the function of this name (None: whole module).
        at_least_one: when no literal changed by chance, change one eligible literal.
    Returns:
        The unparsed new code and the list of changes (empty if nothing was eligible).
    """
    tree = parse(source)
    t = _ConstPerturber(rng, sigma, prob, only)
    new_tree = t.visit(tree)
    if not t.changes and at_least_one:
        probe = _ConstPerturber(random.Random(0), sigma, 1.0, only)
        probe.visit(parse(source))
        if probe.changes:
            pick = rng.randrange(len(probe.changes))
            t2 = _OnlyNth(rng, sigma, only, pick)
            new_tree = t2.visit(parse(source))
            t = t2
    return ast.unparse(ast.fix_missing_locations(new_tree)), list(t.changes)


class _OnlyNth(_ConstPerturber):
    """Perturb exactly the ``nth`` eligible literal."""

    def __init__(self, rng: random.Random, sigma: float, only: str | None, nth: int) -> None:
        super().__init__(rng, sigma, 1.0, only)
        self.nth = nth
        self.seen = 0

    def visit_Constant(self, node: ast.Constant) -> ast.AST:
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v == 0 \
                or not math.isfinite(float(v)) or not self._eligible(node, isinstance(v, int)):
            return node
        k = self.seen
        self.seen += 1
        if k != self.nth:
            return node
        return super().visit_Constant(node)


def count_tunable_constants(source: str, only: str | None = None) -> int:
    """How many literals :func:`perturb_constants` could change."""
    probe = _ConstPerturber(random.Random(0), 0.3, 1.0, only)
    probe.visit(parse(source))
    return len(probe.changes)
