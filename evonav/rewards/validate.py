"""Static checks of a candidate's source: parse, then an AST allowlist.

The checks run in the parent process on text only (nothing is compiled or executed here). They
are the first of three walls: the AST allowlist (this module), the restricted namespace the code
executes in (:mod:`evonav.rewards.namespace`), and the OS limits of the worker process
(:mod:`evonav.rewards.sandbox`). Each rejection names the construct and the line, counted in the
candidate's own source, so an LLM can fix it.

What is allowed, in one paragraph: module level holds imports of ``math`` / ``numpy`` (any alias,
``from numpy import norm``-style included), function definitions, constant assignments (numbers,
strings, tuples and arithmetic on them, ``math``/``np`` constants) and docstrings. Inside
functions any ordinary statement works (loops, comprehensions, lambdas, helper functions,
``try``/``except <Exception subclass>``, ``with np.errstate(...)``), except: ``global`` /
``nonlocal``, classes, ``async``, generators, decorators, ``finally`` clauses, bare ``except`` or
``except BaseException``, assignment to attributes, attributes starting with ``_``, frame / code /
I/O attributes, mutable default arguments, the names in :data:`FORBIDDEN_NAMES`, and NumPy
functions outside the curated list (file I/O in particular).
"""

from __future__ import annotations

import ast
import string
import threading
from dataclasses import dataclass, field

from evonav.rewards.errors import CandidateError
from evonav.rewards.namespace import (CATCHABLE_NAMES, LINALG_NAMES, MATH_NAMES,
                                      NUMPY_NAMES)

#: Largest accepted source text (characters) and AST size (nodes).
MAX_SOURCE_CHARS = 100_000
MAX_AST_NODES = 40_000
#: Deepest accepted nesting of syntax nodes (compiling deeper trees can exhaust the C stack).
MAX_AST_DEPTH = 100

#: Modules a candidate may import (``numpy.linalg`` also as ``from numpy import linalg``).
ALLOWED_MODULES: dict[str, frozenset[str]] = {
    "math": frozenset(MATH_NAMES),
    "numpy": frozenset(NUMPY_NAMES) | {"linalg"},
    "numpy.linalg": frozenset(LINALG_NAMES),
}

#: Names that may not appear at all (calls, references or rebinding).
FORBIDDEN_NAMES: frozenset[str] = frozenset({
    "exec", "eval", "compile", "open", "getattr", "setattr", "delattr", "hasattr", "globals",
    "locals", "vars", "dir", "__import__", "breakpoint", "input", "help", "exit", "quit", "type",
    "object", "super", "memoryview", "classmethod", "staticmethod", "property", "id", "callable",
    "bytearray", "bytes", "issubclass", "license", "credits", "copyright", "aiter",
    "anext", "BaseException", "SystemExit", "KeyboardInterrupt", "GeneratorExit",
})

#: NumPy names whose absence is worth a specific message (file and foreign-memory access).
NUMPY_IO_NAMES: frozenset[str] = frozenset({
    "load", "save", "savez", "savez_compressed", "savetxt", "loadtxt", "genfromtxt", "fromfile",
    "tofile", "memmap", "fromregex", "DataSource", "lib", "ctypeslib", "f2py", "testing",
    "distutils", "show_config", "show_runtime", "from_dlpack", "frombuffer", "random",
    "set_printoptions", "seterr", "seterrcall", "setbufsize", "get_include",
})

#: Attribute names that get a specific message when used (file I/O of arrays, raw memory, flags,
#: views that share memory, and Python frame / code / generator internals). Every attribute not in
#: :data:`ALLOWED_ATTRS` is rejected anyway; these only explain why.
FORBIDDEN_ATTRS: frozenset[str] = frozenset({
    "tofile", "dump", "dumps", "ctypes", "setflags", "flags", "base", "obj", "data", "setfield",
    "getfield", "byteswap", "view", "strides", "tobytes", "format", "format_map", "mro", "load",
    "save", "savez", "savez_compressed", "savetxt", "loadtxt", "genfromtxt", "fromfile", "memmap",
    "fromregex", "DataSource", "ctypeslib", "lib", "f2py", "testing", "random", "seterr",
    "seterrcall", "set_printoptions", "gi_frame", "gi_code", "gi_yieldfrom", "gi_running",
    "gi_suspended", "cr_frame", "cr_code", "cr_await", "cr_origin", "ag_frame", "ag_code",
    "ag_await", "f_globals", "f_locals", "f_builtins", "f_back", "f_code", "f_trace", "f_lasti",
    "tb_frame", "tb_next", "co_code", "co_consts", "co_names", "func_globals", "func_code",
    "with_traceback", "traceback",
})

#: The only attribute names a candidate may read on values (anything but the imported modules,
#: whose names are checked against the curated module lists): NumPy array methods and read-only
#: properties, ``dtype`` / ``finfo`` fields, ufunc methods, and the usual methods of dict, list,
#: set, str, int, float and exceptions. Everything else is rejected at load time, so there is no
#: route to ``.base``, ``.ctypes``, ``.data``, ``__array_interface__``, frames or tracebacks.
ALLOWED_ATTRS: frozenset[str] = frozenset("""
all any argmax argmin argpartition argsort astype clip compress conj conjugate copy cumprod
cumsum diagonal dot fill flatten item max mean min nonzero partition prod ravel repeat reshape
round searchsorted sort squeeze std sum swapaxes take tolist trace transpose var
shape ndim size dtype T real imag itemsize nbytes
kind name char num
eps max min tiny resolution bits smallest_normal precision epsneg
reduce accumulate outer at
get keys values items setdefault update pop popitem clear
append extend insert remove index count reverse
add discard union intersection difference symmetric_difference issubset issuperset isdisjoint
join split rsplit strip lstrip rstrip lower upper startswith endswith replace find rfind
splitlines isdigit isalpha zfill ljust rjust center title capitalize
is_integer bit_length as_integer_ratio
args
""".split())

_MODULE_LEVEL_CALLS = frozenset({"float", "int", "abs", "round", "min", "max", "pow", "len"})

_FORBIDDEN_NODES: dict[type, str] = {
    ast.ClassDef: "class definitions are not allowed",
    ast.AsyncFunctionDef: "async functions are not allowed",
    ast.Await: "await is not allowed",
    ast.AsyncFor: "async for is not allowed",
    ast.AsyncWith: "async with is not allowed",
    ast.Global: "'global' is not allowed (no state may be kept between calls)",
    ast.Nonlocal: "'nonlocal' is not allowed (no state may be kept between calls)",
    ast.Yield: "generators (yield) are not allowed; build a list instead",
    ast.YieldFrom: "generators (yield from) are not allowed; build a list instead",
}
# ``match`` works with literal, sequence, capture and or-patterns; class patterns
# (``case C(attr=x)``) read attributes by name and mapping patterns read keys, both past every
# other check, so they are rejected.
_FORBIDDEN_NODES[ast.MatchClass] = ("class patterns in 'match' (case C(...)) are not allowed "
                                    "(they read attributes by name); compare values with if/elif")
_FORBIDDEN_NODES[ast.MatchMapping] = ("mapping patterns in 'match' (case {...}) are not allowed; "
                                      "read keys with inst[...] and compare with if/elif")
if hasattr(ast, "TryStar"):
    _FORBIDDEN_NODES[ast.TryStar] = "'except*' is not allowed"


@dataclass(frozen=True)
class FunctionInfo:
    """A top-level function of the candidate."""

    name: str
    lineno: int
    n_positional: int          # positional parameters (posonly + regular)
    n_required: int            # positional parameters without a default
    has_varargs: bool
    required_kwonly: int       # keyword-only parameters without a default
    references: frozenset[str]  # names loaded anywhere in its body


@dataclass(frozen=True)
class SourceInfo:
    """Result of :func:`validate_source`: the parsed module and its top-level functions."""

    tree: ast.Module
    functions: tuple[FunctionInfo, ...] = field(default_factory=tuple)

    def function(self, name: str) -> FunctionInfo | None:
        for f in self.functions:
            if f.name == name:
                return f
        return None


def _err(kind: str, node: ast.AST | None, text: str) -> CandidateError:
    line = getattr(node, "lineno", None)
    prefix = f"line {line}: " if line else ""
    return CandidateError(kind, prefix + text)


#: One lock for every parse of candidate text in this process: CPython 3.11 keeps the AST
#: constructor's recursion counter per interpreter, not per thread, so two threads parsing at
#: once (``SandboxPool.evaluate_many``) can fail with ``SystemError: AST constructor recursion
#: depth mismatch``.
_PARSE_LOCK = threading.RLock()


def parse_text(source: str, filename: str = "<candidate>") -> ast.Module:
    """``ast.parse`` of untrusted text, the one place it is done: under :data:`_PARSE_LOCK`, and
    a ``SystemError`` / ``RecursionError`` / ``MemoryError`` of the parser (deep nesting, a
    huge text) becomes a ``SyntaxError``, so no candidate's text raises anything else."""
    with _PARSE_LOCK:
        try:
            return ast.parse(source, filename=filename, mode="exec")
        except (SystemError, RecursionError, MemoryError) as e:
            raise SyntaxError(f"the parser gave up ({type(e).__name__}: {str(e)[:200]})"
                              ) from None


def parse_source(source: str) -> ast.Module:
    """Parse candidate source text.

    Raises:
        CandidateError: ``forbidden`` if the text is longer than :data:`MAX_SOURCE_CHARS` or
            not a ``str``; ``syntax`` when it does not parse (with the line).
    """
    if not isinstance(source, str):
        raise CandidateError("syntax",
                             f"candidate source must be text, got {type(source).__name__}")
    if len(source) > MAX_SOURCE_CHARS:
        raise CandidateError("forbidden", f"source is {len(source):,} characters; the limit is "
                                          f"{MAX_SOURCE_CHARS:,}")
    try:
        return parse_text(source)
    except SyntaxError as e:
        where = f"line {e.lineno}: " if e.lineno else ""
        raise CandidateError("syntax", f"{where}{type(e).__name__}: {e.msg}",
                             _syntax_detail(source, e)) from None
    except (ValueError, RecursionError, MemoryError, OverflowError) as e:
        raise CandidateError("syntax", f"source cannot be parsed: {type(e).__name__}: {e}") from None


def _syntax_detail(source: str, e: SyntaxError) -> str:
    if not e.lineno:
        return ""
    lines = source.splitlines()
    if 1 <= e.lineno <= len(lines):
        text = lines[e.lineno - 1]
        caret = " " * max((e.offset or 1) - 1, 0) + "^"
        return f"line {e.lineno}:\n    {text}\n    {caret}\n{type(e).__name__}: {e.msg}"
    return ""


def _is_ascii(name: str) -> bool:
    return name.isascii()


def _format_fields_safe(fmt: str) -> bool:
    """True if a str.format template only has plain positional/keyword fields (no ``.`` / ``[``)."""
    try:
        for _, fname, spec, _ in string.Formatter().parse(fmt):
            if fname is None:
                continue
            if "." in fname or "[" in fname or "{" in (spec or ""):
                return False
    except ValueError:
        return False
    return True


def _too_deep(tree: ast.AST, limit: int) -> ast.AST | None:
    """The first node nested deeper than ``limit`` (iterative walk), or None."""
    stack: list[tuple[ast.AST, int]] = [(tree, 0)]
    while stack:
        node, d = stack.pop()
        if d > limit:
            return node
        stack.extend((c, d + 1) for c in ast.iter_child_nodes(node))
    return None


class _Checker:
    def __init__(self, tree: ast.Module) -> None:
        self.tree = tree
        self.aliases: dict[str, str] = {}   # local name -> module ("numpy", "math", "numpy.linalg")
        self.from_imports: set[str] = set()

    # ---------------------------------------------------------------- imports
    def check_import(self, node: ast.Import | ast.ImportFrom) -> None:
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name not in ALLOWED_MODULES:
                    raise _err("import", node, f"import of '{a.name}' is not allowed "
                                               "(only math and numpy)")
                if a.asname is not None:
                    self.aliases[a.asname] = a.name
                else:
                    self.aliases[a.name.split(".")[0]] = a.name.split(".")[0]
            return
        mod = node.module or ""
        if node.level:
            raise _err("import", node, "relative imports are not allowed (only math and numpy)")
        if mod not in ALLOWED_MODULES:
            raise _err("import", node, f"import from '{mod}' is not allowed (only math and numpy)")
        allowed = ALLOWED_MODULES[mod]
        for a in node.names:
            if a.name == "*":
                raise _err("forbidden", node, f"'from {mod} import *' is not allowed; "
                                              "import the names you use")
            if a.name not in allowed:
                raise _err("forbidden", node, self._module_attr_message(mod, a.name))
            local = a.asname or a.name
            if mod == "numpy" and a.name == "linalg":
                self.aliases[local] = "numpy.linalg"
            else:
                self.from_imports.add(local)

    @staticmethod
    def _module_attr_message(mod: str, name: str) -> str:
        if name in NUMPY_IO_NAMES or name in FORBIDDEN_ATTRS:
            return (f"{mod}.{name} is not available in the reward sandbox "
                    "(no file, memory or global-state access)")
        return (f"{mod}.{name} is not available in the reward sandbox "
                "(only computational functions of math / numpy)")

    # ---------------------------------------------------------------- module level
    def _is_constant_expr(self, node: ast.AST) -> bool:
        if isinstance(node, ast.Constant):
            return True
        if isinstance(node, ast.Tuple):
            return all(self._is_constant_expr(e) for e in node.elts)
        if isinstance(node, ast.UnaryOp):
            return self._is_constant_expr(node.operand)
        if isinstance(node, ast.BinOp):
            return self._is_constant_expr(node.left) and self._is_constant_expr(node.right)
        if isinstance(node, ast.BoolOp):
            return all(self._is_constant_expr(v) for v in node.values)
        if isinstance(node, ast.Compare):
            return self._is_constant_expr(node.left) and all(
                self._is_constant_expr(c) for c in node.comparators)
        if isinstance(node, ast.IfExp):
            return all(self._is_constant_expr(n) for n in (node.test, node.body, node.orelse))
        if isinstance(node, ast.Name):
            return node.id not in self.aliases   # another constant, not a module
        if isinstance(node, ast.Attribute):
            return isinstance(node.value, ast.Name) and node.value.id in self.aliases
        if isinstance(node, ast.Call):
            f = node.func
            ok_func = (isinstance(f, ast.Name) and f.id in _MODULE_LEVEL_CALLS) or (
                isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name)
                and self.aliases.get(f.value.id) == "math")
            return ok_func and all(self._is_constant_expr(a) for a in node.args) and not node.keywords
        return False

    def check_module_level(self) -> None:
        for stmt in self.tree.body:
            if isinstance(stmt, (ast.Import, ast.ImportFrom, ast.FunctionDef, ast.Pass)):
                continue
            if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and isinstance(
                    stmt.value.value, str):
                continue  # docstring / bare string
            if isinstance(stmt, (ast.Assign, ast.AnnAssign)):
                targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
                for t in targets:
                    names = t.elts if isinstance(t, ast.Tuple) else [t]
                    if not all(isinstance(n, ast.Name) for n in names):
                        raise _err("forbidden", stmt, "module-level assignments may only bind "
                                                      "plain names to constants")
                if stmt.value is None or not self._is_constant_expr(stmt.value):
                    raise _err("forbidden", stmt, "module-level values must be constants "
                               "(numbers, strings, tuples); create lists, dicts and arrays inside "
                               "the function so no state is kept between calls")
                continue
            if isinstance(stmt, ast.ClassDef):
                raise _err("forbidden", stmt, _FORBIDDEN_NODES[ast.ClassDef])
            if isinstance(stmt, ast.AsyncFunctionDef):
                raise _err("forbidden", stmt, _FORBIDDEN_NODES[ast.AsyncFunctionDef])
            raise _err("forbidden", stmt, f"module-level '{type(stmt).__name__}' statement is not "
                       "allowed; put code inside the reward function (module level may hold "
                       "imports, function definitions and constants)")

    # ---------------------------------------------------------------- all nodes
    def _check_defaults(self, node: ast.AST, args: ast.arguments) -> None:
        pos = args.posonlyargs + args.args
        pairs = list(zip(pos[len(pos) - len(args.defaults):], args.defaults))
        pairs += [(a, d) for a, d in zip(args.kwonlyargs, args.kw_defaults) if d is not None]
        for a, d in pairs:
            if not self._is_constant_expr(d):
                raise _err("forbidden", d, f"default value of parameter '{a.arg}' must be a constant"
                           " (mutable defaults keep state between calls)")

    def _check_name(self, node: ast.AST, name: str, what: str = "name") -> None:
        if not _is_ascii(name):
            raise _err("forbidden", node, f"{what} '{name}' contains non-ASCII characters "
                                          "(use plain ASCII identifiers)")
        if name.startswith("__"):
            raise _err("forbidden", node, f"use of dunder name '{name}' is not allowed")
        if name in FORBIDDEN_NAMES:
            raise _err("forbidden", node, f"use of forbidden name '{name}'")

    def check_node(self, node: ast.AST) -> None:
        t = type(node)
        if t in _FORBIDDEN_NODES:
            raise _err("forbidden", node, _FORBIDDEN_NODES[t])
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            self.check_import(node)
            for a in node.names:
                if a.asname:
                    self._check_name(node, a.asname)
        elif isinstance(node, ast.Name):
            self._check_name(node, node.id)
        elif isinstance(node, ast.arg):
            self._check_name(node, node.arg, "parameter")
        elif isinstance(node, ast.keyword):
            if node.arg is not None:
                self._check_name(node, node.arg, "keyword")
        elif isinstance(node, (ast.FunctionDef, ast.Lambda)):
            if isinstance(node, ast.FunctionDef):
                self._check_name(node, node.name, "function name")
                if node.decorator_list:
                    raise _err("forbidden", node, f"decorators are not allowed (on '{node.name}')")
            self._check_defaults(node, node.args)
        elif isinstance(node, ast.Attribute):
            self.check_attribute(node)
        elif isinstance(node, ast.Try):
            if node.finalbody:
                raise _err("forbidden", node.finalbody[0], "'finally' clauses are not allowed")
            for h in node.handlers:
                self.check_handler(h)
        elif isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Attribute) and f.attr == "format":
                if not (isinstance(f.value, ast.Constant) and isinstance(f.value.value, str)
                        and _format_fields_safe(f.value.value)):
                    raise _err("forbidden", node, "str.format is only allowed on a literal "
                               "template with plain fields; use an f-string")
        elif isinstance(node, (ast.MatchAs, ast.MatchStar)):
            if node.name:
                self._check_name(node, node.name)

    def check_handler(self, h: ast.ExceptHandler) -> None:
        if h.type is None:
            raise _err("forbidden", h, "bare 'except:' is not allowed; catch a specific "
                                       "exception such as 'except Exception:'")
        types = h.type.elts if isinstance(h.type, ast.Tuple) else [h.type]
        for ty in types:
            if not (isinstance(ty, ast.Name) and ty.id in CATCHABLE_NAMES):
                shown = ast.unparse(ty) if hasattr(ast, "unparse") else "?"
                raise _err("forbidden", h, f"'except {shown}' is not allowed; catch one of "
                           + ", ".join(sorted(CATCHABLE_NAMES)))
        if h.name:
            self._check_name(h, h.name)

    def check_attribute(self, node: ast.Attribute) -> None:
        a = node.attr
        if not _is_ascii(a):
            raise _err("forbidden", node, f"attribute '{a}' contains non-ASCII characters")
        if a.startswith("_"):
            raise _err("forbidden", node, f"access to private or dunder attribute '{a}' is not "
                                          "allowed")
        if isinstance(node.ctx, (ast.Store, ast.Del)):
            raise _err("forbidden", node, f"assignment to attribute '{a}' is not allowed (no state "
                                          "may be attached to objects)")
        base = node.value
        if isinstance(base, ast.Name) and base.id in self.aliases:
            mod = self.aliases[base.id]
            if a not in ALLOWED_MODULES[mod]:
                raise _err("forbidden", node, self._module_attr_message(mod, a))
            return
        if isinstance(base, ast.Attribute) and isinstance(base.value, ast.Name) and \
                self.aliases.get(base.value.id) == "numpy" and base.attr == "linalg":
            if a not in ALLOWED_MODULES["numpy.linalg"]:
                raise _err("forbidden", node, self._module_attr_message("numpy.linalg", a))
            return
        if a == "format" and isinstance(base, ast.Constant) and isinstance(base.value, str) \
                and _format_fields_safe(base.value):
            return  # a literal template with plain fields: no attribute walk possible
        if a in FORBIDDEN_ATTRS:
            raise _err("forbidden", node, f"attribute '{a}' is not allowed in the reward sandbox "
                                          "(file, memory, flag, view, format or frame access)")
        if a not in ALLOWED_ATTRS:
            raise _err("forbidden", node, f"attribute '.{a}' is not available in the reward "
                       "sandbox (allowed: NumPy array methods and properties such as .shape, "
                       ".sum(), .reshape(), and the usual dict / list / str methods)")

    # ---------------------------------------------------------------- driver
    def run(self) -> SourceInfo:
        nodes = list(ast.walk(self.tree))
        if len(nodes) > MAX_AST_NODES:
            raise CandidateError("forbidden", f"source has {len(nodes):,} syntax nodes; the limit "
                                              f"is {MAX_AST_NODES:,}")
        deep = _too_deep(self.tree, MAX_AST_DEPTH)
        if deep is not None:
            raise _err("forbidden", deep, f"expressions are nested more than {MAX_AST_DEPTH} "
                                          "levels deep; split them into several statements")
        # imports first (anywhere), so aliases are known when attributes are checked
        for n in nodes:
            if isinstance(n, (ast.Import, ast.ImportFrom)):
                self.check_import(n)
        self.check_module_level()
        for n in sorted(nodes, key=lambda n: (getattr(n, "lineno", 0), getattr(n, "col_offset", 0))):
            self.check_node(n)
        return SourceInfo(tree=self.tree, functions=_functions(self.tree))


def _functions(tree: ast.Module) -> tuple[FunctionInfo, ...]:
    """The top-level functions of a module (for :func:`~evonav.rewards.loader.pick_function`)."""
    funcs = []
    for stmt in tree.body:
        if isinstance(stmt, ast.FunctionDef):
            a = stmt.args
            pos = a.posonlyargs + a.args
            refs = frozenset(n.id for n in ast.walk(stmt) if isinstance(n, ast.Name)
                             and isinstance(n.ctx, ast.Load))
            funcs.append(FunctionInfo(
                name=stmt.name, lineno=stmt.lineno, n_positional=len(pos),
                n_required=len(pos) - len(a.defaults), has_varargs=a.vararg is not None,
                required_kwonly=sum(d is None for d in a.kw_defaults), references=refs))
    return tuple(funcs)


def validate_source(source: str) -> SourceInfo:
    """Parse and check a candidate's source against the allowlist.

    Args:
        source: Python source text (already extracted from the LLM's answer).

    Returns:
        The parsed module and its top-level functions.

    Raises:
        CandidateError: ``syntax``, ``import`` or ``forbidden`` with a one-line message
            ``"line N: ..."`` (N counted in ``source``).
    """
    tree = parse_source(source)
    if _TEST_ONLY_SKIP_CHECKS:
        return SourceInfo(tree=tree, functions=_functions(tree))
    return _Checker(tree).run()


#: Test-only switch (see :func:`disable_checks_for_tests`); never set by params or config files.
_TEST_ONLY_SKIP_CHECKS = False


def disable_checks_for_tests() -> None:
    """Switch the allowlist off in *this process* (test-only: the OS-layer-only tests prove
    the confinement holds without it). Parsing still happens; nothing re-enables it."""
    global _TEST_ONLY_SKIP_CHECKS
    _TEST_ONLY_SKIP_CHECKS = True
