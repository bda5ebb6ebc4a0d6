"""What a leaner rollout forward could buy (issue 25, item 2): same run, same observations, the
per-step costs of PPO's rollout at 20 humans with the laptop network.

    .venv/bin/python benchmarks/rollout_forward.py
    .venv/bin/python benchmarks/rollout_forward.py --envs 128 --calls 200

Rows, each in ms per call for one batch of ``--envs`` envs (median of ``--repeats``, CPU time of
this process, one torch thread):

* ``sb3 forward``: what ``collect_rollouts`` calls, ``policy(obs_tensor)`` under ``no_grad``
  (features, both heads, the Gaussian, a sample and its log-probability);
* ``lean forward``: the same quantities from the same modules under ``inference_mode``
  without SB3's distribution object (the direct path the evaluation uses, plus the value head
  and a sample);
* ``env step``: the batched simulator's ``step`` with the training wrappers;
* ``update / env-step``: one PPO minibatch update of 256 (forward, backward, clip, Adam)
  divided by 256, times epochs x (rollout / minibatch): the update's share per env-step of the
  recipe ``--epochs``.

The table then bounds what replacing SB3's forward can gain end to end. Nothing is asserted;
the lean forward's actions are checked against SB3's for the same noise (printed).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def setup(envs: int, humans: int):
    import torch as th
    from stable_baselines3.common.vec_env import VecMonitor

    from evonav.rl.algo import get_algo_config
    from evonav.rl.envs import (default_env_factory, finite_action_space, training_sim_config,
                                wrap_learner_env)
    from evonav.rl.model import build_model
    from evonav.rl.policies import get_policy_config
    from evonav.rl.train import build_reward, as_reward_spec, wrap_env_for_policy
    from evonav.sim.config import SimConfig

    th.set_num_threads(1)
    algo = get_algo_config({"preset": "ppo_crowd", "num_envs": envs})
    pol_cfg = get_policy_config("crowdnav_laptop")
    env = default_env_factory(training_sim_config(SimConfig(human_num=humans), algo), envs,
                              build_reward(as_reward_spec("crowdnav")), 0)
    env = wrap_learner_env(wrap_env_for_policy(VecMonitor(finite_action_space(env)), pol_cfg), algo)
    model = build_model(algo, pol_cfg, env, seed=0)
    obs = env.reset()
    for _ in range(20):  # a few steps in, so humans are spread and visible
        obs, *_ = env.step(np.zeros((envs, 2), np.float32))
    return model, env, obs


def timed(fn, calls: int) -> float:
    fn()
    t = time.process_time()
    for _ in range(calls):
        fn()
    return (time.process_time() - t) / calls * 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=128, help=">= 128 (the update's minibatch is 256 rows from two steps)")
    ap.add_argument("--humans", type=int, default=20)
    ap.add_argument("--calls", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--epochs", type=int, default=1)
    args = ap.parse_args(argv)
    import torch as th
    from stable_baselines3.common.utils import obs_as_tensor

    model, env, obs = setup(args.envs, args.humans)
    pol = model.policy
    pol.set_training_mode(False)
    ot = obs_as_tensor(obs, pol.device)

    def sb3() -> None:
        with th.no_grad():
            pol(obs_as_tensor(obs, pol.device))

    def lean(noise: th.Tensor | None = None) -> th.Tensor:
        with th.inference_mode():
            t = obs_as_tensor(obs, pol.device)
            lat_pi, lat_vf = pol.mlp_extractor(pol.extract_features(t))
            pol.value_net(lat_vf)
            mean, log_std = pol.action_net(lat_pi), pol.log_std
            eps = th.randn_like(mean) if noise is None else noise
            act = mean + eps * log_std.exp()
            (-0.5 * eps.pow(2) - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
            return act

    acts = np.zeros((args.envs, 2), np.float32)
    pol.set_training_mode(True)
    obs2, *_ = env.step(acts)  # a minibatch of 256 from two steps of the rollout
    ot2 = obs_as_tensor(obs2, pol.device)
    batch = {k: th.cat([ot[k], ot2[k]])[:256].clone() for k in ot}
    mb = int(next(iter(batch.values())).shape[0])
    a_b = th.zeros(mb, 2)

    def update() -> None:
        v, lp, ent = pol.evaluate_actions(batch, a_b)
        loss = -lp.mean() + 0.5 * v.pow(2).mean()
        pol.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(pol.parameters(), 0.5)
        pol.optimizer.step()

    rows: dict[str, list[float]] = {"sb3 forward": [], "lean forward": [], "env step": [],
                                    "update (minibatch 256)": []}
    for _ in range(args.repeats):
        pol.set_training_mode(False)
        rows["sb3 forward"].append(timed(sb3, args.calls))
        rows["lean forward"].append(timed(lean, args.calls))
        rows["env step"].append(timed(lambda: env.step(acts), max(10, args.calls // 4)))
        pol.set_training_mode(True)
        rows["update (minibatch 256)"].append(timed(update, max(10, args.calls // 4)))
    pol.set_training_mode(False)
    # same noise -> same actions (SB3 samples mean + eps * std as well)
    with th.no_grad():
        dist = pol.get_distribution(ot)
        mean = dist.distribution.mean
    eps = th.randn_like(mean)
    same = th.allclose(lean(eps), mean + eps * pol.log_std.exp(), rtol=1e-5, atol=1e-6)
    med = {k: float(np.median(v)) for k, v in rows.items()}
    per = {k: v / args.envs * 1e3 for k, v in med.items()}  # µs per env-step
    per["update (minibatch 256)"] = med["update (minibatch 256)"] / mb * 1e3 * args.epochs
    total = per["sb3 forward"] + per["env step"] + per["update (minibatch 256)"]
    print(f"# rollout_forward --envs {args.envs} --humans {args.humans} --epochs {args.epochs}; "
          f"median of {args.repeats}, CPU time, 1 torch thread")
    print(f"{'part':<26} {'ms/call':>8} {'µs/env-step':>12} {'share':>6}")
    for k in rows:
        share = per[k] / total if k != "lean forward" else float("nan")
        print(f"{k:<26} {med[k]:8.2f} {per[k]:12.1f} {share:6.1%}")
    gain = per["sb3 forward"] - per["lean forward"]
    print(f"lean/sb3 forward: {med['sb3 forward'] / med['lean forward']:.2f}x; end to end at most "
          f"{total / (total - gain):.3f}x (the forward's saving over forward + step + update, "
          f"without SB3's buffer and callbacks); lean actions = SB3's for the same noise: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
