"""One closed-loop experiment (DESIGN.md §11).

    python run.py                                   # PMOLOC on simulated actuator A
    python run.py actuator=B controller=pmoloc      # another actuator
    python run.py controller.sigma_c=0.2 reference.num_steps=5
    python run.py -m controller.error_gain=0.01,0.1,0.3      # a Hydra multirun
    python run.py smoke=true                        # a quick, shrunken run

Prints a per-iteration table and the summary; logs everything to MLflow (the embedded
``sqlite:///mlflow.db`` unless ``mlflow.tracking_uri`` or ``$MLFLOW_TRACKING_URI`` says
otherwise) and writes ``summary.json``, ``timeseries.csv`` and ``tracking.png`` to the Hydra
output directory.
"""

from __future__ import annotations

import signal
import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pmoloc.errors import ConfigError
from pmoloc.hydra_callbacks import parent_run_id
from pmoloc.runner import ConsoleTable, run_experiment


def _terminate(signum, frame) -> None:
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


def task_overrides() -> str:
    """The job's task overrides joined by spaces, without ``mlflow.*``/``hydra.*`` keys.

    Tagged on every run as ``pmoloc.overrides``: :mod:`pmoloc.aggregate` groups runs by it.
    """
    keep = []
    for override in HydraConfig.get().overrides.task:
        key = override.lstrip("~+").split("=", 1)[0]
        if key.replace("/", ".").split(".")[0] not in ("mlflow", "hydra"):
            keep.append(override)
    return " ".join(keep)[:5000]


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float:
    # SIGTERM ends a run like Ctrl-C: the plant vents and closes, every sample recorded so
    # far is kept, and the MLflow run is marked KILLED.
    signal.signal(signal.SIGTERM, _terminate)
    try:
        config = OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as exc:
        print(f"config error: {str(exc).splitlines()[0]}", file=sys.stderr)
        sys.exit(2)
    try:
        outcome = run_experiment(
            config,
            output_dir=HydraConfig.get().runtime.output_dir,
            callbacks=[ConsoleTable()],
            parent_run_id=(parent := parent_run_id()),
            run_name=HydraConfig.get().job.override_dirname if parent else None,
            tags={"pmoloc.overrides": task_overrides()},
        )
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        sys.exit(2)
    outcome.print_summary()
    if outcome.result.status != "FINISHED":
        print(f"run {outcome.result.status}: {outcome.result.reason}", file=sys.stderr)
        sys.exit(130 if outcome.result.status == "KILLED" else 1)
    return outcome.result.metrics.mean_tracking_error


if __name__ == "__main__":
    main()
