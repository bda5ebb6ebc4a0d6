"""The flat observation option: the simulator's Dict observation as one float32 vector per env.

Why: SB3 with a Dict observation space uses ``DictRolloutBuffer`` and converts, copies and
preprocesses every key separately, every rollout step and every minibatch; at the laptop width
that per-key small-op overhead is a visible share of a training. With ``flat_obs`` the training
VecEnv is wrapped by :class:`FlatObsVecEnv`, SB3 sees one ``Box`` and uses its plain
``RolloutBuffer``, and the extractor slices the flat tensor back into the same fields
(:meth:`ObsLayout.unflatten`) before running the same network with the same parameters. The
option changes speed only, never what the policy computes (``tests/test_rl_flatobs.py``).

Layout (:class:`ObsLayout`): the keys in the order of the gymnasium ``Dict`` space, which sorts
its keys alphabetically (gymnasium's own convention, also the order of
``gymnasium.spaces.flatten``); each key's values row-major (C order). For the laptop policy
(``crowdnav_laptop``, framestack k=4, H = 20 humans, 5 predicted steps)::

    detected_human_num  [0:1]       (1,)
    robot_history       [1:37]      (36,)    k x [vx, vy, px, py, r, gx, gy, v_pref, theta]
    robot_node          [37:44]     (7,)
    spatial_edges       [44:284]    (20, 12) row h = human h's 6 relative positions
    temporal_edges      [284:286]   (2,)
    visible_masks       [286:306]   (20,)

The space is ``gymnasium.spaces.flatten_space`` of the Dict space (same order, per-element
bounds, dtype float32). Batches are flattened by one vectorised concatenate per key in that order,
cast to float32 (what ``gymnasium.spaces.flatten`` does row by row; tested equal); gymnasium has
no batched flatten for a VecEnv and SB3 no flattening VecEnv wrapper, so the wrapper is ours.

A model trained flat stores the layout in its ``features_extractor_kwargs["layout"]`` (JSON:
``[[key, shape, low, high], ...]``) and a ``Box`` observation space; :mod:`evonav.rl.safe_load`
rebuilds the space from that layout, and :class:`evonav.rl.evaluate.SB3RobotPolicy` flattens its
observations when the model is flat (:func:`model_layout`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Mapping

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

#: Value of ``TrainResult.extra["obs_layout"]`` for the two layouts.
LAYOUTS = ("dict", "flat")


@dataclass(frozen=True)
class ObsLayout:
    """Key order, shapes and (uniform, per key) bounds of a flattened Dict observation.

    ``keys[i]`` occupies ``slices[i]`` of the flat vector with shape ``shapes[i]``.
    """

    keys: tuple[str, ...]
    shapes: tuple[tuple[int, ...], ...]
    lows: tuple[float, ...]
    highs: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.keys)
        if not n or len(set(self.keys)) != n or not (len(self.shapes) == len(self.lows)
                                                      == len(self.highs) == n):
            raise ValueError(f"bad observation layout {self.keys!r}")
        if list(self.keys) != sorted(self.keys):
            raise ValueError(f"layout keys must be in gymnasium Dict order (sorted): {self.keys}")
        for s in self.shapes:
            if not s or not all(isinstance(d, int) and d > 0 for d in s):
                raise ValueError(f"bad shape {s!r} in observation layout")

    @cached_property
    def sizes(self) -> tuple[int, ...]:
        return tuple(int(math.prod(s)) for s in self.shapes)

    @cached_property
    def size(self) -> int:
        """Length of the flat vector."""
        return int(sum(self.sizes))

    @cached_property
    def slices(self) -> dict[str, slice]:
        """``{key: slice of the flat vector}``."""
        out, i = {}, 0
        for k, n in zip(self.keys, self.sizes):
            out[k] = slice(i, i + n)
            i += n
        return out

    @classmethod
    def from_space(cls, space: spaces.Dict) -> "ObsLayout":
        """The layout of a Dict of float ``Box`` spaces, each with uniform scalar bounds."""
        if not isinstance(space, spaces.Dict):
            raise TypeError(f"flat observations need a gymnasium Dict space, got {space}")
        keys, shapes, lows, highs = [], [], [], []
        for k, sp in space.spaces.items():
            if not isinstance(sp, spaces.Box) or sp.dtype != np.float32:
                raise TypeError(f"flat observations need float32 Box entries; {k!r} is {sp}")
            lo, hi = np.unique(sp.low), np.unique(sp.high)
            if lo.size != 1 or hi.size != 1:
                raise ValueError(f"flat observations need uniform bounds per key; {k!r} has {sp}")
            keys.append(str(k))
            shapes.append(tuple(int(d) for d in sp.shape))
            lows.append(float(lo[0]))
            highs.append(float(hi[0]))
        return cls(tuple(keys), tuple(shapes), tuple(lows), tuple(highs))

    def dict_space(self) -> spaces.Dict:
        """The Dict space this layout flattens (same order, shapes, bounds, float32)."""
        return spaces.Dict({k: spaces.Box(lo, hi, s, np.float32) for k, s, lo, hi
                            in zip(self.keys, self.shapes, self.lows, self.highs)})

    def flat_space(self) -> spaces.Box:
        """``gymnasium.spaces.flatten_space`` of :meth:`dict_space`: ``Box((size,), float32)``."""
        return spaces.flatten_space(self.dict_space())

    def to_json(self) -> list[list[Any]]:
        """``[[key, [shape...], low, high], ...]`` (stored in the model's extractor kwargs)."""
        return [[k, list(s), lo, hi] for k, s, lo, hi in zip(self.keys, self.shapes, self.lows,
                                                               self.highs)]

    @classmethod
    def from_json(cls, rows: Any) -> "ObsLayout":
        """Inverse of :meth:`to_json`; anything else raises ``ValueError``."""
        if isinstance(rows, ObsLayout):
            return rows
        if not isinstance(rows, (list, tuple)) or not rows:
            raise ValueError(f"observation layout must be a non-empty list, got {rows!r}")
        keys, shapes, lows, highs = [], [], [], []
        for r in rows:
            ok = (isinstance(r, (list, tuple)) and len(r) == 4 and isinstance(r[0], str)
                  and isinstance(r[1], (list, tuple))
                  and all(type(d) is int for d in r[1])
                  and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in r[2:]))
            if not ok:
                raise ValueError(f"bad observation layout entry {r!r}")
            keys.append(r[0])
            shapes.append(tuple(r[1]))
            lows.append(float(r[2]))
            highs.append(float(r[3]))
        return cls(tuple(keys), tuple(shapes), tuple(lows), tuple(highs))

    # ------------------------------------------------------------------ data
    def flatten(self, obs: Mapping[str, Any]) -> np.ndarray:
        """A batch of Dict observations (``n`` rows per key) -> ``(n, size)`` float32."""
        n = int(np.shape(obs[self.keys[0]])[0])
        cols = [np.asarray(obs[k]).reshape(n, -1) for k in self.keys]
        for k, c, m in zip(self.keys, cols, self.sizes):
            if c.shape[1] != m:  # e.g. another max_human_num than the model was trained with
                raise ValueError(f"observation {k!r} has {c.shape[1]} values per row; the flat "
                                 f"layout expects {m}")
        return np.concatenate(cols, axis=1, dtype=np.float32)

    def flatten_one(self, obs: Mapping[str, Any]) -> np.ndarray:
        """One Dict observation -> ``(size,)`` float32 (``gymnasium.spaces.flatten``)."""
        return spaces.flatten(self.dict_space(), {k: obs[k] for k in self.keys})

    def unflatten(self, x: Any) -> dict[str, Any]:
        """``(B, size)`` array or tensor -> ``{key: (B, *shape)}`` views (no copy)."""
        b = x.shape[0]
        return {k: x[:, sl].reshape(b, *s) for (k, sl), s in zip(self.slices.items(), self.shapes)}

    def describe(self) -> list[str]:
        """One line per key: ``key [a:b] shape`` (for docs and logs)."""
        return [f"{k} [{sl.start}:{sl.stop}] {s}" for (k, sl), s in zip(self.slices.items(),
                                                                         self.shapes)]


class FlatObsVecEnv(VecEnvWrapper):
    """Presents a Dict-observation VecEnv as one flat float32 ``Box`` (:class:`ObsLayout`).

    ``infos[i]["terminal_observation"]`` is flattened too, so SB3 bootstraps truncated episodes
    from the same vector the policy would see.
    """

    def __init__(self, venv: VecEnv):
        self.layout = ObsLayout.from_space(venv.observation_space)
        super().__init__(venv, observation_space=self.layout.flat_space())

    def reset(self) -> np.ndarray:
        return self.layout.flatten(self.venv.reset())

    def step_wait(self):  # type: ignore[override]
        obs, rew, done, infos = self.venv.step_wait()
        for i in np.flatnonzero(done):
            term = infos[i].get("terminal_observation")
            if isinstance(term, Mapping):
                infos[i]["terminal_observation"] = self.layout.flatten(
                    {k: np.asarray(term[k])[None] for k in self.layout.keys})[0]
        return self.layout.flatten(obs), rew, done, infos


def extractor_layout(observation_space: Any, layout: Any) -> tuple[spaces.Dict, ObsLayout | None]:
    """For an extractor's constructor: ``(Dict space to build the network for, layout or None)``.

    With ``layout`` None the space must be the Dict space itself; with a layout it must be the
    flat ``Box`` of that layout (shape checked)."""
    if layout is None:
        return observation_space, None
    lay = ObsLayout.from_json(layout)
    if not isinstance(observation_space, spaces.Box) or observation_space.shape != (lay.size,):
        raise ValueError(f"a flat-observation extractor needs a Box of shape ({lay.size},), got "
                         f"{observation_space}")
    return lay.dict_space(), lay


def model_layout(model: Any) -> ObsLayout | None:
    """The layout a loaded or training SB3 model expects (None: Dict observations)."""
    space = getattr(model, "observation_space", None)
    if space is None or isinstance(space, spaces.Dict):
        return None
    ext = getattr(getattr(model, "policy", None), "features_extractor", None)
    lay = getattr(ext, "layout", None)
    if not isinstance(lay, ObsLayout):
        raise ValueError(f"model has observation space {space} but no flat-observation layout "
                         f"in its extractor")
    return lay


def wrap_flat(venv: VecEnv, flat_obs: bool) -> tuple[VecEnv, ObsLayout | None]:
    """``(FlatObsVecEnv(venv), layout)`` when ``flat_obs``, else ``(venv, None)``."""
    if not flat_obs:
        return venv, None
    env = FlatObsVecEnv(venv)
    return env, env.layout


def layout_name(layout: ObsLayout | None) -> str:
    return LAYOUTS[layout is not None]


__all__ = ["LAYOUTS", "ObsLayout", "FlatObsVecEnv", "extractor_layout", "model_layout",
           "wrap_flat", "layout_name"]
