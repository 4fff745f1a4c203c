"""Where a computation ran, recorded next to its results (experiment runs, trial pools).

Results here are deterministic for a seed, but equal to the bit only between machines whose
numpy takes the same SIMD code paths: numpy picks them at run time from the CPU (its AVX-512
paths round differently from its AVX2 ones; results/README.md, notes), and
NPY_DISABLE_CPU_FEATURES, read when numpy is imported, switches some off.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path


def machine_description() -> dict:
    """Cores, platform, CPU model (Linux), the SIMD paths numpy dispatches to in this process
    (None if numpy's private module moved) and any NPY_DISABLE_CPU_FEATURES it was given."""
    cpu: dict[str, str] = {}  # the first processor's model name, family and model (Linux)
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = (part.strip() for part in line.partition(":"))
            if key in ("model name", "cpu family", "model"):
                cpu.setdefault(key, value)
            elif not key and cpu:
                break  # the end of the first processor's block
    except OSError:
        pass  # not Linux
    cpu_model = None
    if "model name" in cpu:
        cpu_model = cpu["model name"] + (
            f" (family {cpu['cpu family']}, model {cpu['model']})" if "cpu family" in cpu and "model" in cpu else ""
        )
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

        simd = [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]
    except ImportError:  # numpy's private module moved: record what is known
        simd = None
    return {
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "cpu_model": cpu_model,
        "numpy_simd_dispatch": simd,
        "npy_disable_cpu_features": os.environ.get("NPY_DISABLE_CPU_FEATURES"),
    }
