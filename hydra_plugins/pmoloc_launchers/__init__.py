"""submitit launchers whose dead jobs are recorded, not raised (``hydra/launcher=submitit_local``,
``hydra/launcher=slurm``; ``run.py`` points Hydra's ``submitit_*`` launcher configs here).

Hydra's submitit launcher collects every job with ``job.results()``, which raises
``UncompletedJobError`` for a job whose process died (SIGKILL: a SLURM time limit, the OOM
killer). The exception leaves ``launch`` before the other jobs are collected, Hydra then skips
the sweep's ``on_multirun_end`` (no aggregate, a traceback) and the sweep's ``atexit`` hook
ends the parent while jobs still run. These subclasses collect a dead job as a job without a
result (one warning line): every job is waited for, the sweep callback then finds the dead
job's child run still RUNNING and marks it FAILED
(:func:`pmoloc.integrations.hydra_callbacks.close_sweep`),
and aggregates what finished.

Hydra only discovers launchers inside the ``hydra_plugins`` namespace package, hence this
package's place. ``Job.results`` is wrapped only while ``launch`` runs, in the launching process.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator, Sequence

from hydra.core.utils import JobReturn, JobStatus
from hydra_plugins.hydra_submitit_launcher import submitit_launcher as upstream


@contextlib.contextmanager
def dead_jobs_recorded() -> Iterator[None]:
    """While inside, a submitit job that ended without a result returns an empty
    :class:`JobReturn` (its run is closed by the sweep callback) instead of raising."""
    from submitit.core import core, utils

    results = core.Job.results

    def recorded(job: core.Job) -> list[JobReturn]:
        try:
            return results(job)
        except utils.UncompletedJobError as exc:
            lines = str(exc).strip().splitlines()
            why = lines[0] if lines else "its process died"
            print(
                f"warning: sweep job {job.job_id} ended without a result: {why}",
                file=sys.stderr,
                flush=True,
            )
            return [JobReturn(status=JobStatus.COMPLETED, _return_value=None)]

    core.Job.results = recorded  # type: ignore[method-assign]
    try:
        yield
    finally:
        core.Job.results = results  # type: ignore[method-assign]


class LocalLauncher(upstream.LocalLauncher):
    """``submitit_local`` (jobs in local processes: SLURM's code path without the scheduler)."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int):
        with dead_jobs_recorded():
            return super().launch(job_overrides, initial_job_idx)


class SlurmLauncher(upstream.SlurmLauncher):
    """``submitit_slurm`` (``hydra/launcher=slurm``: ``conf/hydra/launcher/slurm.yaml``)."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int):
        with dead_jobs_recorded():
            return super().launch(job_overrides, initial_job_idx)
