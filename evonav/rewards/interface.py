"""The reward state interface: ``compute_reward(inst, traj) -> float``.

This module is the single source of truth for what a reward candidate sees. The same objects are
built for the offline Stage I dataset (:mod:`evonav.data`) and inside the simulator
(:mod:`evonav.sim`); ``docs/reward_interface.md`` and the LLM prompts are generated from
:data:`INST_FIELDS` / :data:`TRAJ_DOC` (``python -m evonav.rewards.interface`` prints the markdown).

Timing convention: the reward for step ``t`` (the ``t``-th action, ``t >= 1``) is evaluated on the
state *after* that action was applied, i.e. ``traj[-1]`` is the robot position at time ``t * dt``
and ``inst["human_positions"]`` are the humans at the same time. ``traj`` therefore always holds at
least two positions (start and current).

Nothing in ``inst`` reveals the future beyond ``human_predictions``, which is what the policy's own
predictor (constant velocity by default) sees. Every array is a read-only NumPy view.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np


@dataclass(frozen=True)
class Field:
    """One entry of ``inst``: name, shape (symbolic), dtype, unit and meaning."""

    name: str
    shape: str
    dtype: str
    unit: str
    doc: str


#: Symbols used in shapes: H = number of humans (fixed per episode), t = current step index
#: (number of actions taken so far, t >= 1), K = prediction horizon (5 by default).
INST_FIELDS: tuple[Field, ...] = (
    Field("robot_start", "(2,)", "float64", "m", "Robot start position (x, y) of this episode."),
    Field("robot_goal", "(2,)", "float64", "m", "Robot goal position (x, y)."),
    Field("robot_radius", "()", "float", "m", "Robot disc radius r0 (0.3)."),
    Field("v_max", "()", "float", "m/s", "Robot maximum speed; actions are clipped to this norm."),
    Field("goal_threshold", "()", "float", "m",
          "Success when the robot centre is closer than this to the goal (0.3)."),
    Field("dt", "()", "float", "s", "Time step (0.25)."),
    Field("step", "()", "int", "-", "Current step index t (actions taken so far, >= 1)."),
    Field("time", "()", "float", "s", "Current time t * dt."),
    Field("time_limit", "()", "float", "s", "Episode time limit (50)."),
    Field("sensing_range", "()", "float", "m",
          "Robot sensing range, surface to surface (5). A human is visible iff "
          "||p_robot - p_h|| - r0 - r_h <= sensing_range."),
    Field("robot_velocity", "(2,)", "float64", "m/s", "Robot velocity (vx, vy) of the last action."),
    Field("human_positions", "(H, 2)", "float64", "m", "Current human positions (true)."),
    Field("human_velocities", "(H, 2)", "float64", "m/s", "Current human velocities (true)."),
    Field("human_radii", "(H,)", "float64", "m", "Current human radii."),
    Field("human_visible", "(H,)", "bool", "-", "Which humans are inside the sensing range now."),
    Field("human_trajectories", "(t+1, H, 2)", "float64", "m",
          "Human positions from time 0 to now (row -1 equals human_positions). A human that "
          "reached its goal and was replaced by a new one jumps to its new start."),
    Field("human_radii_history", "(t+1, H)", "float64", "m",
          "Human radii from time 0 to now (changes only when a human is replaced)."),
    Field("human_predictions", "(H, K, 2)", "float64", "m",
          "Predicted human positions 1..K steps ahead (k-th row = time (t+k) * dt), from the "
          "policy's predictor (constant velocity by default)."),
)

TRAJ_DOC = (
    "traj: float64 array of shape (t+1, 2), metres: the robot positions from time 0 (row 0 = "
    "robot_start) to now (row -1 = current position). Read-only."
)

FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in INST_FIELDS)


def _ro(a: Any, dtype: Any = np.float64) -> np.ndarray:
    arr = np.asarray(a, dtype=dtype)
    if arr.flags.writeable:
        arr = arr.view()
        arr.flags.writeable = False
    return arr


def make_inst(
    *,
    robot_start: np.ndarray,
    robot_goal: np.ndarray,
    robot_radius: float,
    v_max: float,
    goal_threshold: float,
    dt: float,
    step: int,
    time_limit: float,
    sensing_range: float,
    robot_velocity: np.ndarray,
    human_trajectories: np.ndarray,
    human_velocities: np.ndarray,
    human_radii_history: np.ndarray,
    human_visible: np.ndarray,
    human_predictions: np.ndarray,
) -> Mapping[str, Any]:
    """Build the read-only ``inst`` mapping for step ``step``.

    ``human_trajectories`` must be the history up to and including now, shape (step+1, H, 2);
    ``human_radii_history`` shape (step+1, H). Views are taken, nothing is copied, and every array
    is marked read-only, so callers may pass slices of their own (writeable) buffers.
    """
    ht = _ro(human_trajectories)
    rh = _ro(human_radii_history)
    d = {
        "robot_start": _ro(robot_start),
        "robot_goal": _ro(robot_goal),
        "robot_radius": float(robot_radius),
        "v_max": float(v_max),
        "goal_threshold": float(goal_threshold),
        "dt": float(dt),
        "step": int(step),
        "time": float(step) * float(dt),
        "time_limit": float(time_limit),
        "sensing_range": float(sensing_range),
        "robot_velocity": _ro(robot_velocity),
        "human_positions": ht[-1],
        "human_velocities": _ro(human_velocities),
        "human_radii": rh[-1],
        "human_visible": _ro(human_visible, dtype=bool),
        "human_trajectories": ht,
        "human_radii_history": rh,
        "human_predictions": _ro(human_predictions),
    }
    return MappingProxyType(d)


def make_traj(robot_positions: np.ndarray) -> np.ndarray:
    """Read-only view of the robot positions up to now, shape (t+1, 2)."""
    return _ro(robot_positions)


#: What a candidate may and may not do, in the words the LLM sees (enforced by
#: :mod:`evonav.rewards.validate`, :mod:`evonav.rewards.namespace` and the sandbox).
CANDIDATE_RULES: tuple[str, ...] = (
    "Write plain Python. Imports: only `math` and `numpy` (any alias, e.g. `import numpy as np`, "
    "`from numpy.linalg import norm`). NumPy offers its computational functions (array creation, "
    "arithmetic, reductions, comparisons, `np.linalg`); file I/O, `np.random` and "
    "global-state functions are not available.",
    "Module level may only hold imports, function definitions and constants (numbers, strings, "
    "tuples). Put lists, dicts and arrays inside the function.",
    "No state between calls: no `global`/`nonlocal`, no mutable default arguments, no "
    "assignment to attributes, no classes, no generators, no decorators, no async.",
    "No `eval`, `exec`, `compile`, `open`, `getattr`/`setattr`, `globals`, `vars`, `type`, "
    "`__import__`, `input`, and no attribute whose name starts with `_`.",
    "`try`/`except` may catch `Exception` or its usual subclasses (e.g. `ZeroDivisionError`); "
    "bare `except:`, `except BaseException` and `finally` are not allowed. `print` does nothing.",
    "`inst` and `traj` are read-only; copy (`np.array(x)`, `dict(inst)`) before changing anything.",
    "Return one finite real number (Python or NumPy float/int, or a 0-d array); NaN, inf, bool, "
    "None, strings, lists, arrays of any other shape and |reward| > 1e6 are errors.",
    "Each call must finish quickly (the limit is about a second per call; aim for well under a "
    "millisecond) and use little memory.",
)


def interface_markdown() -> str:
    """The interface as markdown: signature, the ``inst`` table, ``traj``, the timing rule and
    :data:`CANDIDATE_RULES`. Used verbatim in the LLM prompts and in docs/reward_interface.md."""
    lines = [
        "def compute_reward(inst, traj) -> float",
        "",
        "inst: a read-only mapping with these keys "
        "(H humans, t = current step index >= 1, K prediction steps):",
        "",
        "| key | shape | dtype | unit | meaning |",
        "|---|---|---|---|---|",
    ]
    for f in INST_FIELDS:
        lines.append(f"| `{f.name}` | {f.shape} | {f.dtype} | {f.unit} | {f.doc} |")
    lines += ["", TRAJ_DOC, "",
              "The function is called once per step, on the state after the step's action; "
              "it must return one finite float.", "", "Rules for the code:", ""]
    lines += [f"- {r}" for r in CANDIDATE_RULES]
    return "\n".join(lines)


_DOC_INTRO = """\
# The reward state interface

<!-- Generated by evonav.rewards.interface.reward_interface_doc(); do not edit by hand.
     Regenerate: python -m evonav.rewards.interface --write docs/reward_interface.md -->

Every reward candidate in EvoNav, whether the paper's seed, CrowdNav++'s hand-crafted reward or
an LLM-written function, is a Python function `compute_reward(inst, traj) -> float` (the name may
differ, e.g. `seed_reward_func` or `compute_reward_v2`). The same `inst` and `traj` are built for
the Stage I trajectory dataset (`evonav.rewards.builtin.inst_traj_from_record`) and inside the
simulator during RL training (`evonav.sim.world.World.inst` / `traj`), both through
`evonav.rewards.interface.make_inst` / `make_traj`. The section "For the LLM" below is exactly
the text the prompts contain (`interface_markdown()`).

Timing: the reward of step t (the t-th action, t >= 1) is computed on the state *after* that
action, so `traj[-1]` is the robot at time t*dt and `traj` has at least two rows. Nothing in
`inst` reveals the future beyond `human_predictions`, which is what the policy's own predictor
sees (the humans' goals and their true future are not part of the interface). All arrays are
read-only NumPy views; `inst` itself is a read-only mapping.

## For the LLM
"""

_DOC_OUTRO = """\

## How candidates are run

Candidates are loaded by `evonav.rewards.loader.load_candidate` (code extraction from the LLM's
answer, an AST allowlist, choice of the reward function) and evaluated in confined worker
processes by `evonav.rewards.sandbox.SandboxPool`, or, inside RL training, by
`evonav.rewards.sandbox.GuardedReward`. Every failure is a `CandidateError` with one of these
kinds and a one-line message whose line numbers refer to the candidate's own source:

{kinds}

Symbols: H humans (fixed per episode), t the current step (actions so far), K the prediction
horizon (5). Units: metres, seconds, metres per second.
"""

_KIND_DOCS = {
    "syntax": "the code does not parse",
    "forbidden": "a construct outside the rules above (which one, and the line)",
    "import": "an import other than math / numpy",
    "no_function": "no function callable as f(inst, traj) was found",
    "exception": "the function raised (trimmed traceback into the candidate's lines)",
    "timeout": "a call or the whole evaluation ran out of wall-clock or CPU time",
    "memory": "the candidate exceeded its memory allowance",
    "non_finite": "it returned NaN or inf",
    "wrong_type": "it returned something other than one real number",
    "magnitude": "it returned a number larger than the allowed magnitude (1e6)",
    "crash": "the worker process died while running it",
}


def reward_interface_doc() -> str:
    """The full text of ``docs/reward_interface.md`` (intro, :func:`interface_markdown`, how
    candidates are run and the failure kinds)."""
    from evonav.rewards.errors import KINDS

    kinds = "\n".join(f"- `{k}`: {_KIND_DOCS[k]}" for k in KINDS)
    return _DOC_INTRO + "\n" + interface_markdown() + "\n" + _DOC_OUTRO.format(kinds=kinds)


def write_reward_interface_doc(path: str = "docs/reward_interface.md") -> str:
    """Write :func:`reward_interface_doc` to ``path``; returns the path."""
    from pathlib import Path

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(reward_interface_doc(), encoding="utf-8")
    return str(p)


if __name__ == "__main__":  # pragma: no cover
    import sys

    if len(sys.argv) == 3 and sys.argv[1] == "--write":
        print(write_reward_interface_doc(sys.argv[2]))
    else:
        print(interface_markdown())
