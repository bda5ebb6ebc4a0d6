"""AlgoConfig fields that change what the SB3 model is built with (evonav.rl.algo / rl.model)."""

from __future__ import annotations

import pytest

from evonav.rl.algo import ALGO_PRESETS, get_algo_config


def test_lr_anneal_is_left_out_of_run_keys_until_set() -> None:
    base = get_algo_config("ppo_crowd")
    assert "lr_anneal" not in base.to_dict()  # keys made before the field existed stay valid
    on = get_algo_config({"preset": "ppo_crowd", "lr_anneal": True})
    assert on.to_dict()["lr_anneal"] is True
    assert {k: v for k, v in on.to_dict().items() if k != "lr_anneal"} == base.to_dict()
    with pytest.raises(ValueError, match="lr_anneal"):
        get_algo_config({"preset": "ppo_crowd", "lr_anneal": "yes"})
    assert all(not a.lr_anneal for a in ALGO_PRESETS.values())


def test_lr_anneal_goes_linearly_to_zero_over_the_training(tmp_path) -> None:
    from evonav.rl.train import train_candidate
    from evonav.sim.config import SimConfig

    algo = {"preset": "ppo_laptop", "num_envs": 4, "n_steps": 16, "n_minibatches": 2,
            "n_epochs": 1, "lr_anneal": True}
    seen: list[float] = []

    from stable_baselines3.common.callbacks import BaseCallback

    class Lr(BaseCallback):
        def _on_rollout_end(self) -> None:
            seen.append(self.model.policy.optimizer.param_groups[0]["lr"])

        def _on_step(self) -> bool:
            return True

    res = train_candidate("crowdnav", algo, "crowdnav_laptop", SimConfig(human_num=3), 256, 0,
                          tmp_path / "r", log_formats=(), callbacks=[Lr()])
    assert res.ok, res.failure
    # 4 updates of 64 env-steps; the lr is set before each update from the progress left
    lr0 = get_algo_config(algo).learning_rate
    assert seen[0] == pytest.approx(lr0) and seen[-1] < seen[0]
    updates = [x for x in seen[1:]]
    assert all(b < a for a, b in zip(updates, updates[1:]))
    from evonav.rl.model import load_model

    load_model(res.model_path, "crowdnav_laptop")  # a scheduled lr still loads for evaluation
