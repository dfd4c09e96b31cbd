"""Hydra's basic sweeper composing each job's config once (``run.py`` points the
``hydra/sweeper=basic`` config here; Hydra discovers plugins only inside the ``hydra_plugins``
namespace package, hence this package's place).

Hydra's ``BasicSweeper`` composes every job's config twice in the launching process: to
validate the batch before any job starts (a bad override fails the sweep up front), then again
in the launcher. The second composition is the same config; this sweeper keeps the first one
for the launcher (:class:`ComposedOnce`), ~0.08 s a job. The validation itself, the order of the
jobs and their configs are Hydra's.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

from hydra._internal.core_plugins import basic_sweeper as upstream_sweeper
from hydra.types import HydraContext


def _plain(loader: Any) -> Any:
    return loader


class ComposedOnce:
    """A Hydra config loader that hands a sweep job the config its validation composed.

    Hydra's basic sweeper composes every job's config twice: once to validate the batch
    before any job starts, then in the launcher (``load_sweep_config``, ~0.08 s each: the
    defaults list, every YAML file of ``conf/`` read and merged again). The sweeper keeps the
    configs it validated (at most :attr:`KEEP`) and the launcher takes each one once;
    everything else goes to the loader itself. Pickled (a joblib worker), it is the loader.
    """

    KEEP = 64  #: validated configs kept at a time (beyond, a job is composed again)

    def __init__(self, loader: Any) -> None:
        self._loader = loader
        self._kept: OrderedDict[tuple[str, ...], tuple[Any, Any]] = OrderedDict()

    def keep(self, master_config: Any, overrides: Sequence[str], config: Any) -> None:
        """Keep ``config``, composed from ``master_config`` with ``overrides``."""
        self._kept[tuple(overrides)] = (master_config, config)
        while len(self._kept) > self.KEEP:
            self._kept.popitem(last=False)

    def load_sweep_config(self, master_config: Any, sweep_overrides: list[str]) -> Any:
        kept = self._kept.pop(tuple(sweep_overrides), None)
        if kept is not None and kept[0] is master_config:
            return kept[1]
        return self._loader.load_sweep_config(master_config, list(sweep_overrides))

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("_loader", "_kept"):
            raise AttributeError(name)
        return getattr(self._loader, name)

    def __reduce__(self) -> tuple[Any, tuple[Any]]:
        return _plain, (self._loader,)


class BasicSweeper(upstream_sweeper.BasicSweeper):
    """Hydra's basic sweeper (``run.py`` points ``hydra/sweeper=basic`` here) composing each
    job's config once (:class:`ComposedOnce`) where the jobs are launched from this process
    (the basic and submitit launchers; joblib's workers compose their own)."""

    def setup(self, *, hydra_context: HydraContext, task_function: Any, config: Any) -> None:
        context = HydraContext(
            config_loader=ComposedOnce(hydra_context.config_loader),
            callbacks=hydra_context.callbacks,
        )
        super().setup(hydra_context=context, task_function=task_function, config=config)

    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        """Compose every job of the batch (Hydra's check); a job that does not compose (an
        unknown config group option, ``actuator=nosuch``) is not an error of the whole sweep:
        its overrides are replaced, in place, by a stand-in job that records it as a FAILED
        child with Hydra's message (:func:`pmoloc.integrations.sweep_job.encode_invalid_job`)
        and
        the other jobs run."""
        loader = self.hydra_context.config_loader
        in_process = not type(self.launcher).__module__.startswith("hydra_plugins.hydra_joblib")
        for i, overrides in enumerate(batch):
            try:
                config = loader.load_sweep_config(self.config, list(overrides))
            except Exception as exc:  # Hydra's composition errors (MissingConfigException, ...)
                overrides, config = self._stand_in(list(overrides), exc)
                batch[i] = overrides  # type: ignore[index]
            if in_process and isinstance(loader, ComposedOnce):
                loader.keep(self.config, overrides, config)

    def _stand_in(self, overrides: list[str], exc: Exception) -> tuple[list[str], Any]:
        """The stand-in job's overrides and config: the marker, plus every override of the
        job that still composes with it (the store's URI, ...)."""
        from pmoloc.errors import one_line
        from pmoloc.integrations.sweep_job import encode_invalid_job

        loader = self.hydra_context.config_loader
        reason = f"config error: {one_line(exc).removeprefix('MissingConfigException: ')}"
        kept = [encode_invalid_job(overrides, reason)]
        config = loader.load_sweep_config(self.config, kept)
        for override in overrides:
            try:
                config = loader.load_sweep_config(self.config, [*kept, override])
            except Exception:
                continue
            kept.append(override)
        return kept, config
