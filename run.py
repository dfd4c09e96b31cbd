"""One closed-loop experiment (docs/command-line.md).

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

Exit status: 0; 2 for a bad config value or one Hydra refuses (an unknown key or option, a
malformed override: its message, nothing logged); 1 for
another error before the run starts (a store, an output directory: one line) or a failed run;
130 when interrupted (SIGINT, SIGTERM, SIGHUP, ...: :mod:`pmoloc.signals`; the plant vents, the
run is KILLED). A multirun runs every job whatever happens to the others -- a failed one is a
FAILED child run with its reason -- and exits 1 after the last if one failed, with one summary
line; a signal ends it with its parent run and running children KILLED
(:mod:`pmoloc.integrations.hydra_callbacks`).

Controllers, plants and references are built from their config's ``_target_``
(:mod:`pmoloc.config.build`): a module beside this file (``my_controllers.py``) is importable as
``_target_: my_controllers.Mine``.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import traceback
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, TextIO

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pmoloc import console, signals
from pmoloc.config.build import check_finite
from pmoloc.config.smoke import check_smoke
from pmoloc.errors import ConfigError, PmolocError, one_line
from pmoloc.integrations import hydra_callbacks as sweep
from pmoloc.integrations import sweep_job as job
from pmoloc.runner import ConsoleTable, run_experiment
from pmoloc.tracking.provenance import COMMAND_ENV
from pmoloc.tracking.store import import_mlflow


def cores() -> int:
    """The CPU cores this process may run on (:func:`pmoloc.system.usable_cores`)."""
    from pmoloc.system import usable_cores

    return usable_cores()


def register_resolvers() -> None:
    """``${pmoloc.cores:}``: :func:`cores`, for ``hydra.launcher.n_jobs``. Idempotent."""
    if not OmegaConf.has_resolver("pmoloc.cores"):
        OmegaConf.register_new_resolver("pmoloc.cores", cores)
    sweep.register_path_resolver()  # ${pmoloc.safe:...} of hydra.run.dir


def register_launchers() -> None:
    """``hydra/launcher=joblib``: Hydra's joblib launcher with one job per core;
    ``submitit_local`` and ``submitit_slurm`` (``slurm``): submitit's launchers with a dead
    job recorded instead of raised (:mod:`hydra_plugins.pmoloc_launchers`).

    The joblib plugin's own default is ``n_jobs: -1``; this replaces the plugins' ConfigStore
    nodes by the same dataclasses with ``n_jobs: ${pmoloc.cores:}``, and the submitit ones with
    this project's ``_target_`` (a YAML file of the same name would be "automatically
    schema-matched" against the node, deprecated in Hydra 1.1 and a warning in every job).
    Hydra's plugin scan re-executes the plugins' config modules, so the scan is run first (it
    is a singleton: Hydra reuses it). Without a plugin, its launcher is left alone. And
    ``hydra/sweeper=basic`` is Hydra's basic sweeper composing each job's config once, not
    twice (:mod:`hydra_plugins.pmoloc_sweeper`).
    """
    from hydra.core.config_store import ConfigStore
    from hydra.core.plugins import Plugins

    Plugins.instance()
    store = ConfigStore.instance().store
    with contextlib.suppress(ImportError):  # each job's config composed once, not twice
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeperConf

        node = BasicSweeperConf(_target_="hydra_plugins.pmoloc_sweeper.BasicSweeper")
        store(group="hydra/sweeper", name="basic", node=node, provider="pmoloc")
    with contextlib.suppress(ImportError):
        from hydra_plugins.hydra_joblib_launcher.config import JobLibLauncherConf

        node = JobLibLauncherConf(n_jobs="${pmoloc.cores:}")  # type: ignore[arg-type]
        store(group="hydra/launcher", name="joblib", node=node, provider="pmoloc")
    with contextlib.suppress(ImportError):
        from hydra_plugins.hydra_submitit_launcher.config import LocalQueueConf, SlurmQueueConf

        ours = "hydra_plugins.pmoloc_launchers."
        for name, conf in (("submitit_local", LocalQueueConf), ("submitit_slurm", SlurmQueueConf)):
            node = conf(_target_=ours + conf._target_.rsplit(".", 1)[1])  # type: ignore[call-arg]
            store(group="hydra/launcher", name=name, node=node, provider="pmoloc")


class Prefixed:
    """A text stream that writes ``prefix`` at the start of every line, then to ``stream``.

    Args:
        stream: the stream written to (``sys.stdout``).
        prefix: the line prefix, e.g. ``"[job 3] "``.
    """

    def __init__(self, stream: TextIO, prefix: str) -> None:
        self.stream, self.prefix, self._line_start = stream, prefix, True
        self._pending = ""  # the start of a line not ended yet

    def write(self, text: str) -> int:
        """Write ``text``, prefixing every line that starts in it; returns ``len(text)``.

        Only whole lines leave, each in one write: parallel jobs share the pipe, and a line
        written in pieces (``print`` writes its text, then its end) could be split by another
        job's line on an unbuffered stream. The rest waits for its end or :meth:`flush`."""
        out = [self._pending]
        for piece in text.splitlines(keepends=True):
            if self._line_start:
                out.append(self.prefix)
            out.append(piece)
            self._line_start = piece.endswith(("\n", "\r"))
        pending = "".join(out)
        cut = max(pending.rfind("\n"), pending.rfind("\r")) + 1
        self._pending = pending[cut:]
        if cut:
            self.stream.write(pending[:cut])
            self.stream.flush()
        return len(text)

    def flush(self) -> None:
        """Write the line not ended yet, then flush the stream."""
        if self._pending:
            self.stream.write(self._pending)
            self._pending = ""
        self.stream.flush()

    def __getattr__(self, name: str) -> Any:  # isatty, encoding, fileno, ...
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


_preloaded = False  #: whether :func:`preload` ran in this process


def preload(config: Mapping[str, Any]) -> None:
    """Import what the run will use with the cyclic garbage collector paused, once a process.

    The controller's, plant's and reference's modules (their ``_target_``), MLflow (with its
    SQL store for a database URI) and matplotlib: torch, gpytorch and MLflow allocate some
    600,000 long-lived objects on import, which the collector would traverse again and again
    (~2 s of a 7 s smoke run). They are then frozen (``gc.freeze``: never traversed again;
    the few MB of import-time garbage among them stay). An import that fails is left to
    :func:`pmoloc.config.build.build_experiment`, which reports it naming the key.
    """
    global _preloaded
    if _preloaded:  # done in this process (a multirun's later jobs, a joblib worker); not
        return  # gc.get_freeze_count(), which walks the ~1e6 frozen objects (40 ms a job)
    _preloaded = True
    gc.disable()
    try:
        from pmoloc.config.build import preload_target
        from pmoloc.tracking.tracker import default_tracking_uri

        for key in ("controller", "plant", "reference"):
            section = config.get(key)
            if isinstance(section, Mapping):
                with contextlib.suppress(Exception):
                    preload_target(section.get("_target_"), f"{key}._target_")
        uri = (config.get("mlflow") or {}).get("tracking_uri") or default_tracking_uri()
        with contextlib.suppress(ImportError):
            import_mlflow(uri)
        import pmoloc.analysis.plots  # noqa: F401  matplotlib
    finally:
        gc.freeze()
        gc.enable()


def resolve(cfg: DictConfig) -> dict[str, Any]:
    """The composed config as a plain ``dict``; a failed interpolation is a :class:`ConfigError`
    naming its key."""
    try:
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    except OmegaConfBaseException as exc:
        lines = str(exc).strip().splitlines()
        key = getattr(exc, "full_key", None) or "config"
        raise ConfigError(key, lines[0] if lines else "") from None


register_resolvers()
register_launchers()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    """Run one experiment from the composed config (:func:`run_job`)."""
    register_resolvers()  # again: a joblib worker runs this function, not the module
    signals.install()  # and its own signal handlers (pmoloc.signals): every signal is Ctrl-C
    with job_console(job_prefix()):
        return run_job(cfg)


_task_started = False  #: whether Hydra got as far as calling the task function


def run_job(cfg: DictConfig) -> float | None:
    """One run; what happens when it cannot finish depends on the mode.

    A single run exits 2 on a config error, 1 on another error of this package (one line,
    no traceback) or a failed run, 130 when killed. A multirun job returns ``None`` instead
    and the sweep goes on: the job is a FAILED child run with its reason
    (:func:`pmoloc.integrations.sweep_job.record_failed_job`); an unexpected exception prints
    its
    traceback too. Only a signal ends the sweep: a job killed in the sweep's own process
    (the sequential launcher) raises ``KeyboardInterrupt``.

    Returns:
        The mean tracking error of a finished run (Hydra's job return value), else ``None``.
    """
    global _task_started
    _task_started = True
    multirun = job.in_multirun()
    invalid = cfg.get(job.INVALID_JOB_KEY) if multirun else None
    if invalid:  # the job's overrides did not compose: record it, the sweep goes on
        reason, overrides = job.decode_invalid_job(invalid)
        print(reason, file=sys.stderr)
        return failed_job(reason, {sweep.OVERRIDES_TAG: overrides})
    try:
        config = resolve(cfg)
        check_smoke(config)
        check_finite(config)  # before the imports of preload: a typo costs a second, not five
        preload(config)
        tags = {sweep.OVERRIDES_TAG: job.task_overrides()}
        if multirun:
            tags[job.JOB_TAG] = job.job_number() or ""
        outcome = run_experiment(
            config,
            output_dir=HydraConfig.get().runtime.output_dir,
            callbacks=[ConsoleTable()],
            parent_run_id=(parent := job.parent_run_id()),
            run_name=job.sweep_child_name() if parent else None,
            tags=tags,
        )
    except PmolocError as exc:  # a bad value, a bad store or output directory: one line
        print(one_line(exc), file=sys.stderr)
        if not multirun:
            sys.exit(2 if isinstance(exc, ConfigError) else 1)
        return failed_job(one_line(exc))
    except Exception as exc:
        if not multirun:
            raise
        traceback.print_exc()
        return failed_job(one_line(exc))
    outcome.print_summary()
    result = outcome.result
    if outcome.interrupted:  # a signal while the results were saved: they are; now stop
        print(f"{outcome.interrupted} received while saving the results: saved, stopping",
              file=sys.stderr)  # fmt: skip
        if not multirun:
            sys.exit(130)
        if sweep.launched_here():
            raise KeyboardInterrupt(f"interrupted ({outcome.interrupted})")
    if result.status == "FINISHED":
        return result.metrics.mean_tracking_error
    print(f"run {result.status}: {result.reason}", file=sys.stderr)
    if not multirun:
        sys.exit(130 if result.status == "KILLED" else 1)
    if result.status == "KILLED" and sweep.launched_here():
        raise KeyboardInterrupt(result.reason)
    return None


def failed_job(reason: str, tags: Mapping[str, str] | None = None) -> None:
    """Record the current multirun job as a FAILED child run (if it has none yet)."""
    try:
        job.record_failed_job(reason, tags)
    except Exception as exc:  # the store is unreachable: the sweep's summary will lack it
        print(f"cannot record the failed job: {one_line(exc)}", file=sys.stderr)


def cli() -> int:
    """``python run.py ...``: Hydra's command line, then the exit status.

    0, or the single run's status (:func:`run_job`); 1 for a multirun with a failed job (after
    every job ran); 130 on a signal, the sweep's parent run and its running children KILLED.
    """
    global _task_started
    # what decides this command line's status is its own, not an earlier one's in this
    # process (status): whether a task started, the last sweep's summary
    _task_started, sweep.last_summary = False, None
    signals.install()  # SIGTERM, SIGHUP, ... are Ctrl-C from here on, between jobs too
    console.guard()  # a closed stdout (| head, a dropped SSH) drops output, not the run
    try:
        main()
    except SystemExit as exc:
        # Hydra reports a config it cannot compose (an unknown key, a missing option, a bad
        # override) and exits 1 before any task: that is a bad config value, status 2
        if exc.code == 1 and not _task_started and not sweep.launched_here():
            return 2
        raise
    except KeyboardInterrupt as exc:
        why = str(exc) or "SIGINT"  # a signal's name, or a killed job's reason
        reason = why if why.startswith("interrupted") else f"interrupted ({why})"
        if not sweep.end_open_sweeps("KILLED", reason):
            print(reason, file=sys.stderr)
        return 130
    summary = sweep.last_summary
    return 1 if summary is not None and summary.status != "FINISHED" else 0


def status(args: Sequence[str]) -> int:
    """The exit status of ``python run.py *args``, run in this process (:func:`cli` with
    ``args`` as the command line; a ``sys.exit`` becomes its status). Its lines go to this
    process's stdout and stderr; it installs :func:`pmoloc.signals.install`'s handlers and
    Hydra's logging as a run does, which a caller that goes on afterwards restores.

    Each call starts as a fresh interpreter would: what an earlier command line left (whether
    a task started, the last sweep's summary: both decide the status; :func:`cli` resets them)
    does not count, and what a process's exit would undo is undone (a sweep's claims on its
    directories, the command line it exported to its workers)."""
    argv, command = sys.argv, os.environ.get(COMMAND_ENV)
    sys.argv = [os.path.abspath(__file__), *args]
    try:
        return cli()
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    finally:
        sys.argv = argv
        sweep.release_claims()
        os.environ.pop(COMMAND_ENV, None)
        if command is not None:
            os.environ[COMMAND_ENV] = command


def exit_fast(status: int) -> None:
    """Exit with ``status`` as ``sys.exit`` would, without tearing the interpreter down.

    After a run every file is closed and every MLflow call made (the run has ended); what is
    left is freeing the ~1e6 objects of torch, MLflow and matplotlib one by one (~0.15 s of a
    smoke run). The first steps of the interpreter's own exit still run, in its order: waiting
    for the non-daemon threads (and ``threading``'s exit hooks: a joblib pool's shutdown), the
    ``atexit`` hooks (logging's flush, an open sweep's end), then the standard streams' flush.
    """
    import atexit
    import threading

    shutdown = getattr(threading, "_shutdown", None)
    if shutdown is None or sys.getprofile() or sys.gettrace():  # another interpreter, or
        sys.exit(status)  # under a profiler or a debugger: they write their results after this
    shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(status)


if __name__ == "__main__":
    exit_fast(cli())  # a SystemExit (a bad value, a failed single run) leaves the usual way
