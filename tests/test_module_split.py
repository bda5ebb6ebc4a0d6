"""The modules split out of ``rl.train``, ``rl.workers``, ``rl.protocol``, ``rewards.sandbox``,
``sim.world``, ``sim.orca`` and ``search.refine`` keep every old import path: each name
re-exported from its old module is the very object of its new home."""

from __future__ import annotations

import importlib

import pytest

MOVED = {
    "evonav.rewards.runtime": {
        "evonav.rewards.timers": ["CallTimeout", "OneShotTimer", "TickTimer", "WALL_FACTOR"],
    },
    "evonav.rl.train": {
        "evonav.rl.reward_spec": ["RewardSpec", "as_reward_spec", "build_reward",
                                  "candidate_error_types", ("_limits_obj", "limits_obj")],
        "evonav.rl.algo": ["AlgoConfig", "ALGO_PRESETS", "get_algo_config"],
        "evonav.rl.envs": ["EnvFactory", "default_env_factory", "ACTION_BOUND",
                           "finite_action_space", "resolve_sim_config", "training_env_seed",
                           "training_sim_config", "wrap_learner_env"],
        "evonav.rl.model": ["build_model", "load_model", "resolve_device"],
        "evonav.rl.curve": ["CURVE_COLUMNS", "write_curve_csv", ("_outcome", "episode_outcome"),
                            ("_curve_callback", "curve_callback"), "outcome_rates"],
        "evonav.rl.result": ["TrainResult", ("_set_failure", "set_failure")],
        "evonav.rl.confinement": ["TRAIN_FSIZE_MB", "TRAIN_BASE_MB",
                                  ("_confine", "confine_training")],
    },
    "evonav.rl.workers": {
        "evonav.rl.tasks": ["TrainTask", "DEVICES", "INFRA_KINDS", "WALL_CLOCK_LIMIT",
                            "infrastructure_failure", "checkpoint_path", "load_checkpoint",
                            "save_checkpoint", ("_result_meta", "result_meta")],
        "evonav.rl.isolated": ["MAX_RESULT_BYTES", ("_child_main", "child_main"),
                               ("_warm_simulator", "warm_simulator"),
                               ("_exit_description", "exit_description"), ("_Running", "Running"),
                               ("_start", "start_process"), ("_kill", "kill_process"),
                               ("_collect", "collect_result")],
        "evonav.rl.local_pool": ["FORKSERVER_PRELOAD", ("_run_local", "run_local"),
                                 ("_limits_or_default", "limits_or_default")],
        "evonav.rl.ray_backend": ["ray_available", ("_run_ray", "run_ray"),
                                  ("_ray_entry", "ray_entry")],
    },
    "evonav.rl.protocol": {
        "evonav.rl.protocol_plan": ["Method", "ProtocolConfig", "Run", "CODE_PACKAGES", "plan",
                                    "run_key", "code_digest", "config_from_params",
                                    "methods_from_params", "search_seeds",
                                    ("_sim", "sim_overrides")],
    },
    "evonav.rewards.sandbox": {
        "evonav.rewards.sandbox_limits": ["SandboxLimits", "apply_process_limits", "LimitReport"],
        "evonav.rewards.pool": ["EvalResult", "SandboxPool", "smoke_test", "_as_batch"],
        "evonav.rewards.guarded": ["GuardedReward", "HARD_CALL_GRACE_S"],
        "evonav.rewards.worker_proc": [("_WorkerProc", "WorkerProc"), ("_Dead", "WorkerDead"),
                                       ("_Deadline", "WorkerDeadline"),
                                       ("_signal_name", "signal_name"), "_BOOT", "_PKG_ROOT"],
    },
    "evonav.sim.world": {
        "evonav.sim.world_kernels": ["_move", "_goal_reached", "_observe_state", "_build_obs"],
        "evonav.sim.record": ["RUNNING", "SUCCESS", "COLLISION", "TIMEOUT", "OUTCOME_NAMES"],
    },
    "evonav.sim.orca": {
        "evonav.sim.orca_lp": ["RVO_EPSILON", "orca_velocity", "_det", "_lp1", "_lp2", "_lp3"],
    },
    "evonav.search.refine": {
        "evonav.search.refine_config": ["RefineConfig", "config_from_group"],
    },
}
CASES = [(old, new, n if isinstance(n, tuple) else (n, n))
         for old, homes in MOVED.items() for new, names in homes.items() for n in names]


@pytest.mark.parametrize("old,new,names", CASES, ids=[f"{o}.{n[0]}" for o, _, n in CASES])
def test_old_import_path_is_the_new_object(old: str, new: str, names: tuple[str, str]) -> None:
    old_name, new_name = names
    assert getattr(importlib.import_module(old), old_name) is getattr(
        importlib.import_module(new), new_name)


@pytest.mark.parametrize("old", sorted(MOVED))
def test_public_names_still_importable(old: str) -> None:
    mod = importlib.import_module(old)
    for name in getattr(mod, "__all__", ()):
        assert hasattr(mod, name), name


def test_worker_boot_points_at_the_project_root() -> None:
    """The sandbox worker's boot line still adds the package root (worker_proc moved, same dir)."""
    from pathlib import Path

    from evonav.rewards import sandbox, worker_proc

    assert Path(worker_proc._PKG_ROOT, "evonav", "rewards", "_worker.py").is_file()
    assert sandbox._PKG_ROOT == worker_proc._PKG_ROOT


def test_worker_process_targets_resolve_by_module_path() -> None:
    """What a worker process or Ray unpickles by module path (the process target, the Ray
    entry, the task class) names its new home, and the forkserver preload list is unchanged."""
    import pickle

    from evonav.rl import isolated, local_pool, ray_backend, tasks, workers

    for obj, home in ((workers._child_main, isolated), (workers._ray_entry, ray_backend),
                      (workers.TrainTask, tasks)):
        assert obj.__module__ == home.__name__
        assert pickle.loads(pickle.dumps(obj)) is obj
    assert local_pool.FORKSERVER_PRELOAD == (
        "torch", "torch._dynamo", "stable_baselines3", "sb3_contrib", "evonav.rl.train",
        "evonav.rl.policies", "evonav.sim.env")


def test_world_read_side_is_the_readout_mixin() -> None:
    """``World`` keeps its read-side methods (from its base ``WorldReadout``) and stays the
    class the simulator package exports."""
    import evonav.sim
    from evonav.sim.world import World
    from evonav.sim.world_readout import WorldReadout

    assert evonav.sim.World is World and issubclass(World, WorldReadout)
    for name in ("done", "observe", "inst", "traj", "set_rewards", "episode_record"):
        assert getattr(World, name) is getattr(WorldReadout, name), name


def test_layer_moves_keep_old_paths() -> None:
    """The reward state (moved to ``sim.state``) and the Stage I frames (moved to ``data.frames``)
    are the same objects under their old import paths."""
    from evonav.data import frames
    from evonav.rewards import interface
    from evonav.search import score1
    from evonav.sim import state

    for name in ("make_inst", "make_traj", "INST_FIELDS", "TRAJ_DOC", "FIELD_NAMES", "Field"):
        assert getattr(interface, name) is getattr(state, name), name
    for name in ("ScenarioFrames", "frames_from_episodes"):
        assert getattr(score1, name) is getattr(frames, name), name
