"""Policies for the simulator's Dict observation: the CrowdNav++-class attention policy and the
lightweight Stage II proxy.

Observation (batch B, H = max humans, all float32)::

    robot_node         (B, 7)      [px, py, r, gx, gy, v_pref, theta]  (m, m, m, m, m, m/s, rad)
    temporal_edges     (B, 2)      robot [vx, vy] (m/s)
    spatial_edges      (B, H, 12)  per human: position now + 5 predicted, minus robot position (m)
    visible_masks      (B, H)      1 = row holds a detected human, 0 = padding (value 15)
    detected_human_num (B, 1)      number of detected humans (unused; the mask is authoritative)
    robot_history      (B, k*9)    optional, added by :class:`RobotHistoryWrapper` ("framestack")

Structure of :class:`CrowdAttnExtractor` (CrowdNav++ ``selfAttn_merge_srnn``, crowdnav.md 4.1):

1. robot embedding ``Linear(9 [or 9k], robot_dim) + ReLU``;
2. human embedding ``Linear(12, hh_hidden) + ReLU -> Linear(hh_hidden, attn_dim) + ReLU``; then
   (optional) human-human self-attention: [q/k/v ``Linear(attn_dim, attn_dim)`` each, only with
   ``qkv_proj``], ``nn.MultiheadAttention(attn_dim, n_heads)`` with a key-padding mask of undetected humans,
   then ``Linear(attn_dim, spatial_dim) + ReLU``;
3. robot-human attention, 1 head: ``Linear(robot_dim, rh_dim)`` on the robot,
   ``Linear(spatial_dim, rh_dim)`` on each human; score = dot product * (H / sqrt(rh_dim));
   masked softmax over humans; output = weighted sum of the spatial_dim human features;
4. ``Linear(robot_dim, core_in) + ReLU`` (robot) || ``Linear(spatial_dim, core_in) + ReLU``
   (attention output) -> features of size ``2 * core_in``.

The recurrent core (GRU of size ``rnn_hidden``) lives in :class:`CrowdNavGRUPolicy`; the
actor/critic MLPs and the Gaussian head (state-independent log-std) are SB3's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from torch import nn

from evonav.rl.extractor import (HISTORY_KEY, LAPTOP64_WIDTHS, LAPTOP_WIDTHS, MIN_SOFTMAX_KEYS,
                                 PAPER_WIDTHS, PROXY_WIDTHS, REQUIRED_KEYS, ROBOT_FEATURES,
                                 CrowdAttnExtractor, ExtractorWidths, _check_obs_space)

Recurrence = Literal["none", "framestack", "gru", "srnn"]
Algo = Literal["ppo", "a2c"]

@dataclass(frozen=True)
class PolicyConfig:
    """Which network to build and for which algorithm.

    Attributes:
        name: free label (recorded in results).
        algo: "ppo" (CrowdNav++-class) or "a2c" (proxy).
        widths: extractor widths.
        recurrence: "gru" (recurrent core, trained with sb3-contrib RecurrentPPO; PPO only),
            "srnn" (DS-RNN, :mod:`evonav.rl.srnn`; RecurrentPPO),
            "framestack" (last ``history_len`` robot states fed to the robot embedding), or
            "none" (feed-forward).
        rnn_hidden: GRU hidden size (CrowdNav++: 128).
        history_len: frames for "framestack".
        net_arch: hidden sizes of the actor and of the critic MLP (each; CrowdNav++: 256, 256).
        activation: "tanh" (CrowdNav++) or "relu".
        log_std_init: initial state-independent log-std of the Gaussian (CrowdNav++: 0).
        share_extractor: actor and critic share the attention extractor (CrowdNav++: yes);
            False gives the critic its own copy (feed-forward policies only).
        extractor_impl: "fast" (:meth:`CrowdAttnExtractor.forward_fast`) or "reference" (the
            original layout); the same parameters and function either way.
        fused_adam: PPO's Adam as torch's fused kernel (one kernel for all parameters;
            eps 1e-5 as SB3's default). A2C keeps SB3's RMSprop.
    """

    name: str = "crowdnav_paper"
    algo: Algo = "ppo"
    widths: ExtractorWidths = PAPER_WIDTHS
    recurrence: Recurrence = "gru"
    rnn_hidden: int = 128
    history_len: int = 4
    net_arch: tuple[int, ...] = (256, 256)
    activation: Literal["tanh", "relu"] = "tanh"
    log_std_init: float = 0.0
    share_extractor: bool = True
    extractor_impl: Literal["fast", "reference"] = "fast"
    fused_adam: bool = True

    def __post_init__(self) -> None:
        if self.algo not in ("ppo", "a2c"):
            raise ValueError(f"PolicyConfig.algo must be 'ppo' or 'a2c', got {self.algo!r}")
        if self.recurrence not in ("none", "framestack", "gru", "srnn"):
            raise ValueError(f"PolicyConfig.recurrence must be none/framestack/gru, got "
                             f"{self.recurrence!r}")
        if self.recurrence in ("gru", "srnn") and self.algo != "ppo":
            raise ValueError(f"recurrence {self.recurrence!r} is only supported with algo 'ppo' (RecurrentPPO)")
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"PolicyConfig.activation must be tanh/relu, got {self.activation!r}")
        if self.extractor_impl not in ("fast", "reference"):
            raise ValueError(f"PolicyConfig.extractor_impl must be fast/reference, got "
                             f"{self.extractor_impl!r}")
        if self.history_len < 1 or self.rnn_hidden < 1:
            raise ValueError("history_len and rnn_hidden must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["net_arch"] = list(self.net_arch)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PolicyConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        d = dict(d)
        known = set(cls.__dataclass_fields__)
        bad = set(d) - known
        if bad:
            raise ValueError(f"unknown PolicyConfig keys: {sorted(bad)}")
        w = d.get("widths")
        if isinstance(w, dict):
            d["widths"] = ExtractorWidths(**w)
        if "net_arch" in d:
            d["net_arch"] = tuple(int(x) for x in d["net_arch"])
        return cls(**d)


#: Named presets. "crowdnav_laptop" uses the feed-forward core with the robot-state history
#: (measured fastest at the laptop width, benchmarks/training_throughput.py); "crowdnav_paper"
#: keeps CrowdNav++'s GRU.
POLICY_PRESETS: dict[str, PolicyConfig] = {
    "crowdnav_paper": PolicyConfig(),
    "crowdnav_paper_ff": PolicyConfig(name="crowdnav_paper_ff", recurrence="framestack"),
    "crowdnav_laptop": PolicyConfig(name="crowdnav_laptop", widths=LAPTOP_WIDTHS,
                                    recurrence="framestack", rnn_hidden=64, net_arch=(64, 64)),
    "crowdnav_laptop_w64": PolicyConfig(name="crowdnav_laptop_w64", widths=LAPTOP64_WIDTHS,
                                        recurrence="framestack", rnn_hidden=64,
                                        net_arch=(64, 64)),
    "crowdnav_laptop_gru": PolicyConfig(name="crowdnav_laptop_gru", widths=LAPTOP_WIDTHS,
                                        recurrence="gru", rnn_hidden=64, net_arch=(64, 64)),
    "proxy_a2c": PolicyConfig(name="proxy_a2c", algo="a2c", widths=PROXY_WIDTHS,
                              recurrence="none", net_arch=(64,)),
    # DS-RNN (evonav.rl.srnn; widths mapped as documented there)
    "dsrnn_paper": PolicyConfig(name="dsrnn_paper", recurrence="srnn"),
    "dsrnn_laptop": PolicyConfig(name="dsrnn_laptop", widths=LAPTOP_WIDTHS, recurrence="srnn",
                                 rnn_hidden=32, net_arch=(64, 64)),
}


def get_policy_config(cfg: str | PolicyConfig | dict[str, Any]) -> PolicyConfig:
    """Resolve a preset name, a dict (see :meth:`PolicyConfig.from_dict`) or a config."""
    if isinstance(cfg, PolicyConfig):
        return cfg
    if isinstance(cfg, str):
        if cfg not in POLICY_PRESETS:
            raise ValueError(f"unknown policy preset {cfg!r}; choose from {sorted(POLICY_PRESETS)}")
        return POLICY_PRESETS[cfg]
    if isinstance(cfg, dict):
        return PolicyConfig.from_dict(cfg)
    raise TypeError(f"policy config must be a preset name, dict or PolicyConfig, got {type(cfg)}")


class _GRUAsLSTM(nn.Module):
    """A GRU with the call signature of ``nn.LSTM`` so sb3-contrib's RecurrentPPO can drive it.

    ``forward(x (T, N, in), (h, c)) -> (out (T, N, hidden), (h', c))``; ``c`` is carried unchanged
    (always zeros) because a GRU has no cell state.
    """

    def __init__(self, input_size: int, hidden_size: int, num_layers: int = 1):
        super().__init__()
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.num_layers = num_layers
        self.gru = nn.GRU(input_size, hidden_size, num_layers=num_layers)

    def forward(self, x: th.Tensor, states: tuple[th.Tensor, th.Tensor]
                ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        h, c = states
        out, h_new = self.gru(x, h.contiguous())
        return out, (h_new, c)


class CrowdNavGRUPolicy(RecurrentActorCriticPolicy):
    """RecurrentPPO policy: :class:`CrowdAttnExtractor` -> GRU -> actor/critic MLPs -> Gaussian.

    The attention extractor is shared by actor and critic; the actor and the critic each get a
    GRU of size ``lstm_hidden_size`` (sb3-contrib's layout; its "shared" option would stop the
    value gradient at the recurrent core). Accepts the same arguments as
    ``RecurrentActorCriticPolicy``.
    """

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", CrowdAttnExtractor)
        kwargs["shared_lstm"] = False
        kwargs["enable_critic_lstm"] = True
        super().__init__(*args, **kwargs)
        hidden = self.lstm_output_dim
        n_layers = self.lstm_hidden_state_shape[0]
        self.lstm_actor = _GRUAsLSTM(self.features_dim, hidden, n_layers)
        self.lstm_critic = _GRUAsLSTM(self.features_dim, hidden, n_layers)
        self.optimizer = self.optimizer_class(self.parameters(), lr=self._lr0,
                                              **self.optimizer_kwargs)

    def _build(self, lr_schedule: Any) -> None:  # remember the initial lr for the rebuilt optimizer
        self._lr0 = lr_schedule(1)
        super()._build(lr_schedule)


def policy_spec(cfg: PolicyConfig, layout: Any = None) -> tuple[Any, dict[str, Any]]:
    """``(policy, policy_kwargs)`` to hand to SB3 ``PPO``/``A2C`` or sb3-contrib ``RecurrentPPO``.

    For "framestack" the env must be wrapped with :func:`wrap_env_for_policy` first. ``layout``
    (an :class:`~evonav.rl.flatobs.ObsLayout` or its JSON): the env gives flat observations of
    that layout; the extractor gets it as ``layout`` (recorded in the saved model) and the
    feed-forward policy is SB3's ``MlpPolicy`` instead of ``MultiInputPolicy`` (the same network
    behind the extractor). None leaves the spec exactly as before the option existed.
    """
    lay = None
    if layout is not None:
        from evonav.rl.flatobs import ObsLayout

        lay = ObsLayout.from_json(layout).to_json()
    if cfg.recurrence == "srnn":
        from evonav.rl.srnn import srnn_policy_spec

        return srnn_policy_spec(cfg, lay)
    act = nn.Tanh if cfg.activation == "tanh" else nn.ReLU
    fek: dict[str, Any] = {"widths": asdict(cfg.widths), "impl": cfg.extractor_impl}
    if lay is not None:
        fek["layout"] = lay
    kwargs: dict[str, Any] = {
        "features_extractor_class": CrowdAttnExtractor,
        "features_extractor_kwargs": fek,
        "net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)},
        "activation_fn": act,
        "log_std_init": cfg.log_std_init,
    }
    if cfg.fused_adam and cfg.algo == "ppo":
        kwargs["optimizer_kwargs"] = {"eps": 1e-5, "fused": True}
    if not cfg.share_extractor and cfg.recurrence != "gru":
        kwargs["share_features_extractor"] = False
    if cfg.recurrence == "gru":
        kwargs["lstm_hidden_size"] = cfg.rnn_hidden
        return CrowdNavGRUPolicy, kwargs
    return ("MultiInputPolicy" if lay is None else "MlpPolicy"), kwargs


class RobotHistoryWrapper(VecEnvWrapper):
    """Adds ``robot_history`` (k*9,) = the last ``k`` frames of [temporal_edges, robot_node],
    oldest first, to every observation (the "framestack" temporal features).

    After a reset (or an auto-reset at episode end) the history is filled with the first frame.
    ``infos[i]["terminal_observation"]`` gets the key too, so SB3 can bootstrap timeouts.
    Human rows are *not* stacked: they are re-sorted by distance every step, so a row index does
    not identify a human across frames (the per-human temporal signal is in the 5 predicted
    positions of ``spatial_edges``).
    """

    def __init__(self, venv: VecEnv, k: int = 4):
        if k < 1:
            raise ValueError(f"history length must be >= 1, got {k}")
        space = venv.observation_space
        _check_obs_space(space)
        new = dict(space.spaces)
        new[HISTORY_KEY] = spaces.Box(-np.inf, np.inf, (k * ROBOT_FEATURES,), np.float32)
        super().__init__(venv, observation_space=spaces.Dict(new))
        self.k = k
        self._hist = np.zeros((venv.num_envs, k, ROBOT_FEATURES), np.float32)

    @staticmethod
    def _frame(obs: dict[str, np.ndarray]) -> np.ndarray:
        n = obs["robot_node"].shape[0]
        return np.concatenate([obs["temporal_edges"].reshape(n, -1),
                               obs["robot_node"].reshape(n, -1)], axis=1).astype(np.float32)

    def _out(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = dict(obs)
        out[HISTORY_KEY] = self._hist.reshape(self.num_envs, -1).copy()
        return out

    def reset(self) -> dict[str, np.ndarray]:
        obs = self.venv.reset()
        self._hist[:] = self._frame(obs)[:, None, :]
        return self._out(obs)

    def step_wait(self):  # type: ignore[override]
        obs, rew, done, infos = self.venv.step_wait()
        frame = self._frame(obs)
        self._hist[:, :-1] = self._hist[:, 1:]
        self._hist[:, -1] = frame
        for i in np.flatnonzero(done):
            term = infos[i].get("terminal_observation")
            if isinstance(term, dict):
                t = dict(term)
                f = np.concatenate([np.asarray(term["temporal_edges"]).ravel(),
                                    np.asarray(term["robot_node"]).ravel()]).astype(np.float32)
                h = self._hist[i].copy()
                h[-1] = f
                t[HISTORY_KEY] = h.reshape(-1)
                infos[i]["terminal_observation"] = t
            self._hist[i] = frame[i][None, :]
        return self._out(obs), rew, done, infos


def wrap_env_for_policy(venv: VecEnv, cfg: PolicyConfig) -> VecEnv:
    """Apply the env wrappers the policy needs (only "framestack" needs one)."""
    if cfg.recurrence == "framestack":
        return RobotHistoryWrapper(venv, cfg.history_len)
    return venv


def with_overrides(cfg: PolicyConfig, **kw: Any) -> PolicyConfig:
    """Copy of ``cfg`` with fields replaced (validated)."""
    return replace(cfg, **kw)


__all__ = [
    "REQUIRED_KEYS", "ROBOT_FEATURES", "HISTORY_KEY", "MIN_SOFTMAX_KEYS", "ExtractorWidths",
    "PolicyConfig", "PAPER_WIDTHS", "LAPTOP_WIDTHS", "PROXY_WIDTHS",
    "POLICY_PRESETS", "get_policy_config", "CrowdAttnExtractor", "CrowdNavGRUPolicy",
    "RobotHistoryWrapper", "policy_spec", "wrap_env_for_policy", "with_overrides",
]
