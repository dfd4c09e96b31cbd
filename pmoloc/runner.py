"""Run one experiment from a resolved config: build, track, loop, summarise, plot.

Shared by ``run.py`` and the figure runners; takes a plain ``dict`` (no Hydra here).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pmoloc import numerics, signals
from pmoloc.config.build import build_experiment
from pmoloc.config.smoke import apply_smoke, check_smoke
from pmoloc.errors import OutputError, one_line
from pmoloc.loop import run_closed_loop
from pmoloc.results import IterationCallback, IterationResult, RunResult, Timeseries
from pmoloc.types import GuardedPlant, TimingReporter


@dataclass
class Outcome:
    """What a run produced: the result, the summary written, and where it went.

    ``interrupted``: the signal that arrived while the results were being saved (absorbed
    until they were; ``""`` if none) -- the run is complete, but the user asked to stop.
    ``config``: the configuration the run used (after ``smoke`` shrinking; ``config.yaml``).
    """

    result: RunResult
    summary: dict[str, Any]
    run_id: str
    tracking_uri: str
    output_dir: Path
    interrupted: str = ""
    config: dict[str, Any] = field(default_factory=dict)

    def print_summary(self) -> None:
        """The run's summary lines (:func:`summary_text`) and where its outputs are."""
        tolerance = (self.config.get("loop") or {}).get("tolerance", 0.01)
        print(
            summary_text(self.result, tolerance)
            + f"\noutputs: {self.output_dir}"
            + f"\nMLflow run {self.run_id}; browse with:\n  {ui_command(self.tracking_uri)}"
        )


def convergence_text(first: int | None, sustained: int | None, tolerance: float) -> str:
    """What the relative error did against ``ε``, in words that cannot read as success when
    the loop did not stay there: ``"first below ε = 1 % at iteration 5; not sustained"``.

    Args:
        first: the first iteration below ``ε`` (``converged_iteration``), ``None``: never.
        sustained: the first iteration from which every later one is below ``ε``.
        tolerance: ``ε`` (relative).
    """
    eps = f"ε = {100 * tolerance:g} %"
    if first is None:
        return f"never below {eps}"
    if sustained is None:
        return f"first below {eps} at iteration {first}; not sustained (the last is above)"
    if sustained == first:
        return f"below {eps} from iteration {first} on"
    return f"first below {eps} at iteration {first}; below it from iteration {sustained} on"


def step_text(rise_s: float, settling_s: float, overshoot_pct: float) -> str:
    """The final step's characteristics; an undefined one is ``null`` as in ``summary.json``
    (a step too small to characterise, or a response that never settled)."""
    if all(math.isnan(v) for v in (rise_s, settling_s, overshoot_pct)):
        return "final step: too small to characterise (rise, settling, overshoot null)"

    def num(value: float, unit: str, digits: int) -> str:
        return "null" if math.isnan(value) else f"{value:.{digits}f} {unit}"

    settling = "not settled (null)" if math.isnan(settling_s) else num(settling_s, "s", 2)
    return (
        f"final step: rise {num(rise_s, 's', 2)}, settling {settling}, "
        f"overshoot {num(overshoot_pct, '%', 1)}"
    )


def summary_text(result: RunResult, tolerance: float) -> str:
    """The console summary of a run: errors and convergence, the final step, compute time.
    A run that ended before any iteration (a Ctrl-C during the random start) has no numbers:
    one line says so instead of a row of NaNs."""
    m = result.metrics
    done = len(result.iterations)
    if not done:
        return f"\nno iteration completed (run {result.status}): no metrics"
    head = "" if result.status == "FINISHED" else f" ({result.status}: {done} iterations)"
    return (
        f"\nmean tracking error {m.mean_tracking_error:.2f} deg | final "
        f"{m.final_tracking_error:.2f} deg{head} | "
        + convergence_text(m.converged_iteration, m.sustained_iteration, tolerance)
        + "\n"
        + step_text(m.rise_time_s, m.settling_time_s, m.overshoot_pct)
        + f"\ncompute {m.compute_time_s:.3f} s (model learning {m.model_time_s:.3f} s, "
        f"policy search {m.policy_time_s:.3f} s)"
    )


def ui_command(tracking_uri: str) -> str:
    """The shell command that opens the MLflow UI on ``tracking_uri``: ``make ui`` in the
    project folder (the venv's ``mlflow``; a bare ``mlflow`` is not on PATH outside it)."""
    from pmoloc.tracking.provenance import PROJECT_ROOT

    if tracking_uri.startswith(("http://", "https://")):
        return f"open {tracking_uri}"
    default = f"sqlite:///{(PROJECT_ROOT / 'mlflow.db').resolve()}"
    store = "" if tracking_uri == default else f" STORE={tracking_uri}"
    return f"make -C {PROJECT_ROOT} ui{store}"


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
        if r.held_steps:
            print(held_note(r), file=self.stream, flush=True)


def held_note(r: IterationResult) -> str:
    """Why a rig's (or the emulator's) iteration 0 differs from the simulator's."""
    return (
        f"     note: iteration {r.index} held the last random command for {r.held_steps} "
        "steps while the first model was fitted (background learning, as on a rig); a "
        "simulator run fits it first, so its iteration 0 differs"
    )


def run_experiment(
    config: Mapping[str, Any],
    output_dir: str | Path,
    callbacks: Sequence[IterationCallback] = (),
    parent_run_id: str | None = None,
    tags: Mapping[str, str] | None = None,
    run_name: str | None = None,
    figures: bool = True,
    extra: Mapping[str, Any] | None = None,
) -> Outcome:
    """Build, run and log one closed-loop experiment.

    What was measured is kept first: after the loop, ``summary.json``, ``timeseries.csv`` and
    the run metrics, then the figures (a figure that fails is a warning and the MLflow tag
    ``figure_error``, not a failed run), then the end of the MLflow run; all of it
    :func:`pmoloc.signals.shielded` (a second Ctrl-C does not cut it short). The outcome's
    status is the run's final one (:meth:`pmoloc.tracking.tracker.RunTracker.end`: an output
    that lost a measurement fails it).

    Args:
        config: the resolved config (nested ``dict``), as composed by ``conf/config.yaml``;
            stored (after ``smoke`` shrinking) as the ``config.yaml`` artifact.
        output_dir: directory for ``summary.json``, ``timeseries.csv`` and figures.
        callbacks: extra per-iteration callbacks (e.g. :class:`ConsoleTable`).
        parent_run_id: nest the MLflow run under this run.
        run_name: the MLflow run name (default: ``mlflow.run_name`` of the config).
        tags: extra MLflow tags.
        figures: draw ``tracking.png`` and ``model.png`` (a figure runner skips them for the
            runs its reports do not draw: they cost more CPU than a short run's compute).
        extra: more entries of ``summary.json`` (a figure runner's run identity).

    Raises:
        ConfigError: a bad config value, before anything runs or is logged.
        OutputError: ``output_dir`` (or a file in it) cannot be written, before the loop.
        StoreError: the MLflow store cannot be used, before anything runs or is logged.
    """
    config = copy.deepcopy(dict(config))
    numerics.configure()  # the run's thread counts (a bad $PMOLOC_TORCH_THREADS is a ConfigError)
    if check_smoke(config):  # a boolean, or a ConfigError naming smoke
        apply_smoke(config)
    exp = build_experiment(config)  # raises ConfigError before anything is logged
    from pmoloc.tracking.tracker import RunTracker  # here: MLflow loads on first use, not on import

    ml = exp.mlflow
    tracker = RunTracker(  # raises OutputError, StoreError before anything is logged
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
    summary_extra: dict[str, Any] = {
        "actuator": exp.actuator.name,
        "controller": exp.controller.name,
        "plant": exp.plant.name,
        **(extra or {}),
    }
    try:
        tracker.log_config(config, yaml.safe_dump(config, sort_keys=False))
        result = run_closed_loop(
            exp.plant,
            exp.controller,
            exp.segments,
            exp.loop,
            callbacks=[tracker.log_iteration, *callbacks],
            series=open_timeseries(Path(output_dir) / "timeseries.csv"),
            u_bounds=(exp.actuator.u_min, exp.actuator.u_max),
        )
        with signals.shielded("saving the results") as shield:
            summary = save_results(tracker, exp, result, summary_extra, figures)
    except BaseException as exc:
        with signals.shielded("ending the MLflow run"):
            tracker.end("KILLED" if isinstance(exc, KeyboardInterrupt) else "FAILED", repr(exc))
        raise
    return Outcome(
        result,
        summary,
        tracker.run_id,
        tracker.tracking_uri,
        Path(output_dir),
        interrupted=shield.received[0] if shield.received else "",
        config=config,
    )


def open_timeseries(path: Path) -> Timeseries:
    """A :class:`Timeseries` streaming to ``path``.

    Raises:
        OutputError: naming ``path``, if it cannot be created.
    """
    try:
        return Timeseries(path)
    except OSError as exc:
        raise OutputError(path, f"cannot be written ({exc.strerror or exc})") from exc


def save_results(
    tracker, exp, result: RunResult, extra: dict[str, Any], figures: bool = True
) -> dict[str, Any]:
    """Keep what the run measured, then draw; end the run. Returns the summary.

    In this order: ``summary.json`` and ``timeseries.csv`` (:meth:`RunTracker.save`), the run
    metrics (real-time stats ``rt_*`` of a :class:`~pmoloc.types.TimingReporter`, the model's
    run means), the figures ``tracking.png`` and ``model.png`` (see :func:`log_figure`), the
    end of the MLflow run; ``result.status``/``reason`` become the final ones.
    """
    from pmoloc.analysis import diagnostics  # the model's one-step scores: run means, model.png

    danger = exp.plant.danger if isinstance(exp.plant, GuardedPlant) else None
    if danger:  # a rig whose vent was not verified: a tag of its own, and in summary.json
        extra["danger"] = danger
        tracker.set_tag("danger", danger)
    timing = exp.plant.timing_stats() if isinstance(exp.plant, TimingReporter) else {}
    stats = {f"rt_{k}": v for k, v in timing.items()}
    if stats:  # real-time plants: period jitter and deadline misses
        extra["realtime"] = stats
    per_iteration = [r.model_scores for r in result.iterations]
    model_means = diagnostics.run_means(per_iteration)  # None without a model: not logged
    extra.update(model_means)
    tracker.save(result, extra, metrics={**stats, **model_means})  # one batch with the run's
    if figures:
        title = title_of(exp.controller.name, exp.plant.name)
        log_figure(tracker, "tracking.png", lambda: figure_of(result, title))
        indices = [r.index for r in result.iterations]
        log_figure(tracker, "model.png", lambda: diagnostics.figure(indices, per_iteration, title))
    result.status, result.reason = tracker.end(result.status, result.reason)
    return tracker.summary


def log_figure(tracker, name: str, draw: Callable[[], Any]) -> None:
    """Draw a figure (``draw()``; ``None``: no figure) and log it as ``name``.

    A figure is not a measurement: any failure (a full disk, a plotting error) is one warning
    line and the MLflow tag ``figure_error``; the run goes on.
    """
    try:
        fig = draw()
        if fig is None:
            return
        try:
            tracker.log_figure(fig, name)
        finally:
            fig.clf()
    except Exception as exc:
        tracker.problem("figure_error", f"{name}: {one_line(exc)}")


SMOKE_MARK = " (smoke)"
#: how controllers and plants are named in figure titles
CONTROLLER_TITLES = {
    "pmoloc": "PMOLOC",
    "pmoloc_quadratic": "PMOLOC, quadratic cost",
    "pilco": "PILCO",
    "pilco_fast": "PILCO, fast settings",
    "ilmpc": "ILMPC (reconstruction)",
    "pmoloc_mpc": "PMOLOC, receding horizon",
}
PLANT_TITLES = {
    "sim": "simulated actuator",
    "gp_surrogate": "GP surrogate of actuator",
    "hardware": "rig",
}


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
    from pmoloc.analysis.plots import tracking_figure  # here: matplotlib loads on first use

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
