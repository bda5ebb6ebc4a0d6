"""bf16 autocast of the policy's attention extractor in training (the ``bf16`` option of the
stage2 / stage3 params; off by default).

With it on, every :class:`~evonav.rl.extractor.CrowdAttnExtractor` of the policy runs its forward
under ``torch.autocast(device_type, dtype=torch.bfloat16)``, in the rollout and in the PPO / A2C
update alike (both call the extractor), and hands float32 features to the rest of the policy.
What stays float32: the parameters and their gradients, the optimizer state (Adam / RMSprop),
the actor / critic MLPs and the Gaussian head (log-std included), the GRU core, the losses and
the advantages. Inside the extractor autocast runs the linear layers and the matmuls in bf16
(torch's CPU and CUDA autocast lists); the fast path keeps the attention softmaxes and the
robot-human score in float32 (see ``CrowdAttnExtractor.forward_fast``).

The dtype is a plain attribute of the extractor module (``autocast_dtype``), not a parameter or a
constructor argument, so a saved model is the float32 model as before and loads as before; the
training result records ``extra["precision"]``. Evaluation runs in float32
(:func:`full_precision`, used by :class:`evonav.rl.evaluate.SB3RobotPolicy`, also on a model that
is still training in bf16: the in-training evaluation curve).

DS-RNN (``recurrence="srnn"``) has no attention extractor (its work is in the recurrent core):
bf16 does not apply there, such a training runs in float32 and records so
(:func:`bf16_applies`; run keys only change where it applies).
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Iterator

#: ``extra["precision"]`` values of a training.
FP32, BF16 = "fp32", "bf16-autocast"


def bf16_applies(policy_cfg: Any) -> bool:
    """Whether bf16 autocast changes a training of this policy (:class:`PolicyConfig` or preset
    name): every policy with the attention extractor; not DS-RNN."""
    from evonav.rl.policies import get_policy_config

    return get_policy_config(policy_cfg).recurrence != "srnn"


def autocast_modules(policy: Any) -> list[Any]:
    """The modules of ``policy`` (an SB3 policy or any ``nn.Module``) that can run under
    autocast (those with an ``autocast_dtype`` attribute: the attention extractors)."""
    return [m for m in policy.modules() if hasattr(m, "autocast_dtype")]


def set_bf16(policy: Any, on: bool) -> int:
    """Turn bf16 autocast of the policy's attention extractors on or off; returns how many
    modules were set (0: nothing to autocast, e.g. DS-RNN)."""
    import torch as th

    mods = autocast_modules(policy)
    for m in mods:
        m.autocast_dtype = th.bfloat16 if on else None
    return len(mods)


def precision_of(policy: Any) -> str:
    """:data:`BF16` if any extractor of ``policy`` autocasts, else :data:`FP32`."""
    return BF16 if any(m.autocast_dtype is not None for m in autocast_modules(policy)) else FP32


@contextmanager
def full_precision(policy: Any) -> Iterator[None]:
    """Run ``policy`` in float32 inside the block (autocast off), then restore each module's
    setting (also on an exception). ``policy``: a module, or the list :func:`autocast_modules`
    gave for it (saves the walk over the modules on every call)."""
    found = policy if isinstance(policy, list) else autocast_modules(policy)
    mods = [(m, m.autocast_dtype) for m in found]
    if not any(d is not None for _, d in mods):
        yield
        return
    for m, _ in mods:
        m.autocast_dtype = None
    try:
        yield
    finally:
        for m, d in mods:
            m.autocast_dtype = d


__all__ = ["FP32", "BF16", "bf16_applies", "autocast_modules", "set_bf16", "precision_of",
           "full_precision"]
