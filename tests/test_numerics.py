"""Process-wide numerics: importing ``pmoloc`` changes nothing process-wide (torch's default
dtype, torch's and the BLAS's thread counts), and :func:`pmoloc.numerics.configure`, which
:func:`pmoloc.runner.run_experiment` calls, sets the thread counts from
``PMOLOC_TORCH_THREADS`` (a bad value is one ConfigError naming it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pmoloc import numerics
from pmoloc.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]

#: the state a fresh interpreter reports: torch's default dtype and thread count, and the
#: thread count of every BLAS threadpoolctl finds (by library file). numpy's, scipy's and
#: torch's BLAS are loaded first: a library loaded later starts at its own default, whoever
#: imports it, which is not what is tested here
STATE = """
import json, torch
import numpy, scipy.linalg
from threadpoolctl import threadpool_info
def state():
    return {"dtype": str(torch.get_default_dtype()), "torch": torch.get_num_threads(),
            "blas": {p["filepath"]: p["num_threads"] for p in threadpool_info()
                     if p["user_api"] == "blas"}}
"""

#: sets every count to 3, a value no pmoloc default gives (its default is 1 thread), so that a
#: module that set them on import would show whatever the machine's core count
PRESET = """
from threadpoolctl import threadpool_limits
torch.set_num_threads(3)
threadpool_limits(3, user_api="blas")
"""


def python(code: str, **env: str) -> dict:
    """Run ``code`` in a fresh interpreter (this worktree first on the path); its last line of
    output, parsed as JSON."""
    environ = {k: v for k, v in os.environ.items() if k != numerics.THREADS_ENV}
    environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), environ.get("PYTHONPATH", "")])
    environ.update(env)
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=environ,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.process
def test_importing_every_pmoloc_module_changes_no_process_wide_numerics() -> None:
    code = (
        STATE
        + PRESET
        + """
import importlib, pkgutil, warnings
import pmoloc
before = state()
names = [
    m.name
    for m in pkgutil.walk_packages(pmoloc.__path__, "pmoloc.")
    if not m.name.endswith(".__main__")  # a command: importing it runs it
]
with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)  # the old paths' stubs
    for name in names:
        importlib.import_module(name)
print(json.dumps({"before": before, "after": state(), "modules": names}))
"""
    )
    out = python(code)
    assert out["before"] == {"dtype": "torch.float32", "torch": 3, "blas": out["before"]["blas"]}
    assert out["before"]["blas"] and set(out["before"]["blas"].values()) == {3}
    assert out["after"] == out["before"]
    # the walk reached every layer, the models and the hardware plant among them
    for name in (
        "pmoloc.loop",
        "pmoloc.models.gp",
        "pmoloc.models.scores",
        "pmoloc.plants.hardware",
        "pmoloc.tracking.tracker",
        "pmoloc.runner",
    ):
        assert name in out["modules"], name


@pytest.mark.process
@pytest.mark.parametrize(("env", "threads"), [({}, 1), ({numerics.THREADS_ENV: "2"}, 2)])
def test_configure_sets_torch_and_blas_threads(env: dict[str, str], threads: int) -> None:
    code = (
        STATE
        + PRESET
        + """
from pmoloc import numerics
n = numerics.configure()
print(json.dumps({"n": n, **state()}))
"""
    )
    out = python(code, **env)
    assert out["n"] == threads and out["torch"] == threads
    assert out["blas"] and set(out["blas"].values()) == {threads}
    assert out["dtype"] == "torch.float32"  # the GP is float64 by its own tensors


@pytest.mark.process
def test_run_experiment_sets_the_run_threads(tmp_path: Path) -> None:
    code = (
        STATE
        + PRESET
        + f"""
from experiments.runner import compose_run
from pmoloc.runner import run_experiment
uri = "sqlite:///{tmp_path / "mlflow.db"}"
cfg = compose_run(["smoke=true", "controller=ilmpc", "mlflow.tracking_uri=" + uri])
outcome = run_experiment(cfg, {str(tmp_path / "out")!r}, figures=False)
print(json.dumps({{"status": outcome.result.status, **state()}}))
"""
    )
    out = python(code, **{numerics.THREADS_ENV: "2"})
    assert out["status"] == "FINISHED"
    assert out["torch"] == 2 and set(out["blas"].values()) == {2}


@pytest.mark.parametrize("bad", ["two", "0", "-1", "1.5", ""])
def test_a_bad_thread_count_is_a_config_error_naming_the_variable(
    bad: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(numerics.THREADS_ENV, bad)
    with pytest.raises(ConfigError) as excinfo:
        numerics.configure()
    assert excinfo.value.key == "PMOLOC_TORCH_THREADS"
    assert repr(bad.strip()) in excinfo.value.message


def test_run_experiment_refuses_a_bad_thread_count_before_it_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from experiments.runner import compose_run
    from pmoloc.runner import run_experiment

    monkeypatch.setenv(numerics.THREADS_ENV, "many")
    cfg = compose_run(["smoke=true", "controller=ilmpc"])
    with pytest.raises(ConfigError) as excinfo:
        run_experiment(cfg, tmp_path / "out")
    assert excinfo.value.key == "PMOLOC_TORCH_THREADS"
    assert not (tmp_path / "out").exists()  # refused before anything is written
