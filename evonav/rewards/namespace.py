"""What a candidate's code can reach: restricted builtins, a curated NumPy and a curated math.

The candidate never sees the real ``numpy`` module (which can load, save, memory-map and call
into C through ``ctypeslib``). ``import numpy as np`` hands it a :class:`CuratedModule` that holds
only computational functions, constants and dtypes listed here, and ``numpy.linalg`` only the
listed linear-algebra functions. ``np.random`` is left out on purpose: a reward must be a
deterministic function of the state.

The lists are data: the validator (:mod:`evonav.rewards.validate`) rejects a reference to any
other ``np.<name>`` at load time with the name and line, so the LLM learns what to change.
"""

from __future__ import annotations

import builtins
import math
from types import MappingProxyType
from typing import Any, Iterable, Mapping

import numpy as np

#: NumPy top-level names a candidate may use.
NUMPY_NAMES: tuple[str, ...] = tuple(sorted(set("""
abs absolute add all allclose amax amin angle any append arange arccos arccosh arcsin arcsinh
arctan arctan2 arctanh argmax argmin argsort argwhere around array array_equal asarray
atleast_1d atleast_2d atleast_3d average bincount bool bool_ broadcast_arrays broadcast_to cbrt
ceil clip column_stack concatenate convolve copy copysign corrcoef cos cosh count_nonzero cov
cross cumprod cumsum deg2rad degrees diag diagonal diff digitize divide dot dstack dtype e
ediff1d einsum empty empty_like equal errstate euler_gamma exp exp2 expand_dims expm1 eye fabs
finfo flatnonzero flip fliplr flipud float16 float32 float64 float_power floating floor
floor_divide fmax fmin fmod full full_like gradient greater greater_equal heaviside histogram
hstack hypot identity iinfo inf inner int16 int32 int64 int8 integer interp intersect1d intp
isclose isfinite isin isinf isnan isscalar kron less less_equal linspace log log10 log1p log2
logaddexp logical_and logical_not logical_or logical_xor logspace matmul max maximum mean median
meshgrid min minimum mod moveaxis multiply nan nan_to_num nanargmax nanargmin nanmax nanmean
nanmedian nanmin nanpercentile nanprod nanstd nansum nanvar ndarray ndim negative newaxis
nonzero not_equal number ones ones_like outer percentile pi polyfit polyval positive power prod
ptp quantile rad2deg radians ravel reciprocal remainder repeat reshape rint roll rot90 round
searchsorted setdiff1d shape sign signbit sin sinc sinh size sort split sqrt square squeeze stack
std subtract sum swapaxes take take_along_axis tan tanh tensordot tile trace transpose trapezoid
tril triu true_divide trunc uint8 union1d unique unravel_index unwrap var vdot vstack where
zeros zeros_like
""".split())))

#: ``numpy.linalg`` names a candidate may use.
LINALG_NAMES: tuple[str, ...] = (
    "cholesky", "cond", "det", "eig", "eigh", "eigvals", "eigvalsh", "inv", "lstsq",
    "matrix_rank", "norm", "pinv", "qr", "slogdet", "solve", "svd",
)

#: ``math`` names a candidate may use (every public function and constant of the module).
MATH_NAMES: tuple[str, ...] = tuple(sorted(n for n in dir(math) if not n.startswith("_")))

#: Builtins a candidate may use. Everything else (open, exec, eval, compile, getattr, type,
#: object, vars, globals, __import__ as a name, input, breakpoint, memoryview, ...) is absent.
BUILTIN_NAMES: tuple[str, ...] = (
    "abs", "all", "any", "bool", "dict", "divmod", "enumerate", "filter", "float", "format",
    "frozenset",
    "int", "isinstance", "iter", "len", "list", "map", "max", "min", "next", "pow", "range",
    "repr", "reversed", "round", "set", "slice", "sorted", "str", "sum", "tuple", "zip",
    "True", "False", "None", "NotImplemented", "Ellipsis",
    # exceptions a candidate may raise or catch (BaseException and friends are excluded)
    "Exception", "ArithmeticError", "AssertionError", "FloatingPointError", "IndexError",
    "KeyError", "LookupError", "OverflowError", "RuntimeError", "StopIteration", "TypeError",
    "ValueError", "ZeroDivisionError",
)

#: Exception names an ``except`` clause may name (all derive from Exception).
CATCHABLE_NAMES: frozenset[str] = frozenset(
    n for n in BUILTIN_NAMES if n[0].isupper() and n.endswith(("Error", "Exception", "Iteration"))
)


class _ReadOnlyClass(type):
    """Metaclass of the curated modules' classes: their attributes cannot be set or deleted."""

    def __setattr__(cls, key: str, value: Any) -> None:
        raise AttributeError("the reward sandbox's modules are read-only")

    def __delattr__(cls, key: str) -> None:
        raise AttributeError("the reward sandbox's modules are read-only")


class CuratedModule(metaclass=_ReadOnlyClass):
    """A read-only stand-in for a module: exposes exactly the given attributes.

    Attribute assignment and deletion raise ``AttributeError``; the object has no ``__dict__``
    (``__slots__`` holds one private mapping, and the validator forbids ``_``-prefixed attributes).
    Each instance belongs to its own subclass, made at construction, whose class attributes are
    the exposed ones (as ``staticmethod`` wrappers, so a function is never bound), so reading
    ``np.hypot`` is an ordinary C-level attribute lookup rather than a Python ``__getattr__``
    call (about 0.05 us instead of 0.9 us; a candidate reads a dozen per call). A name that is
    not exposed still reaches :meth:`__getattr__` and its error message.
    """

    __slots__ = ("_cm_name", "_cm_attrs")

    def __new__(cls, name: str, attrs: Mapping[str, Any]) -> "CuratedModule":
        attrs = dict(attrs)
        hidden = sorted(k for k in attrs if not isinstance(k, str) or k.startswith("_"))
        if hidden:
            raise ValueError(f"a curated module cannot expose private names: {hidden}")
        members = {k: staticmethod(v) for k, v in attrs.items()}
        sub = _ReadOnlyClass(f"CuratedModule[{name}]", (cls,), {"__slots__": (), **members})
        obj = object.__new__(sub)
        object.__setattr__(obj, "_cm_name", name)
        object.__setattr__(obj, "_cm_attrs", MappingProxyType(attrs))
        return obj

    def __init__(self, name: str, attrs: Mapping[str, Any]) -> None:
        pass  # built in __new__

    def __getattr__(self, item: str) -> Any:
        attrs = object.__getattribute__(self, "_cm_attrs")
        try:
            return attrs[item]
        except KeyError:
            name = object.__getattribute__(self, "_cm_name")
            raise AttributeError(f"'{name}' has no attribute '{item}' in the reward sandbox") from None

    def __setattr__(self, key: str, value: Any) -> None:
        raise AttributeError("the reward sandbox's modules are read-only")

    def __delattr__(self, key: str) -> None:
        raise AttributeError("the reward sandbox's modules are read-only")

    def __dir__(self) -> Iterable[str]:
        return sorted(object.__getattribute__(self, "_cm_attrs"))

    def __repr__(self) -> str:
        return f"<sandboxed module {object.__getattribute__(self, '_cm_name')!r}>"


class _ArrayTypeCheck(type):
    """Metaclass of the candidate's ``np.ndarray``: ``isinstance`` / ``issubclass`` answer for
    the real ``numpy.ndarray``."""

    def __instancecheck__(cls, obj: Any) -> bool:
        return isinstance(obj, np.ndarray)

    def __subclasscheck__(cls, sub: Any) -> bool:
        return isinstance(sub, type) and issubclass(sub, np.ndarray)


class ndarray(metaclass=_ArrayTypeCheck):  # noqa: N801 - stands in for numpy.ndarray
    """``np.ndarray`` as a candidate sees it: good for ``isinstance(x, np.ndarray)`` only.

    Calling the real constructor could wrap arbitrary memory (``buffer=``, ``dtype=object``), so
    it is not reachable; arrays are made with ``np.array`` / ``np.zeros`` and friends."""

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        raise TypeError("np.ndarray(...) cannot be called in the reward sandbox; create arrays "
                        "with np.array, np.zeros, np.full, ...")


def _numpy_attrs() -> dict[str, Any]:
    attrs: dict[str, Any] = {}
    for n in NUMPY_NAMES:
        if hasattr(np, n):
            attrs[n] = getattr(np, n)
    attrs["ndarray"] = ndarray
    return attrs


def build_modules() -> dict[str, CuratedModule]:
    """The importable modules: ``math``, ``numpy`` and ``numpy.linalg`` (curated copies)."""
    linalg = CuratedModule("numpy.linalg", {n: getattr(np.linalg, n) for n in LINALG_NAMES})
    nattrs = _numpy_attrs()
    nattrs["linalg"] = linalg
    numpy_mod = CuratedModule("numpy", nattrs)
    math_mod = CuratedModule("math", {n: getattr(math, n) for n in MATH_NAMES})
    return {"math": math_mod, "numpy": numpy_mod, "numpy.linalg": linalg}


_real_import = builtins.__import__


def warm_up_numpy() -> None:
    """Trigger NumPy's lazy internal imports now (a sandbox worker cannot open files later)."""
    a = np.linspace(0.0, 1.0, 6).reshape(2, 3)
    for f in (np.min, np.max, np.mean, np.std, np.var, np.sum, np.prod, np.argmin, np.argmax,
              np.median, np.ptp, np.any, np.all, np.cumsum, np.sort, np.unique):
        f(a)
    a.min(); a.max(); a.mean(); a.std(); a.var(); a.sum(); a.any(); a.all(); a.clip(0, 1)
    np.percentile(a, 50); np.quantile(a, 0.5); np.linalg.norm(a); np.linalg.norm(a, axis=1)
    np.linalg.inv(np.eye(2)); np.linalg.det(np.eye(2)); np.linalg.svd(np.eye(2))
    np.linalg.eigh(np.eye(2)); np.linalg.solve(np.eye(2), np.ones(2)); np.linalg.pinv(a)
    np.einsum("ij->i", a); np.interp(0.5, [0, 1], [0, 1]); np.polyfit([0, 1, 2], [0, 1, 2], 1)
    np.histogram(a); np.gradient(a[0]); np.trapezoid(a[0]); np.convolve(a[0], a[0])
    np.isclose(a, a); np.allclose(a, a); np.nan_to_num(a); np.nanmean(a); np.nanmax(a)
    repr(a); str(a); repr(np.float64(1.5)); str(np.float32(1.5)); format(np.float64(1.5), ".3f")
    with np.errstate(all="ignore"):
        np.array([1.0]) / 0.0
    for bad in (lambda: a[5], lambda: a.reshape(7), lambda: np.ones(2) + np.ones(3),
                lambda: np.array([1.0]).item(3), lambda: np.linalg.inv(np.zeros((2, 2))),
                lambda: a.astype("not-a-dtype")):
        try:
            bad()
        except Exception:  # noqa: BLE001 - only the lazy imports of error paths matter
            pass


def _no_print(*args: Any, **kwargs: Any) -> None:
    """``print`` inside a candidate does nothing (its output would only be noise)."""
    return None


def build_builtins(modules: Mapping[str, CuratedModule]) -> dict[str, Any]:
    """The ``__builtins__`` dict of a candidate: :data:`BUILTIN_NAMES`, a no-op ``print`` and an
    ``__import__`` that only hands out the curated modules."""

    def _import(name: str, globals: Any = None, locals: Any = None,
                fromlist: Any = (), level: int = 0) -> Any:
        if name.startswith("numpy.") and name not in modules and level == 0:
            # NumPy's C code imports its own helpers lazily (e.g. numpy._core._methods for
            # ndarray.min); such imports run with the *calling* frame's builtins, i.e. ours.
            # Candidate code cannot ask for these names: the validator only lets
            # math / numpy / numpy.linalg through.
            return _real_import(name, globals, locals, fromlist, level)
        if level != 0:
            raise ImportError("relative imports are not allowed in a reward candidate")
        if name not in modules:
            raise ImportError(f"import of '{name}' is not allowed (only math and numpy)")
        if fromlist:
            return modules[name]
        return modules[name.split(".")[0]]

    b: dict[str, Any] = {n: getattr(builtins, n) for n in BUILTIN_NAMES}
    b["print"] = _no_print
    b["__import__"] = _import
    return b


def candidate_globals(modules: Mapping[str, CuratedModule] | None = None) -> dict[str, Any]:
    """A fresh globals dict for executing one candidate's source (nothing carries over)."""
    mods = dict(modules) if modules is not None else build_modules()
    return {"__builtins__": build_builtins(mods), "__name__": "candidate"}
