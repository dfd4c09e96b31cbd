"""Every figure runs in smoke mode into a temporary MLflow store; every sweep composes."""

from __future__ import annotations

from pathlib import Path

import mlflow
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from experiments.__main__ import main as experiments_main
from experiments.figures import FIGURES
from experiments.runner import CONF_DIR, run_figure
from pmoloc.build import build_experiment


@pytest.mark.parametrize("fid", list(FIGURES))
def test_figure_runs_in_smoke_mode_and_writes_figure_and_table(fid: str, tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    res = run_figure(FIGURES[fid], ["smoke=true", f"mlflow.tracking_uri={uri}"], tmp_path)
    fig = FIGURES[fid]
    assert set(res.rows) == {label for label, _ in fig.runs}
    for ext in ("png", "pdf"):
        assert (tmp_path / fid / f"{fid}.{ext}").stat().st_size > 1000
    table = (tmp_path / f"{fid}.md").read_text()
    assert all(label in table for label, _ in fig.runs) and "**Claim**" in table
    for paper in fig.paper.values():  # the paper's numbers stand beside ours
        assert all(
            f"(paper {v:.2f})" in table for k, v in paper.items() if k != "converged_iteration"
        )
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name(f"figure-{fid}")
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert len(parents) == 1 and len(children) == len(fig.runs)
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {parents[0].info.run_id}
    assert all(r.info.status == "FINISHED" for r in runs)
    artifacts = {a.path for a in client.list_artifacts(parents[0].info.run_id)}
    assert {f"{fid}.png", f"{fid}.pdf", f"{fid}.md"} <= artifacts
    assert parents[0].data.tags["claim_reproduced"] in ("True", "False")


def test_unknown_figure_id_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert experiments_main(["fig42"]) == 2
    assert "unknown figure id 'fig42'" in capsys.readouterr().err
    assert experiments_main(["list"]) == 0
    assert "fig9e" in capsys.readouterr().out


SWEEPS = sorted(p.stem for p in (CONF_DIR / "sweep").glob("*.yaml"))


@pytest.mark.parametrize("name", SWEEPS)
def test_every_sweep_composes_and_each_member_builds(name: str) -> None:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"sweep={name}"], return_hydra_config=True)
        params = cfg.hydra.sweeper.params
        assert params and cfg.mlflow.experiment == f"sweep-{name}"
        for key, values in params.items():
            for value in str(values).split(","):
                member = compose(
                    config_name="config", overrides=[f"sweep={name}", f"{key}={value}"]
                )
                build_experiment(OmegaConf.to_container(member, resolve=True))


@pytest.mark.parametrize("launcher", ["joblib", "slurm"])
def test_launcher_configs_compose(launcher: str) -> None:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            config_name="config",
            overrides=[f"hydra/launcher={launcher}", "sweep=fabrication"],
            return_hydra_config=True,
        )
    target = cfg.hydra.launcher._target_
    assert ("Joblib" if launcher == "joblib" else "SlurmLauncher") in target
