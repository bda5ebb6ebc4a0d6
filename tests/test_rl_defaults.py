"""One evaluation batch-size default, readable without torch."""

from __future__ import annotations

import inspect
import subprocess
import sys


def test_every_config_uses_the_one_eval_batch_size_default() -> None:
    from evonav.rl.defaults import EVAL_BATCH_SIZE
    from evonav.rl.evaluate import DEFAULT_BATCH_SIZE, evaluate_model
    from evonav.rl.monitor import make_eval_callback
    from evonav.rl.protocol_plan import ProtocolConfig, config_from_params
    from evonav.search.refine import RefineConfig, config_from_group
    from evonav.search.reward_design import TrainingConfig, training_config

    assert DEFAULT_BATCH_SIZE == EVAL_BATCH_SIZE
    for fn in (evaluate_model, make_eval_callback):
        assert inspect.signature(fn).parameters["batch_size"].default == EVAL_BATCH_SIZE
    for cls in (ProtocolConfig, RefineConfig, TrainingConfig):
        assert cls.__dataclass_fields__["eval_batch_size"].default == EVAL_BATCH_SIZE
    from evonav.params import load_preset
    p = load_preset("smoke")
    p["eval"] = {k: v for k, v in (p.get("eval") or {}).items() if k != "batch_size"}
    assert config_from_params(p).eval_batch_size == EVAL_BATCH_SIZE
    assert config_from_group(p, "stage2", algo="a2c_proxy", policy="proxy_a2c",
                             horizon_steps=None).eval_batch_size == EVAL_BATCH_SIZE
    assert training_config(p, "eureka", "random").eval_batch_size == EVAL_BATCH_SIZE


def test_the_search_configs_import_without_torch() -> None:
    code = ("import sys, evonav.search.refine, evonav.search.reward_design, "
            "evonav.rl.protocol_plan, evonav.rl.defaults; "
            "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
