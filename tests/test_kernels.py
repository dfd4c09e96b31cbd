"""The numeric tests again on other CPU kernels, as another machine would run them: numpy's
and scipy's OpenBLAS forced to another core type (``OPENBLAS_CORETYPE``), torch's MKL and
ATen vector kernels to a narrower instruction set (``MKL_ENABLE_INSTRUCTIONS``,
``ATEN_CPU_CAPABILITY``). Their tolerances come from error analyses, so no kernel may fail
them. Each run checks first that the kernel it asked for is the one in use (threadpoolctl,
torch), and is skipped where this CPU cannot run it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NUMERICS = [
    "tests/test_gp.py",
    "tests/test_pilco.py",
    "tests/test_pilco_reference.py",
    "tests/test_fitc.py",
    "tests/test_decision.py",
    "tests/test_narx.py",
    "tests/test_costs.py",
    "tests/test_mpc.py",
    "tests/test_pmoloc.py",
]
# OpenBLAS core type -> (the CPU flags it needs, OpenBLAS's name for it, MKL's and ATen's
# matching instruction sets)
KERNELS = {
    "Haswell": ({"avx2", "fma"}, "Haswell", "AVX2", "avx2"),
    "Sandybridge": ({"avx"}, "Sandybridge", "AVX", "default"),
}
PROBE = (
    "import json, threadpoolctl, numpy, scipy.linalg, torch; print(json.dumps(["
    "sorted({i['architecture'] for i in threadpoolctl.threadpool_info() "
    "if i['internal_api'] == 'openblas'}), torch.backends.cpu.get_cpu_capability()]))"
)


def cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    return set(line.partition(":")[2].split())


@pytest.mark.slow
# each kernel's re-run is a batch of its own for `make test`'s workers (tests/conftest.py): the
# two run side by side instead of one after the other on one worker
@pytest.mark.parametrize(
    "kernel",
    [pytest.param(k, marks=pytest.mark.xdist_group(f"kernel-{k}")) for k in sorted(KERNELS)],
)
@pytest.mark.process
def test_numeric_tests_pass_on_another_kernel(kernel: str) -> None:
    needs, openblas_name, mkl, aten = KERNELS[kernel]
    if not needs <= cpu_flags():
        pytest.skip(f"this CPU lacks {sorted(needs - cpu_flags())} for {kernel}")
    env = {
        **os.environ,
        "OPENBLAS_CORETYPE": kernel,
        "MKL_ENABLE_INSTRUCTIONS": mkl,
        "ATEN_CPU_CAPABILITY": aten,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    probe = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    archs, capability = json.loads(probe.stdout)
    assert archs == [openblas_name], archs
    assert capability.lower() == aten, capability
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-m",
            "not slow",
            "-p",
            "no:cacheprovider",
            *NUMERICS,
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
