"""One closed-loop experiment (DESIGN.md §11).

    python run.py                                   # PMOLOC on simulated actuator A
    python run.py actuator=B controller=pmoloc      # another actuator
    python run.py controller.sigma_c=0.2 reference.num_steps=5
    python run.py -m controller.error_gain=0.01,0.1,0.3      # a Hydra multirun
    python run.py -m sweep=sigma_c hydra/launcher=joblib     # parallel, one job per core
    python run.py smoke=true                        # a quick, shrunken run
    python run.py --help                            # config groups, main keys, examples

Prints a per-iteration table and the summary; logs everything to MLflow (the embedded
``sqlite:///mlflow.db`` unless ``mlflow.tracking_uri`` or ``$MLFLOW_TRACKING_URI`` says
otherwise) and writes ``summary.json``, ``timeseries.csv`` and ``tracking.png`` to the Hydra
output directory. In a multirun every console line of a job starts with ``[job N] ``.

Controllers, plants and references are built from their config's ``_target_``
(:mod:`pmoloc.build`): a module beside this file (``my_controllers.py``) is importable as
``_target_: my_controllers.Mine``.
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import sys
from collections.abc import Iterator, Mapping
from typing import Any, TextIO

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pmoloc.errors import ConfigError
from pmoloc.hydra_callbacks import parent_run_id, sweep_child_name
from pmoloc.runner import ConsoleTable, run_experiment


def cores() -> int:
    """The CPU cores this process may run on (its affinity mask; ``os.cpu_count()`` elsewhere)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def register_resolvers() -> None:
    """``${pmoloc.cores:}``: :func:`cores`, for ``hydra.launcher.n_jobs``. Idempotent."""
    if not OmegaConf.has_resolver("pmoloc.cores"):
        OmegaConf.register_new_resolver("pmoloc.cores", cores)


def register_launchers() -> None:
    """``hydra/launcher=joblib``: Hydra's joblib launcher with one job per core.

    The plugin's own default is ``n_jobs: -1``; this replaces its ConfigStore node by the
    same dataclass with ``n_jobs: ${pmoloc.cores:}`` (a YAML file of the same name would be
    "automatically schema-matched" against the node, deprecated in Hydra 1.1 and a warning in
    every job). Hydra's plugin scan re-executes the plugin's config module, so the scan is run
    first (it is a singleton: Hydra reuses it). Without the plugin, nothing happens.
    """
    try:
        from hydra.core.config_store import ConfigStore
        from hydra.core.plugins import Plugins
        from hydra_plugins.hydra_joblib_launcher.config import JobLibLauncherConf
    except ImportError:
        return
    Plugins.instance()
    node = JobLibLauncherConf(n_jobs="${pmoloc.cores:}")  # type: ignore[arg-type]
    ConfigStore.instance().store(
        group="hydra/launcher", name="joblib", node=node, provider="pmoloc"
    )


class Prefixed:
    """A text stream that writes ``prefix`` at the start of every line, then to ``stream``.

    Args:
        stream: the stream written to (``sys.stdout``).
        prefix: the line prefix, e.g. ``"[job 3] "``.
    """

    def __init__(self, stream: TextIO, prefix: str) -> None:
        self.stream, self.prefix, self._line_start = stream, prefix, True

    def write(self, text: str) -> int:
        """Write ``text``, prefixing every line that starts in it; returns ``len(text)``."""
        out = []
        for piece in text.splitlines(keepends=True):
            if self._line_start:
                out.append(self.prefix)
            out.append(piece)
            self._line_start = piece.endswith(("\n", "\r"))
        self.stream.write("".join(out))
        return len(text)

    def __getattr__(self, name: str) -> Any:  # flush, isatty, encoding, fileno, ...
        if name.startswith("__") or name == "stream":
            raise AttributeError(name)
        return getattr(self.stream, name)


@contextlib.contextmanager
def job_console(prefix: str) -> Iterator[None]:
    """Prefix every line printed to stdout and stderr inside the block (nothing if empty)."""
    if not prefix:
        yield
        return
    out, err = Prefixed(sys.stdout, prefix), Prefixed(sys.stderr, prefix)
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):  # type: ignore[type-var]
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()


def job_prefix() -> str:
    """``"[job N] "`` in a multirun job (N = ``hydra.job.num``), else ``""``."""
    hc = HydraConfig.get()
    return f"[job {hc.job.num}] " if hc.mode == RunMode.MULTIRUN else ""


SQL_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")  #: MLflow stores behind SQLAlchemy


def preload(config: Mapping[str, Any]) -> None:
    """Import what the run will use with the cyclic garbage collector paused, once a process.

    The controller's, plant's and reference's modules (their ``_target_``), MLflow (with its
    SQL store for a database URI) and matplotlib: torch, gpytorch and MLflow allocate some
    600,000 long-lived objects on import, which the collector would traverse again and again
    (~2 s of a 7 s smoke run). They are then frozen (``gc.freeze``: never traversed again;
    the few MB of import-time garbage among them stay). An import that fails is left to
    :func:`pmoloc.build.build_experiment`, which reports it naming the key.
    """
    if gc.get_freeze_count():  # done in this process (a multirun's later jobs, a joblib worker)
        return
    gc.disable()
    try:
        from pmoloc.build import preload_target
        from pmoloc.tracking import default_tracking_uri

        for key in ("controller", "plant", "reference"):
            section = config.get(key)
            if isinstance(section, Mapping):
                with contextlib.suppress(Exception):
                    preload_target(section.get("_target_"), f"{key}._target_")
        uri = (config.get("mlflow") or {}).get("tracking_uri") or default_tracking_uri()
        with contextlib.suppress(ImportError):
            import mlflow  # noqa: F401

            if str(uri).split(":", 1)[0].split("+", 1)[0] in SQL_SCHEMES:
                import mlflow.store.tracking.sqlalchemy_store  # noqa: F401
        import pmoloc.plots  # noqa: F401  matplotlib
    finally:
        gc.freeze()
        gc.enable()


def _terminate(signum: int, frame: Any) -> None:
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


register_resolvers()
register_launchers()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float:
    """Run one experiment from the composed config; exit 2 on a config error, 1 on a failure."""
    register_resolvers()  # again: a joblib worker runs this function, not the module
    # SIGTERM ends a run like Ctrl-C: the plant vents and closes, every sample recorded so
    # far is kept, and the MLflow run is marked KILLED.
    signal.signal(signal.SIGTERM, _terminate)
    with job_console(job_prefix()):
        try:
            config = OmegaConf.to_container(cfg, resolve=True)
        except OmegaConfBaseException as exc:
            print(f"config error: {str(exc).splitlines()[0]}", file=sys.stderr)
            sys.exit(2)
        preload(config)
        try:
            outcome = run_experiment(
                config,
                output_dir=HydraConfig.get().runtime.output_dir,
                callbacks=[ConsoleTable()],
                parent_run_id=(parent := parent_run_id()),
                run_name=sweep_child_name() if parent else None,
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
