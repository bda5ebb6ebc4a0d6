"""DS-RNN: the decentralized structural-RNN robot policy (Liu et al. 2021) as released in
CrowdNav++'s repository (``robot.policy = 'srnn'``; network facts in crowdnav.md 4.2), trained
with sb3-contrib's RecurrentPPO.

Input (no predictions: DS-RNN's env is CrowdNav++'s ``CrowdSimVarNum-v0``, whose spatial edges
hold only the current relative position). :class:`SRNNInput` turns the simulator's Dict
observation (batch B, H = max humans) into one flat vector per env::

    robot_node (7) | temporal_edges (2) | spatial_edges[:, :, 0:2] (H*2, m) | visible_masks (H)

The recurrent core, :class:`SRNNCore`, one step for N envs:

1. temporal edge RNN: robot velocity ``Linear(2, e)+ReLU -> GRUCell(e, E)``;
2. spatial edge RNN (weights shared across humans): each human's position relative to the
   robot ``Linear(2, e)+ReLU -> GRUCell(e, E)``; undetected humans get a zero input;
3. edge attention: ``Linear(E, a)`` on the temporal state and on every spatial state, dot
   product times ``H / sqrt(a)``, softmax over detected humans, weighted sum of spatial states;
4. node RNN: ``Linear(7 [+3], 3) -> Linear(3, e)+ReLU`` on the robot node ||
   ``Linear(2E, e)+ReLU`` on (temporal state, attended spatial state) -> ``GRUCell(2e, R)``;
5. output ``Linear(R, O)``, then SB3's actor and critic MLPs (tanh) and Gaussian head.

Widths come from the :class:`~evonav.rl.policies.PolicyConfig` (no new config type):
``e = widths.core_in`` (DS-RNN 64), ``E = widths.spatial_dim`` (256), ``a = widths.rh_dim`` (64),
``O = widths.robot_dim`` (256), ``R = rnn_hidden`` (128), actor/critic ``net_arch`` (256, 256);
the paper presets give exactly DS-RNN's sizes. ``widths.goal_relative`` appends
``(g - p, |g - p|)`` to the robot node input (laptop presets only).

Recurrent state: the three RNNs' hidden states are packed into one vector per env,
``[h_temporal (E) | h_spatial (H*E) | h_node (R)]``, and carried by RecurrentPPO as its "LSTM"
hidden state (the cell state is unused zeros); RecurrentPPO zeroes it at episode starts and
trains on sequences of ``n_steps`` with truncated back-propagation through time, like
DS-RNN's 30-step sequences. Departures are listed in docs/fidelity.md ("DS-RNN").
"""

from __future__ import annotations

import math
from typing import Any

import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from evonav.rl.flatobs import extractor_layout

#: robot_node (7) + temporal_edges (2).
ROBOT_NODE, ROBOT_VEL = 7, 2


class SRNNInput(BaseFeaturesExtractor):
    """Flatten the Dict observation into ``(B, 9 + 3H)``: robot node, velocity, the current
    relative positions (first 2 of the 12 spatial-edge columns; predictions dropped) and the
    visibility mask. Undetected humans' positions are zeroed (the padding value is never seen)."""

    def __init__(self, observation_space: spaces.Space, layout: Any = None):
        dict_space, self.layout = extractor_layout(observation_space, layout)
        self.h_max = int(dict_space["spatial_edges"].shape[0])
        super().__init__(observation_space, features_dim=ROBOT_NODE + ROBOT_VEL + 3 * self.h_max)

    def forward(self, obs: dict[str, th.Tensor] | th.Tensor) -> th.Tensor:
        if self.layout is not None:  # flat observations (evonav.rl.flatobs)
            obs = self.layout.unflatten(obs)
        b = obs["robot_node"].shape[0]
        rel = obs["spatial_edges"].reshape(b, self.h_max, -1)[:, :, :2]
        mask = (obs["visible_masks"].reshape(b, self.h_max) > 0.5).to(rel.dtype)
        rel = rel * mask.unsqueeze(-1)
        return th.cat([obs["robot_node"].reshape(b, -1), obs["temporal_edges"].reshape(b, -1),
                       rel.reshape(b, -1), mask], dim=1)


class SRNNCore(nn.Module):
    """The DS-RNN recurrent core with the call signature of ``nn.LSTM`` (what RecurrentPPO
    drives): ``forward(x (T, N, 9+3H), (h (1, N, S), c)) -> (out (T, N, O), (h', c))`` with the
    packed state size ``S = hidden_size = E + H*E + R`` (module docstring)."""

    num_layers = 1

    def __init__(self, h_max: int, *, embed: int = 64, edge_hidden: int = 256, attn: int = 64,
                 node_hidden: int = 128, out_dim: int = 256, goal_relative: bool = False):
        super().__init__()
        self.h_max, self.E, self.R, self.out_dim = int(h_max), int(edge_hidden), int(node_hidden), int(out_dim)
        self.goal_relative = bool(goal_relative)
        self.input_size = ROBOT_NODE + ROBOT_VEL + 3 * self.h_max
        self.hidden_size = self.E * (1 + self.h_max) + self.R
        self.temporal_embed = nn.Sequential(nn.Linear(2, embed), nn.ReLU())
        self.temporal_rnn = nn.GRUCell(embed, self.E)
        self.spatial_embed = nn.Sequential(nn.Linear(2, embed), nn.ReLU())
        self.spatial_rnn = nn.GRUCell(embed, self.E)
        self.attn_temporal = nn.Linear(self.E, attn)
        self.attn_spatial = nn.Linear(self.E, attn)
        self.temperature = self.h_max / math.sqrt(attn)
        robot_in = ROBOT_NODE + (3 if self.goal_relative else 0)
        self.robot_embed = nn.Sequential(nn.Linear(robot_in, 3), nn.Linear(3, embed), nn.ReLU())
        self.edge_embed = nn.Sequential(nn.Linear(2 * self.E, embed), nn.ReLU())
        self.node_rnn = nn.GRUCell(2 * embed, self.R)
        self.out = nn.Linear(self.R, self.out_dim)

    def step(self, x: th.Tensor, h: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """One time step for ``x (N, in)``, packed state ``h (N, S)``; returns
        ``(out (N, O), h' (N, S), attention weights (N, H))``."""
        n, hm, E = x.shape[0], self.h_max, self.E
        node, vel = x[:, :ROBOT_NODE], x[:, ROBOT_NODE:ROBOT_NODE + ROBOT_VEL]
        rel = x[:, 9:9 + 2 * hm].reshape(n, hm, 2)
        mask = x[:, 9 + 2 * hm:] > 0.5                                   # (N, H)
        h_t, h_s, h_n = h[:, :E], h[:, E:E * (1 + hm)].reshape(n * hm, E), h[:, E * (1 + hm):]
        h_t = self.temporal_rnn(self.temporal_embed(vel), h_t)            # (N, E)
        h_s = self.spatial_rnn(self.spatial_embed(rel).reshape(n * hm, -1), h_s).reshape(n, hm, E)
        score = th.einsum("nha,na->nh", self.attn_spatial(h_s), self.attn_temporal(h_t))
        score = (score * self.temperature).masked_fill(~mask, -1e9)
        w = th.softmax(score, dim=1) * mask.to(score.dtype)              # 0 when none detected
        att = th.einsum("nh,nhe->ne", w, h_s)                            # (N, E)
        if self.goal_relative:
            g = node[:, 3:5] - node[:, 0:2]
            node = th.cat([node, g, th.linalg.vector_norm(g, dim=1, keepdim=True)], 1)
        node_in = th.cat([self.robot_embed(node), self.edge_embed(th.cat([h_t, att], 1))], 1)
        h_n = self.node_rnn(node_in, h_n)                                 # (N, R)
        h_new = th.cat([h_t, h_s.reshape(n, -1), h_n], 1)
        return self.out(h_n), h_new, w

    def forward(self, x: th.Tensor, states: tuple[th.Tensor, th.Tensor]
                ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        h, c = states
        hh = h[0]
        outs = []
        for t in range(x.shape[0]):
            o, hh, _ = self.step(x[t], hh)
            outs.append(o)
        return th.stack(outs), (hh.unsqueeze(0), c)


class SRNNPolicy(RecurrentActorCriticPolicy):
    """RecurrentPPO policy: :class:`SRNNInput` -> :class:`SRNNCore` -> actor/critic MLPs.

    Actor and critic each own an SRNN core (sb3-contrib's separate-LSTM layout; DS-RNN shares
    one core between the two heads, see docs/fidelity.md). Extra keyword ``srnn`` holds the
    core's widths (``embed, edge_hidden, attn, node_hidden, out_dim, goal_relative``).
    """

    def __init__(self, observation_space: spaces.Dict, action_space: spaces.Space, lr_schedule: Any,
                 *args: Any, srnn: dict[str, Any] | None = None, **kwargs: Any):
        self._srnn = dict(srnn or {})
        fek = kwargs.get("features_extractor_kwargs") or {}
        dict_space, _ = extractor_layout(observation_space, fek.get("layout"))
        self._h_max = int(dict_space["spatial_edges"].shape[0])
        kwargs["features_extractor_class"] = SRNNInput
        kwargs["shared_lstm"] = False
        kwargs["enable_critic_lstm"] = True
        kwargs["lstm_hidden_size"] = 1  # placeholder LSTMs, replaced below
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)
        self.lstm_actor = SRNNCore(self._h_max, **self._srnn)
        self.lstm_critic = SRNNCore(self._h_max, **self._srnn)
        self.lstm_output_dim = self.lstm_actor.out_dim
        self.lstm_hidden_state_shape = (1, 1, self.lstm_actor.hidden_size)
        self.optimizer = self.optimizer_class(self.parameters(), lr=self._lr0, **self.optimizer_kwargs)

    def _build(self, lr_schedule: Any) -> None:
        self._lr0 = lr_schedule(1)
        super()._build(lr_schedule)

    def _build_mlp_extractor(self) -> None:
        from stable_baselines3.common.torch_layers import MlpExtractor

        out_dim = int(self._srnn.get("out_dim", 256))
        self.mlp_extractor = MlpExtractor(out_dim, net_arch=self.net_arch,
                                          activation_fn=self.activation_fn, device=self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        d = super()._get_constructor_parameters()
        d["srnn"] = self._srnn
        return d


def srnn_widths(cfg: Any) -> dict[str, Any]:
    """The core's widths from a ``PolicyConfig`` (mapping in the module docstring)."""
    w = cfg.widths
    return {"embed": w.core_in, "edge_hidden": w.spatial_dim, "attn": w.rh_dim,
            "node_hidden": int(cfg.rnn_hidden), "out_dim": w.robot_dim,
            "goal_relative": bool(w.goal_relative)}


def srnn_policy_spec(cfg: Any, layout: Any = None) -> tuple[Any, dict[str, Any]]:
    """``(SRNNPolicy, policy_kwargs)`` for sb3-contrib ``RecurrentPPO``; ``layout`` (JSON of an
    :class:`~evonav.rl.flatobs.ObsLayout`): flat observations, handed to :class:`SRNNInput`."""
    act = nn.Tanh if cfg.activation == "tanh" else nn.ReLU
    kw = {"srnn": srnn_widths(cfg), "net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)},
          "activation_fn": act, "log_std_init": cfg.log_std_init}
    if layout is not None:
        kw["features_extractor_kwargs"] = {"layout": layout}
    return SRNNPolicy, kw


def packed_state_size(h_max: int, cfg: Any) -> int:
    """Size of the packed recurrent state per env for ``h_max`` humans."""
    w = srnn_widths(cfg)
    return int(w["edge_hidden"]) * (1 + int(h_max)) + int(w["node_hidden"])


__all__ = ["SRNNInput", "SRNNCore", "SRNNPolicy", "srnn_policy_spec", "srnn_widths",
           "packed_state_size"]
