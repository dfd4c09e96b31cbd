"""Run one experiment from a resolved config: build, track, loop, summarise, plot.

Shared by ``run.py`` and the figure runners; takes a plain ``dict`` (no Hydra here).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pmoloc.build import build_experiment
from pmoloc.loop import IterationCallback, IterationResult, RunResult, Timeseries, run_closed_loop
from pmoloc.smoke import apply_smoke


@dataclass
class Outcome:
    """What a run produced: the result, the summary written, and where it went."""

    result: RunResult
    summary: dict[str, Any]
    run_id: str
    tracking_uri: str
    output_dir: Path

    def print_summary(self) -> None:
        m = self.result.metrics

        def when(i: int | None) -> str:
            return "never" if i is None else f"at iteration {i}"

        print(
            f"\nmean tracking error {m.mean_tracking_error:.2f} deg | final "
            f"{m.final_tracking_error:.2f} deg | converged {when(m.converged_iteration)}, "
            f"sustained {when(m.sustained_iteration)}"
            f"\nfinal step: rise {m.rise_time_s:.2f} s, settling {m.settling_time_s:.2f} s, "
            f"overshoot {m.overshoot_pct:.1f} %"
            f"\ncompute {m.compute_time_s:.3f} s (model learning {m.model_time_s:.3f} s, "
            f"policy search {m.policy_time_s:.3f} s)"
            f"\noutputs: {self.output_dir}"
            f"\nMLflow run {self.run_id}; browse with:\n  {ui_command(self.tracking_uri)}"
        )


def ui_command(tracking_uri: str) -> str:
    """The shell command that opens the MLflow UI on ``tracking_uri``."""
    if tracking_uri.startswith(("http://", "https://")):
        return f"open {tracking_uri}"
    return f"mlflow ui --backend-store-uri {tracking_uri}"


class ConsoleTable:
    """Prints one line per iteration: iteration, reference, error, relative error."""

    def __init__(self, stream=None) -> None:
        self.stream = stream
        self._header = False

    def __call__(self, r: IterationResult) -> None:
        if not self._header:
            print(
                f"{'iter':>4} {'ref (deg)':>9} {'error (deg)':>11} {'rel. err':>8} "
                f"{'N':>5} {'learn (s)':>9}",
                file=self.stream,
            )
            self._header = True
        print(
            f"{r.index:>4} {r.reference_peak:>9.1f} {r.tracking_error:>11.2f} "
            f"{100 * r.relative_error:>7.2f}% {r.num_data:>5} {r.model_time_s:>9.3f}",
            file=self.stream,
            flush=True,
        )


def run_experiment(
    config: Mapping[str, Any],
    output_dir: str | Path,
    callbacks: Sequence[IterationCallback] = (),
    parent_run_id: str | None = None,
    tags: Mapping[str, str] | None = None,
    run_name: str | None = None,
) -> Outcome:
    """Build, run and log one closed-loop experiment.

    Args:
        config: the resolved config (nested ``dict``), as composed by ``conf/config.yaml``;
            stored (after ``smoke`` shrinking) as the ``config.yaml`` artifact.
        output_dir: directory for ``summary.json``, ``timeseries.csv`` and figures.
        callbacks: extra per-iteration callbacks (e.g. :class:`ConsoleTable`).
        parent_run_id: nest the MLflow run under this run.
        run_name: the MLflow run name (default: ``mlflow.run_name`` of the config).
        tags: extra MLflow tags.

    Raises:
        ConfigError: a bad config value, before anything runs or is logged.
    """
    config = copy.deepcopy(dict(config))
    if config.get("smoke"):
        apply_smoke(config)
    exp = build_experiment(config)  # raises ConfigError before anything is logged
    from pmoloc.tracking import RunTracker  # here: MLflow loads on first use, not on import

    ml = exp.mlflow
    tracker = RunTracker(
        output_dir,
        experiment=ml.experiment,
        run_name=smoke_marked(run_name or ml.run_name or exp.controller.name, config),
        tracking_uri=ml.tracking_uri,
        parent_run_id=parent_run_id,
        tags={
            "actuator": exp.actuator.name,
            "controller": exp.controller.name,
            "plant": exp.plant.name,
            "reference": exp.reference.name,
            **(tags or {}),
        },
    )
    extra: dict[str, Any] = {
        "actuator": exp.actuator.name,
        "controller": exp.controller.name,
        "plant": exp.plant.name,
    }
    try:
        tracker.log_config(config, yaml.safe_dump(config, sort_keys=False))
        result = run_closed_loop(
            exp.plant,
            exp.controller,
            exp.segments,
            exp.loop,
            callbacks=[tracker.log_iteration, *callbacks],
            series=Timeseries(Path(output_dir) / "timeseries.csv"),
        )
        timing = getattr(exp.plant, "timing_stats", None)
        if callable(timing):  # real-time plants: period jitter and deadline misses
            stats = {f"rt_{k}": v for k, v in timing().items()}
            tracker.log_metrics(stats)
            extra["realtime"] = stats
        fig = figure_of(result, title_of(exp.controller.name, exp.plant.name))
        tracker.log_figure(fig, "tracking.png")
        fig.clf()
        from pmoloc import diagnostics  # the model's one-step scores: run means, model.png

        per_iteration = [r.model_scores for r in result.iterations]
        model_means = diagnostics.run_means(per_iteration)  # None without a model: not logged
        tracker.log_metrics(model_means)
        extra.update(model_means)
        fig = diagnostics.figure([r.index for r in result.iterations], per_iteration,
                                 title_of(exp.controller.name, exp.plant.name))  # fmt: skip
        if fig is not None:
            tracker.log_figure(fig, "model.png")
            fig.clf()
        summary = tracker.finish(result, extra=extra)
    except BaseException as exc:
        tracker.end("KILLED" if isinstance(exc, KeyboardInterrupt) else "FAILED", repr(exc))
        raise
    return Outcome(result, summary, tracker.run_id, tracker.tracking_uri, Path(output_dir))


SMOKE_MARK = " (smoke)"
#: how controllers and plants are named in figure titles
CONTROLLER_TITLES = {"pmoloc": "PMOLOC", "pmoloc_quadratic": "PMOLOC, quadratic cost",
                     "pilco": "PILCO", "ilmpc": "ILMPC (reconstruction)"}  # fmt: skip
PLANT_TITLES = {"sim": "simulated actuator", "gp_surrogate": "GP surrogate of actuator",
                "hardware": "rig"}  # fmt: skip


def smoke_marked(name: str, config: Mapping[str, Any]) -> str:
    """A run name with `` (smoke)`` appended for a smoke run (once)."""
    return name + SMOKE_MARK if config.get("smoke") and SMOKE_MARK not in name else name


def title_of(controller: str, plant: str) -> str:
    """``"pmoloc", "sim:A/unit1"`` -> ``"PMOLOC on simulated actuator A, unit 1"``."""
    kind, _, rest = plant.partition(":")
    what = PLANT_TITLES.get(kind, kind)
    if rest:
        actuator, _, unit = rest.partition("/")
        what += f" {actuator}" + (f", unit {unit.removeprefix('unit')}" if unit else "")
    return f"{CONTROLLER_TITLES.get(controller, controller)} on {what}"


def figure_of(result: RunResult, title: str):
    """The tracking figure (reference vs angle, pressure and command, per-iteration error)."""
    from pmoloc.plots import tracking_figure  # here: matplotlib loads on first use

    ts = result.timeseries.as_arrays()
    keep = ts["iteration"] >= 0
    errors = [r.tracking_error for r in result.iterations]
    return tracking_figure(
        ts["t"][keep],
        ts["reference"][keep],
        ts["angle"][keep],
        ts["pressure"][keep],
        ts["u"][keep],
        np.asarray(errors if errors else [math.nan]),
        title=title,
        iteration=ts["iteration"][keep],
    )
