"""Which float kernels this process computes with: the facts that decide whether two runs can be
bit-identical (``docs/fidelity.md`` "What reproduces where").

Two runs of the same code and packages give bit-identical floats only when torch dispatches to the
same kernels: the same torch build, the same CPU capability (``ATEN_CPU_CAPABILITY``, AVX2 /
AVX512 / ...), the same BLAS (MKL) and oneDNN code paths, which depend on the CPU's instruction
sets (AVX-512, AMX) and vendor. :func:`kernel_info` lists them (``run.json`` records it as
``compute``); :func:`kernel_key` is the short string test pins are keyed by.

Nothing here imports torch unless asked to (``import_torch=True``): a stage that never imported
torch ran no torch kernel, and its record says so.
"""

from __future__ import annotations

import os
import platform
import re
import sys
from functools import lru_cache
from typing import Any

#: Environment switches that change which kernels run (recorded when set).
KERNEL_ENV = ("ATEN_CPU_CAPABILITY", "MKL_ENABLE_INSTRUCTIONS", "MKL_CBWR", "ONEDNN_MAX_CPU_ISA",
              "DNNL_MAX_CPU_ISA", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

#: CPU flags (``/proc/cpuinfo``) that select BLAS / oneDNN code paths.
_FLAGS = ("avx2", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile", "amx_bf16")


@lru_cache(maxsize=1)
def cpu_info() -> dict[str, Any]:
    """Vendor, model name and the kernel-relevant flags of the first CPU (Linux
    ``/proc/cpuinfo``; elsewhere only ``platform.processor()``)."""
    out: dict[str, Any] = {"vendor": None, "model": platform.processor() or None, "flags": []}
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            text = f.read(1 << 20)
    except OSError:
        return out
    first = text.split("\n\n", 1)[0]
    fields = dict((k.strip(), v.strip()) for k, _, v in
                  (line.partition(":") for line in first.splitlines()) if k.strip())
    flags = set(fields.get("flags", "").split())
    out.update(vendor=fields.get("vendor_id"), model=fields.get("model name"),
               flags=[f for f in _FLAGS if f in flags])
    return out


def _torch_info(th: Any) -> dict[str, Any]:
    cfg = th.__config__.show()
    mkl = re.search(r"Math Kernel Library Version ([\w.\-]+)", cfg)
    dnn = re.search(r"MKL-DNN (v[\w.\-]+)", cfg)
    blas = re.search(r"BLAS_INFO=(\w+)", cfg)
    return {"torch": th.__version__, "cpu_capability": th.backends.cpu.get_cpu_capability(),
            "blas": blas.group(1) if blas else None, "mkl": mkl.group(1) if mkl else None,
            "onednn": dnn.group(1) if dnn else None, "torch_threads": th.get_num_threads()}


def kernel_info(import_torch: bool = False) -> dict[str, Any]:
    """The kernel-relevant facts of this process: CPU vendor / model / flags, and, when torch is
    imported (or ``import_torch``), its version, CPU capability, BLAS, MKL and oneDNN versions
    and thread count; plus every :data:`KERNEL_ENV` switch that is set."""
    info: dict[str, Any] = {"machine": platform.machine(), "cpu": cpu_info()}
    if import_torch or "torch" in sys.modules:
        import torch

        info.update(_torch_info(torch))
    else:
        info["torch"] = "not imported by this process"
    info["env"] = {k: os.environ[k] for k in KERNEL_ENV if k in os.environ}
    return info


def kernel_key() -> str:
    """A short key of what decides float bits, e.g.
    ``torch=2.13.0+cpu;cap=AVX2;vendor=AuthenticAMD;isa=avx2``: equal keys are needed (not
    sufficient) for bit-identical floats between two machines. Imports torch."""
    info = kernel_info(import_torch=True)
    isa = "+".join(info["cpu"]["flags"]) or "none"
    env = "".join(f";{k}={v}" for k, v in sorted(info["env"].items()) if "THREADS" not in k)
    return (f"torch={info['torch']};cap={info['cpu_capability']};"
            f"vendor={info['cpu']['vendor']};isa={isa}{env}")


__all__ = ["KERNEL_ENV", "cpu_info", "kernel_info", "kernel_key"]
