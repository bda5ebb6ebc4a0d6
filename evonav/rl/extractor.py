"""The CrowdNav++-class attention encoder (:class:`CrowdAttnExtractor`) and its widths.

The layer structure is described in :mod:`evonav.rl.policies` (module docstring). Two forward
implementations compute the same function with the same parameters: ``forward_fast`` (the
default; packed per-human layers, batched-matmul attention) and ``forward_reference`` (the
original padded layout with ``nn.MultiheadAttention``). :mod:`evonav.rl.policies` re-exports
every name here, so models saved when the class lived there still load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from evonav.rl.flatobs import extractor_layout

#: Keys the extractor requires in the observation space.
REQUIRED_KEYS = ("robot_node", "temporal_edges", "spatial_edges", "visible_masks")
ROBOT_FEATURES = 9  # temporal_edges (2) + robot_node (7)
HISTORY_KEY = "robot_history"
#: Attention scores are padded to at least this many keys (CPU softmax is slow below 16).
MIN_SOFTMAX_KEYS = 16


@dataclass(frozen=True)
class ExtractorWidths:
    """Layer widths of :class:`CrowdAttnExtractor` (layout: :mod:`evonav.rl.policies` docstring).

    ``qkv_proj=True`` adds CrowdNav++'s separate q/k/v ``Linear(attn_dim, attn_dim)`` layers in
    front of ``nn.MultiheadAttention``; MHA's own input projection already is a learned linear
    map per q/k/v, so two linear maps in a row span the same functions. The default (False) drops
    the redundant pair: at the paper width it is ~40 % of the extractor's multiply-adds.

    ``goal_relative=True`` appends ``(gx - px, gy - py, |g - p|)`` to the robot embedding's input
    (CrowdNav++ gives the network only world-frame positions and lets it learn the difference).
    """

    robot_dim: int = 256
    hh_hidden: int = 128
    attn_dim: int = 512
    n_heads: int = 8
    spatial_dim: int = 256
    rh_dim: int = 64
    core_in: int = 64
    hh_attention: bool = True
    qkv_proj: bool = False
    goal_relative: bool = False

    def __post_init__(self) -> None:
        for name in ("robot_dim", "hh_hidden", "attn_dim", "n_heads", "spatial_dim", "rh_dim",
                     "core_in"):
            v = getattr(self, name)
            if not isinstance(v, int) or v <= 0:
                raise ValueError(f"ExtractorWidths.{name} must be a positive int, got {v!r}")
        if self.hh_attention and self.attn_dim % self.n_heads:
            raise ValueError(f"attn_dim {self.attn_dim} is not divisible by n_heads {self.n_heads}")


#: CrowdNav++ widths (robot 256, human 128/512, 8 heads, spatial 256, attention 64, GRU in 64+64).
PAPER_WIDTHS = ExtractorWidths()
#: Narrow widths for the 2-core laptop preset (32 everywhere: twice the training throughput of
#: 64, benchmarks/training_throughput.py).
LAPTOP_WIDTHS = ExtractorWidths(robot_dim=32, hh_hidden=32, attn_dim=32, n_heads=2,
                                spatial_dim=32, rh_dim=16, core_in=32, goal_relative=True)
#: Laptop widths doubled (64; relation-head 32): issue 25's 20-human runs learn faster per env-step
#: and per CPU-second with it (benchmarks/crowd_recipe.py, row curr_e1_w64).
LAPTOP64_WIDTHS = ExtractorWidths(robot_dim=64, hh_hidden=64, attn_dim=64, n_heads=2,
                                  spatial_dim=64, rh_dim=32, core_in=64, goal_relative=True)
#: Stage II proxy: no human-human attention, tiny widths.
PROXY_WIDTHS = ExtractorWidths(robot_dim=32, hh_hidden=32, attn_dim=32, n_heads=1,
                               spatial_dim=32, rh_dim=16, core_in=32, hh_attention=False,
                               goal_relative=True)


def _check_obs_space(space: gym.Space) -> tuple[int, int]:
    """Return (H_max, edge_dim) after checking that ``space`` is the simulator's Dict space."""
    if not isinstance(space, spaces.Dict):
        raise TypeError(f"CrowdAttnExtractor needs a gymnasium Dict observation space, got {space}")
    missing = [k for k in REQUIRED_KEYS if k not in space.spaces]
    if missing:
        raise ValueError(f"observation space lacks keys {missing}; has {list(space.spaces)}")
    se = space["spatial_edges"].shape
    if len(se) != 2:
        raise ValueError(f"spatial_edges must have shape (H, D), got {se}")
    if space["visible_masks"].shape != (se[0],):
        raise ValueError(f"visible_masks shape {space['visible_masks'].shape} does not match "
                         f"spatial_edges rows {se[0]}")
    return int(se[0]), int(se[1])


class CrowdAttnExtractor(BaseFeaturesExtractor):
    """CrowdNav++-class attention encoder; output ``(B, 2 * widths.core_in)`` features.

    Undetected humans (``visible_masks == 0``) influence nothing: they are excluded from the
    human-human keys and get exactly zero weight in the robot-human attention. With no human
    detected the attention output is a zero vector (no NaN).

    :param observation_space: the simulator's Dict space (optionally with ``robot_history``),
        or with ``layout`` the flat ``Box`` of that layout (:mod:`evonav.rl.flatobs`).
    :param widths: layer widths.
    :param layout: flat-observation layout (``ObsLayout`` or its JSON); the flat tensor is sliced
        back into the Dict fields before the forward (same network, same parameters).
    """

    def __init__(self, observation_space: spaces.Space, widths: ExtractorWidths | dict = PAPER_WIDTHS,
                 impl: Literal["fast", "reference"] = "fast", layout: Any = None):
        if impl not in ("fast", "reference"):
            raise ValueError(f"CrowdAttnExtractor impl must be 'fast' or 'reference', got {impl!r}")
        self.impl = impl
        if isinstance(widths, dict):
            widths = ExtractorWidths(**widths)
        dict_space, self.layout = extractor_layout(observation_space, layout)
        h_max, edge_dim = _check_obs_space(dict_space)
        super().__init__(observation_space, features_dim=2 * widths.core_in)
        observation_space = dict_space
        self.widths = widths
        self.h_max = h_max
        self.use_history = HISTORY_KEY in observation_space.spaces
        robot_in = (int(np.prod(observation_space[HISTORY_KEY].shape)) if self.use_history
                    else ROBOT_FEATURES) + (3 if widths.goal_relative else 0)
        w = widths
        self.robot_linear = nn.Sequential(nn.Linear(robot_in, w.robot_dim), nn.ReLU())
        self.human_embed = nn.Sequential(
            nn.Linear(edge_dim, w.hh_hidden), nn.ReLU(),
            nn.Linear(w.hh_hidden, w.attn_dim), nn.ReLU(),
        )
        if w.hh_attention:
            if w.qkv_proj:
                self.q = nn.Linear(w.attn_dim, w.attn_dim)
                self.k = nn.Linear(w.attn_dim, w.attn_dim)
                self.v = nn.Linear(w.attn_dim, w.attn_dim)
            self.mha = nn.MultiheadAttention(w.attn_dim, w.n_heads, batch_first=True)
        self.spatial_linear = nn.Sequential(nn.Linear(w.attn_dim, w.spatial_dim), nn.ReLU())
        self.rh_robot = nn.Linear(w.robot_dim, w.rh_dim)
        self.rh_human = nn.Linear(w.spatial_dim, w.rh_dim)
        # CrowdNav++ multiplies the score by num_edges / sqrt(d) (not divides).
        self.temperature = float(h_max) / math.sqrt(w.rh_dim)
        self.core_robot = nn.Sequential(nn.Linear(w.robot_dim, w.core_in), nn.ReLU())
        self.core_attn = nn.Sequential(nn.Linear(w.spatial_dim, w.core_in), nn.ReLU())
        #: lower-precision autocast dtype of the forward (``th.bfloat16``) or None (float32).
        #: A plain attribute, not a parameter or a constructor argument: it is not saved with
        #: the model (a saved model loads in float32); set by :mod:`evonav.rl.precision`.
        self.autocast_dtype: th.dtype | None = None

    def _robot(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """Robot embedding ``(B, robot_dim)``."""
        if self.use_history:
            robot_in = obs[HISTORY_KEY].flatten(1)
        else:
            robot_in = th.cat([obs["temporal_edges"].flatten(1), obs["robot_node"].flatten(1)], 1)
        if self.widths.goal_relative:
            node = obs["robot_node"].flatten(1)
            rel = node[:, 3:5] - node[:, 0:2]
            robot_in = th.cat([robot_in, rel, th.linalg.vector_norm(rel, dim=1, keepdim=True)], 1)
        return self.robot_linear(robot_in)

    def forward(self, obs: dict[str, th.Tensor] | th.Tensor) -> th.Tensor:
        """``(B, 2 * core_in)`` features (the fast path unless ``impl="reference"``); a flat
        ``(B, layout.size)`` tensor is sliced back into the Dict fields first. With
        :attr:`autocast_dtype` set, the forward runs under ``torch.autocast`` (linear layers and
        matmuls in that dtype) and the features are returned as float32."""
        if self.layout is not None:
            obs = self.layout.unflatten(obs)
        run = self.forward_reference if self.impl == "reference" else self.forward_fast
        if self.autocast_dtype is None:
            return run(obs)
        dev = obs["spatial_edges"].device.type
        with th.autocast(device_type=dev, dtype=self.autocast_dtype):
            out = run(obs)
        return out.float()  # the heads, the loss and the optimizer stay float32

    def forward_fast(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """Same function as :meth:`forward_reference`, computed with less work.

        The per-human layers run on the N detected humans only, packed as ``(N, ·)`` rows;
        attention runs on a padded ``(B, L, ·)`` layout with ``L = max(16, max detected)``
        (softmax over fewer than 16 keys is much slower per element on CPU) and the key mask as
        an additive bias (-1e9: masked keys get exactly zero weight in float32). Human-human
        attention is ``nn.MultiheadAttention``'s math as batched matmuls over its own
        parameters, so saved models load unchanged.
        """
        w = self.widths
        robot = self._robot(obs)                                    # (B, robot_dim)
        core_r = self.core_robot(robot)
        edges = obs["spatial_edges"]
        b, h, d = edges.shape
        mask = obs["visible_masks"].reshape(b, -1) > 0.5           # (B, H)
        counts = mask.sum(1)
        hd = int(counts.max()) if b else 0
        if hd == 0:
            return th.cat([core_r, self.core_attn(robot.new_zeros(b, w.spatial_dim))], dim=1)
        src = mask.reshape(-1).nonzero().squeeze(1)                 # (N,) rows of B*H
        b_idx = th.div(src, h, rounding_mode="floor")
        pos = (mask.cumsum(1) - 1).reshape(-1)[src]                 # rank among the detected
        lk = max(hd, MIN_SOFTMAX_KEYS)
        dst = b_idx * lk + pos                                      # (N,) rows of B*L
        hum = self.human_embed(edges.reshape(b * h, d)[src])        # (N, attn_dim)
        valid = th.arange(lk, device=edges.device).unsqueeze(0) < counts.unsqueeze(1)  # (B, L)
        # the mask bias in the input's dtype (float32 also under autocast: softmax in float32)
        neg = th.zeros((b, lk), dtype=edges.dtype, device=hum.device).masked_fill(~valid, -1e9)
        if w.hh_attention:
            e, nh = w.attn_dim, w.n_heads
            dh = e // nh
            wt, bs = self.mha.in_proj_weight, self.mha.in_proj_bias
            if w.qkv_proj:
                qkv = th.cat([nn.functional.linear(self.q(hum), wt[:e], bs[:e]),
                              nn.functional.linear(self.k(hum), wt[e:2 * e], bs[e:2 * e]),
                              nn.functional.linear(self.v(hum), wt[2 * e:], bs[2 * e:])], 1)
            else:
                qkv = nn.functional.linear(hum, wt, bs)             # (N, 3E)
            pad = qkv.new_zeros(b * lk, 3 * e).index_copy_(0, dst, qkv)  # in place: no clone
            pad = pad.view(b, lk, 3, nh, dh).permute(2, 0, 3, 1, 4)  # (3, B, nh, L, dh)
            q, k, v = pad.unbind(0)  # one stacked gradient in backward (pad[i] allocates three)
            score = th.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(dh))
            score = score + neg[:, None, None, :]
            o = th.matmul(th.softmax(score, dim=-1), v)              # (B, nh, L, dh)
            o = o.transpose(1, 2).reshape(b * lk, e)[dst]           # (N, E) detected queries
            hum = nn.functional.linear(o, self.mha.out_proj.weight, self.mha.out_proj.bias)
        spatial = self.spatial_linear(hum)                          # (N, spatial_dim)
        kh = self.rh_human(spatial)                                 # (N, rh)
        qr = self.rh_robot(robot)                                   # (B, rh)
        # the robot-human score in the input's dtype also under autocast (no-op casts without)
        s = (kh.to(edges.dtype) * qr.to(edges.dtype)[b_idx]).sum(1) * self.temperature  # (N,)
        score = neg.reshape(-1).index_copy(0, dst, s.to(neg.dtype)).view(b, lk)
        wts = th.softmax(score, dim=1).reshape(-1)[dst]             # (N,)
        part = wts.unsqueeze(1) * spatial                           # (N, spatial_dim)
        att = part.new_zeros(b, w.spatial_dim).index_add(0, b_idx, part)
        return th.cat([core_r, self.core_attn(att)], dim=1)

    def forward_reference(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """The original layout: every row of H_max through every layer, ``nn.MultiheadAttention``
        with a key-padding mask (kept as the reference the fast path is tested against)."""
        robot = self._robot(obs)                                   # (B, robot_dim)
        edges = obs["spatial_edges"]                               # (B, H, D)
        mask = obs["visible_masks"].reshape(edges.shape[0], -1) > 0.5  # (B, H) True = detected
        any_vis = mask.any(dim=1, keepdim=True)                    # (B, 1)
        # Rows of undetected humans are zeroed before any layer, so arbitrary padding values
        # (15 or anything else) cannot produce inf/NaN downstream.
        edges = th.where(mask.unsqueeze(-1), edges, th.zeros((), dtype=edges.dtype))
        hum = self.human_embed(edges)                              # (B, H, attn_dim)
        if self.widths.hh_attention:
            # key_padding_mask: True = ignore. If nobody is detected, let the (zeroed) rows
            # attend to each other; the result is discarded below.
            kpm = ~(mask | ~any_vis)
            if self.widths.qkv_proj:
                q, k, v = self.q(hum), self.k(hum), self.v(hum)
            else:
                q = k = v = hum
            hum, _ = self.mha(q, k, v, key_padding_mask=kpm, need_weights=False)
        spatial = self.spatial_linear(hum)                         # (B, H, spatial_dim)
        qr = self.rh_robot(robot)                                  # (B, rh)
        kh = self.rh_human(spatial)                                # (B, H, rh)
        score = th.einsum("bhd,bd->bh", kh, qr) * self.temperature
        score = score.masked_fill(~mask, -1e9)
        weights = th.softmax(score, dim=1)
        weights = th.where(mask, weights, th.zeros((), dtype=weights.dtype))
        att = th.einsum("bh,bhd->bd", weights, spatial)            # (B, spatial_dim)
        att = att * any_vis.to(att.dtype)
        return th.cat([self.core_robot(robot), self.core_attn(att)], dim=1)


__all__ = ["REQUIRED_KEYS", "ROBOT_FEATURES", "HISTORY_KEY", "MIN_SOFTMAX_KEYS", "ExtractorWidths",
           "PAPER_WIDTHS", "LAPTOP_WIDTHS", "LAPTOP64_WIDTHS", "PROXY_WIDTHS",
           "CrowdAttnExtractor"]
