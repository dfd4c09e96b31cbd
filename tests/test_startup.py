"""A fast start and the command line's help and launchers (no timing assertions here: the
timings are ``scripts/bench_startup.py``'s).

* importing the library loads no heavy module it does not need: ``import pmoloc.runner``
  loads neither torch's compiler stack (``torch._dynamo``) nor MLflow nor PILCO nor Hydra, a
  PMOLOC experiment does not load PILCO (controllers are imported from their ``_target_``);
* ``python run.py --help`` prints the project's help: the config groups with their options,
  the main keys with one line each, examples;
* ``hydra/launcher=joblib`` runs one job per core and prefixes a job's console lines with
  ``[job N]``.
"""

from __future__ import annotations

import importlib.util
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from shared import run_in_process

ROOT = Path(__file__).resolve().parents[1]


def python(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    env = {
        k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "HYDRA_FULL_ERROR")
    }
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )


def loaded_after(code: str) -> set[str]:
    """The modules in ``sys.modules`` after running ``code`` in a fresh interpreter."""
    proc = python("-c", f"{code}\nimport json, sys; print(json.dumps(sorted(sys.modules)))")
    assert proc.returncode == 0, proc.stderr
    return set(json.loads(proc.stdout.strip().splitlines()[-1]))


# ---------------------------------------------------------------- lazy imports
@pytest.mark.process
@pytest.mark.parametrize(
    ("module", "absent"),
    [
        (
            "pmoloc.runner",
            ["torch._dynamo", "mlflow", "pmoloc.controllers.pilco.controller", "hydra"],
        ),
        (
            "pmoloc.config.build",
            ["torch", "mlflow", "pmoloc.controllers.pilco.controller", "hydra"],
        ),
        ("pmoloc.tracking.tracker", ["mlflow", "torch"]),
    ],
)
def test_importing_the_library_loads_no_heavy_module(module: str, absent: list[str]) -> None:
    loaded = loaded_after(f"import {module}")
    assert module in loaded
    assert not loaded & set(absent), sorted(loaded & set(absent))


@pytest.mark.process
def test_a_pmoloc_experiment_does_not_load_pilco() -> None:
    code = (
        "from hydra import compose, initialize_config_dir\n"
        "from omegaconf import OmegaConf\n"
        "from pmoloc.config.build import build_experiment\n"
        f"with initialize_config_dir(config_dir={str(ROOT / 'conf')!r}, version_base='1.3'):\n"
        "    cfg = compose(config_name='config', overrides=['controller=ilmpc'])\n"
        "exp = build_experiment(OmegaConf.to_container(cfg, resolve=True))\n"
        "assert exp.controller.name == 'ilmpc'\n"
    )
    loaded = loaded_after(code)
    assert "pmoloc.controllers.ilmpc" in loaded
    assert not loaded & {"pmoloc.controllers.pilco.controller", "pmoloc.models.moments", "mlflow"}


@pytest.mark.process
def test_learning_a_gp_model_does_not_load_torchs_compiler_stack() -> None:
    """The GP's hyperparameters are fitted with SciPy (a torch optimiser imports
    ``torch._dynamo`` on first use, ~1.1 s)."""
    code = (
        "import numpy as np\n"
        "from pmoloc.models.gp import GPDynamicsModel\n"
        "rng = np.random.default_rng(0)\n"
        "X, U = rng.uniform(0, 100, (40, 2)), rng.uniform(0, 100, (40, 1))\n"
        "model = GPDynamicsModel.for_actuator(0, 100, 0, 100)\n"
        "model.fit(X, U, 0.9 * X + 0.1 * U)\n"
        "assert np.isfinite(model.last_nll)\n"
    )
    loaded = loaded_after(code)
    assert "scipy.optimize" in loaded and "torch._dynamo" not in loaded


# ---------------------------------------------------------------- --help
def test_help_prints_the_groups_the_main_keys_and_examples(tmp_path: Path) -> None:
    proc = run_in_process(tmp_path, "--help").proc  # run.py's entry function, in this process
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "Powered by Hydra" not in out  # the project's help, not Hydra's default
    for group, option in [
        ("actuator", "A"),
        ("controller", "pmoloc"),
        ("plant", "sim"),
        ("reference", "random_steps"),
        ("sweep", "sigma_c"),
        ("hydra/launcher", "joblib"),
    ]:
        line = next((ln for ln in out.splitlines() if ln.startswith(f"{group}: ")), "")
        assert re.search(rf"\b{option}\b", line), (group, out)
    for key in [
        "seed",
        "smoke",
        "controller.sigma_c",
        "controller.error_gain",
        "controller.num_candidates",
        "loop.num_init_samples",
        "reference.values",
        "plant.dt",
        "mlflow.tracking_uri",
    ]:  # a key, then its description on the same line
        assert re.search(rf"^{re.escape(key)}\s{{2,}}\w", out, re.MULTILINE), (key, out)
    assert "python run.py -m sweep=sigma_c hydra/launcher=joblib" in out
    assert "Traceback" not in proc.stderr


# ---------------------------------------------------------------- launchers
def load_run_py():
    spec = importlib.util.spec_from_file_location("pmoloc_run_py", ROOT / "run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_prefixed_stream_prefixes_every_line_once() -> None:
    run = load_run_py()
    buf = io.StringIO()
    out = run.Prefixed(buf, "[job 3] ")
    print("iter  ref", file=out)
    print("   0", end="", file=out)
    print(" 82.8", file=out)
    out.write("a\nb\n\nc")
    out.flush()  # the line not ended yet
    assert (
        buf.getvalue()
        == "[job 3] iter  ref\n[job 3]    0 82.8\n[job 3] a\n[job 3] b\n[job 3] \n[job 3] c"
    )
    assert run.cores() >= 1


def test_two_jobs_on_one_unbuffered_pipe_never_split_a_line() -> None:
    """``print`` writes a line's text and its end apart; another job's line between them
    must not land inside it (the jobs of a joblib multirun share one pipe)."""
    run = load_run_py()
    pipe = io.StringIO()  # unbuffered: every write reaches the pipe as it comes
    one, two = run.Prefixed(pipe, "[job 0] "), run.Prefixed(pipe, "[job 1] ")
    one.write("   1      25.0")
    two.write("   2      74.7\n")
    one.write("\n")
    assert pipe.getvalue() == "[job 1]    2      74.7\n[job 0]    1      25.0\n"


def test_joblib_runs_one_job_per_core_and_prefixes_each_jobs_lines(joblib_multirun) -> None:
    """The session's joblib multirun (``conftest.py``: 6 smoke jobs, no ``n_jobs`` given)."""
    proc = joblib_multirun.proc
    both = proc.stdout + proc.stderr
    assert proc.returncode == 0, both
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert f"Joblib.Parallel(n_jobs={cores}," in both
    assert "schema" not in both  # no "automatically schema-matched" deprecation warning
    lines = proc.stdout.splitlines()
    for job in (0, 1):
        mine = [ln for ln in lines if ln.startswith(f"[job {job}] ")]
        assert any("iter" in ln and "error (deg)" in ln for ln in mine), both  # the table's head
        rows = [ln.split()[2] for ln in mine if re.match(rf"\[job {job}\] +\d+ ", ln)]
        assert rows == ["0", "1", "2"], both  # smoke: 3 iterations, every row prefixed
        assert any("mean tracking error" in ln for ln in mine), both
    table = re.compile(r"^ +\d+ +\d+\.\d ")  # an iteration row without a prefix
    assert not [ln for ln in lines if table.match(ln)], both
