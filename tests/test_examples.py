"""The examples of ``examples/`` and the README's "Adding a controller", done as written.

* The README's recipe: its ``my_controllers.py`` and ``my_conf/controller/mine.yaml`` written
  where it says, in a temporary copy of the project, and its command run there (a config folder
  outside the library, given to Hydra with ``--config-dir``; no file under ``pmoloc/`` or
  ``conf/`` changes);
* ``examples/custom_controller/`` holds the same two files, and the README's command for it
  runs them as they are;
* ``examples/sb3_ppo.py`` trains a PPO agent on ``pmoloc/SoftActuator-v0`` (a small budget) and
  prints the evaluation's tracking errors; the same seed gives the same numbers, at one torch
  thread.

Every run logs to a temporary MLflow store and output directory.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import mlflow
import numpy as np
import pytest
from shared import copy_project, new_store

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "custom_controller"
pytestmark = pytest.mark.slow


def readme_section(title: str) -> str:
    readme = (ROOT / "README.md").read_text()
    assert f"\n## {title}\n" in readme, title
    return readme.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def blocks(section: str, lang: str) -> list[str]:
    """The fenced code blocks of ``lang`` in ``section``, their text as written."""
    return re.findall(rf"```{lang}\n(.*?)```", section, re.DOTALL)


def commands(section: str, start: str) -> list[str]:
    """The command lines of the section's bash blocks that start with ``start`` (comments cut)."""
    lines = [
        line.split("  #")[0].strip() for b in blocks(section, "bash") for line in b.splitlines()
    ]
    return [line for line in lines if line.startswith(start)]


def run_readme_command(copy: Path, line: str, tmp: Path) -> subprocess.CompletedProcess[str]:
    """``line`` as a shell would run it in ``copy`` (``VAR=value`` prefixes into the
    environment, ``python`` this interpreter), with a temporary MLflow store and output dir."""
    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "PYTHONPATH")}
    args = shlex.split(line)
    while "=" in args[0] and not args[0].startswith("python"):
        key, value = args.pop(0).split("=", 1)
        env[key] = value
    assert args[0] == "python", line
    extra = [
        "smoke=true",
        # a fresh store (a copy of the session's, as MLflow creates one for a run in ``copy``)
        f"mlflow.tracking_uri={new_store(tmp / 'm.db', cwd=copy)}",
        f"hydra.run.dir={tmp / 'out'}",
    ]
    proc = subprocess.run(
        [sys.executable, *args[1:], *extra],
        cwd=copy,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, (
        f"{line}: exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    )
    return proc


def the_finished_run(tmp: Path):
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp / 'm.db'}")
    ids = [e.experiment_id for e in client.search_experiments()]
    (run,) = [r for r in client.search_runs(ids) if r.info.status == "FINISHED"]
    return run


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


# ---------------------------------------------------------------- a controller of your own
def test_the_example_holds_the_readmes_two_files() -> None:
    section = readme_section("Adding a controller")
    (module,) = blocks(section, "python")
    (config,) = blocks(section, "yaml")
    assert (EXAMPLE / "my_controllers.py").read_text() == module
    assert (EXAMPLE / "my_conf" / "controller" / "mine.yaml").read_text() == config


@pytest.mark.process
def test_the_readmes_recipe_runs_with_a_config_folder_outside_the_library(tmp_path: Path) -> None:
    copy = copy_project(tmp_path / "project")
    section = readme_section("Adding a controller")
    (module,) = blocks(section, "python")
    (config,) = blocks(section, "yaml")
    (copy / "my_controllers.py").write_text(module)  # "beside run.py"
    (copy / "my_conf" / "controller").mkdir(parents=True)
    (copy / "my_conf" / "controller" / "mine.yaml").write_text(config)
    library = {d: snapshot(copy / d) for d in ("pmoloc", "conf")}

    lines = commands(section, "python run.py")
    assert any("--config-dir my_conf" in line for line in lines), lines
    for n, line in enumerate(lines):
        if "-m" in line.split():
            continue  # the multirun is the same build, over seeds
        out = tmp_path / f"run{n}"
        proc = run_readme_command(copy, line, out)
        assert "mean tracking error" in proc.stdout
        run = the_finished_run(out)
        assert run.data.tags["controller"] == "mine"
        assert run.data.params["controller._target_"] == "my_controllers.Mine"
        assert run.data.params["controller.gain"] == "0.5"
    assert {d: snapshot(copy / d) for d in ("pmoloc", "conf")} == library  # nothing edited


@pytest.mark.process
def test_the_readmes_command_for_the_example_runs_it_as_it_is(tmp_path: Path) -> None:
    copy = copy_project(tmp_path / "project")
    (line,) = commands(
        readme_section("Adding a controller"), "PYTHONPATH=examples/custom_controller"
    )
    proc = run_readme_command(copy, line, tmp_path)
    assert "mean tracking error" in proc.stdout
    run = the_finished_run(tmp_path)
    assert run.data.tags["controller"] == "mine"
    assert float(run.data.metrics["mean_tracking_error"]) < 30.0  # it does track


# ---------------------------------------------------------------- Stable-Baselines3
SB3_TIMESTEPS = 512  # one PPO rollout and its update: training and scoring, exercised


@pytest.mark.process
def test_the_ppo_example_trains_scores_and_repeats_itself(tmp_path: Path) -> None:
    import torch

    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "sb3_ppo.py"), "--timesteps", str(SB3_TIMESTEPS)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    per_iteration = re.search(r"per iteration \(deg\): (.*)", proc.stdout).group(1).split()
    errors = np.array([float(e) for e in per_iteration])
    assert errors.size == 10 and np.all(np.isfinite(errors)) and np.all(errors >= 0)
    mean = float(
        re.search(r"mean tracking error ([\d.]+) deg over 10 iterations", proc.stdout).group(1)
    )
    assert mean == pytest.approx(errors.mean(), abs=0.01)  # printed to 2 decimals

    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import sb3_ppo
    finally:
        sys.path.remove(str(ROOT / "examples"))
    torch.set_num_threads(2)  # the session runs on one: the example must set it itself
    again = sb3_ppo.train_and_evaluate(SB3_TIMESTEPS)
    np.testing.assert_allclose(again, errors, atol=0.005)  # the same run, printed to 2 decimals
    assert torch.get_num_threads() == 1
