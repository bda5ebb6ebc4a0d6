"""AST allowlist details beyond the hostile corpus, and the curated namespace."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evonav.rewards import CandidateError
from evonav.rewards.namespace import (LINALG_NAMES, NUMPY_NAMES, build_builtins, build_modules,
                                      candidate_globals)
from evonav.rewards.validate import (FORBIDDEN_ATTRS, MAX_SOURCE_CHARS, NUMPY_IO_NAMES,
                                     validate_source)


def _kind(src: str) -> str | None:
    try:
        validate_source(src)
        return None
    except CandidateError as e:
        return e.kind


@pytest.mark.parametrize("src", [
    "import math\nTWO_PI = 2 * math.pi\nW = (1.0, -2.0)\nN = int(3.7)\nS = math.sqrt(2.0)\n"
    "def f(i, t):\n    return TWO_PI\n",
    "def f(i, t):\n    try:\n        return 1 / 0\n    except (ZeroDivisionError, ValueError) as e:\n"
    "        return 0.0\n",
    "def f(i, t):\n    s = 'step {} of {}'.format(1, 2)\n    return 0.0\n",
    "import numpy as np\ndef f(i, t):\n    return float(np.linalg.norm(t[-1]))\n",
    "def f(i, t, k=-1.5, name='x', pair=(1, 2)):\n    return k\n",
    "def f(i, t):\n    del_me = [1]\n    del del_me[0]\n    return 0.0\n",
    '"""Docstring."""\nimport numpy as np\ndef f(i, t):\n    return 0.0\n',
])
def test_accepts(src):
    assert _kind(src) is None


@pytest.mark.parametrize("src,kind", [
    ("X = []\ndef f(i, t):\n    return 0.0\n", "forbidden"),
    ("import numpy as np\nA = np.zeros(3)\ndef f(i, t):\n    return 0.0\n", "forbidden"),
    ("import numpy as np\nNP = np\ndef f(i, t):\n    return 0.0\n", "forbidden"),
    ("for k in range(3):\n    pass\ndef f(i, t):\n    return 0.0\n", "forbidden"),
    ("def f(i, t):\n    return t._private\n", "forbidden"),
    ("def f(i, t):\n    x = i.copy()\n    x.y = 1\n    return 0.0\n", "forbidden"),
    ("def f(i, t):\n    return '{0[0]}'.format(t)\n", "forbidden"),
    ("def f(i, t):\n    fmt = '{}'\n    return fmt.format(1)\n", "forbidden"),
    ("def f(i, t):\n    yield 1\n", "forbidden"),
    ("def f(i, t):\n    return t.flags\n", "forbidden"),
    ("def f(i, t):\n    return t.ctypes\n", "forbidden"),
    ("def f(i, t, k=[1]):\n    return 0.0\n", "forbidden"),
    ("def f(i, t, *, k=dict()):\n    return 0.0\n", "forbidden"),
    ("from numpy.linalg import lapack_lite\ndef f(i, t):\n    return 0.0\n", "forbidden"),
    ("import numpy\ndef f(i, t):\n    return numpy.linalg.matrix_power\n", "forbidden"),
    ("from math import *\ndef f(i, t):\n    return 0.0\n", "forbidden"),
    ("import numpy.random\ndef f(i, t):\n    return 0.0\n", "import"),
    ("import os.path\ndef f(i, t):\n    return 0.0\n", "import"),
    ("def f(i, t):\n    return __name__\n", "forbidden"),
    ("def f(i, t):\n    return vars()\n", "forbidden"),
    ("def f(i, t):\n    try:\n        pass\n    except KeyboardInterrupt:\n        pass\n",
     "forbidden"),
    ("def f(i, t)\n    return 0\n", "syntax"),
    ("def f(i, t):\n\treturn 0\n        return 1\n", "syntax"),
    ("def f(i, t):\n    return 0\x00\n", "syntax"),
])
def test_rejects(src, kind):
    assert _kind(src) == kind


def test_enormous_and_deep_sources_are_rejected_cleanly():
    big = "def f(i, t):\n    return 0.0\n" + "# pad\n" * (MAX_SOURCE_CHARS // 6 + 10)
    assert _kind(big) == "forbidden"
    deep = "def f(i, t):\n    return " + "(" * 5000 + "1" + ")" * 5000 + "\n"
    assert _kind(deep) in ("syntax", "forbidden")
    wide = "def f(i, t):\n    return " + " + ".join(["1"] * 30000) + "\n"
    assert _kind(wide) in ("syntax", "forbidden")


def test_messages_name_line_and_construct():
    with pytest.raises(CandidateError) as ei:
        validate_source("import numpy as np\n\ndef f(i, t):\n    return np.save('x', t)\n")
    assert ei.value.message.startswith("line 4: numpy.save is not available")


def test_curated_numpy_is_not_the_module():
    mods = build_modules()
    np_c = mods["numpy"]
    assert np_c is not np and np_c.sqrt is np.sqrt and np_c.linalg.norm is np.linalg.norm
    for name in ("load", "save", "memmap", "fromfile", "ctypeslib", "lib", "random", "seterr"):
        with pytest.raises(AttributeError):
            getattr(np_c, name)
    with pytest.raises(AttributeError):
        np_c.sqrt = None
    with pytest.raises(AttributeError):
        np_c.linalg.lapack_lite  # noqa: B018
    assert not (set(NUMPY_NAMES) & NUMPY_IO_NAMES)
    assert not (set(NUMPY_NAMES) & FORBIDDEN_ATTRS)
    assert set(LINALG_NAMES) <= set(dir(np.linalg))
    assert mods["math"].hypot is math.hypot


def test_curated_module_members_are_fixed_per_instance():
    """Each curated module's exposed names are class attributes of its own class (fast reads);
    neither the instance nor that class can be changed, private names cannot be exposed, and
    two builds do not share a class."""
    from evonav.rewards.namespace import CuratedModule

    a, b = build_modules(), build_modules()
    np_a = a["numpy"]
    assert type(np_a) is not type(b["numpy"]) and isinstance(np_a, CuratedModule)
    assert np_a.linalg is a["numpy.linalg"] and np_a.pi == np.pi
    assert np_a.linalg.norm([3.0, 4.0]) == 5.0  # a function is returned unbound
    for act in (lambda: setattr(type(np_a), "sqrt", abs), lambda: delattr(type(np_a), "sqrt"),
                lambda: delattr(np_a, "sqrt"), lambda: setattr(np_a, "new_name", 1)):
        with pytest.raises(AttributeError):
            act()
    assert np_a.sqrt is np.sqrt and "sqrt" in dir(np_a) and "fromfile" not in dir(np_a)
    with pytest.raises(ValueError, match="private"):
        CuratedModule("m", {"_secret": 1})
    with pytest.raises(AttributeError, match="in the reward sandbox"):
        np_a.fromfile  # noqa: B018


def test_restricted_builtins():
    b = build_builtins(build_modules())
    for name in ("open", "exec", "eval", "compile", "getattr", "type", "object", "globals",
                 "vars", "input", "breakpoint", "memoryview", "BaseException", "SystemExit"):
        assert name not in b
    assert b["print"]("anything") is None
    with pytest.raises(ImportError):
        b["__import__"]("os")
    with pytest.raises(ImportError):
        b["__import__"]("math", None, None, (), 1)
    assert b["__import__"]("numpy") is not np
    g = candidate_globals()
    exec(compile("import numpy as np\nimport math\nv = np.sqrt(math.pi)", "<t>", "exec"), g)
    assert g["v"] == pytest.approx(math.sqrt(math.pi))
