"""Stage ``system``: record the machine and software stack every other artifact was made on."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

from evonav.kernels import kernel_info
from evonav.runrecord import host_info, package_versions, start_run, write_json


def _cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _mem_total_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                return round(int(line.split()[1]) / 1024**2, 2)
    except OSError:
        pass
    return None


def collect_system_info() -> dict[str, Any]:
    """Host, CPU, memory, accelerator and package versions as a JSON-able dict."""
    import numpy as np
    import torch

    info: dict[str, Any] = {
        "host": host_info(),
        "cpu_model": _cpu_model(),
        "mem_total_gib": _mem_total_gib(),
        "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "torch": {
            "version": torch.__version__,
            "cuda_available": bool(torch.cuda.is_available()),
            "cuda_devices": [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())],
            "num_threads": torch.get_num_threads(),
        },
        "numpy_blas": None,
        "compute": kernel_info(import_torch=True),
        "packages": package_versions(),
    }
    try:
        from threadpoolctl import threadpool_info

        info["numpy_blas"] = [
            {k: d.get(k) for k in ("internal_api", "version", "num_threads", "architecture")}
            for d in threadpool_info()
        ]
    except ImportError:
        info["numpy_blas"] = str(np.show_config)  # pragma: no cover
    return info


def run(params: dict[str, Any], outdir: str | os.PathLike) -> dict[str, Any]:
    """Write ``system.json`` (and ``run.json``) into ``outdir``; return the info dict."""
    with start_run(outdir, stage="system", params=params) as r:
        info = collect_system_info()
        write_json(r.path("system.json"), info)
        r.log("cpu=%s torch=%s", info["cpu_model"], info["torch"]["version"])
    return info
