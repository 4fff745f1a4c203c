"""The machine description recorded beside results and trial pools."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pushcell_common.machine import machine_description


def test_the_machine_description_names_the_simd_paths_numpy_takes(monkeypatch):
    """It records the SIMD paths numpy dispatches to, which decide the results' last bits:
    disabling the highest one (NPY_DISABLE_CPU_FEATURES, read at numpy's import) removes it."""
    here = machine_description()
    assert here["cpus"] >= 1 and here["platform"]
    simd = here["numpy_simd_dispatch"]
    assert isinstance(simd, list) and all(isinstance(name, str) for name in simd)
    if not simd:
        pytest.skip("numpy dispatches to no SIMD path beyond its baseline on this CPU")
    highest = simd[-1]
    code = "import json; from pushcell_common.machine import machine_description as m; print(json.dumps(m()))"
    monkeypatch.setenv("NPY_DISABLE_CPU_FEATURES", highest)
    there = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert there["npy_disable_cpu_features"] == highest
    assert highest not in there["numpy_simd_dispatch"] and set(there["numpy_simd_dispatch"]) < set(simd)
