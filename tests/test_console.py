"""The console summary of a run (pmoloc/runner.py): words that say what the numbers mean."""

from __future__ import annotations

import math
import threading

import numpy as np

from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.metrics import StepInfo, summarize
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.results import RunResult, Timeseries
from pmoloc.runner import ConsoleTable, convergence_text, step_text, summary_text, ui_command
from pmoloc.types import Decision


def test_convergence_never_reads_as_success_unless_it_lasted() -> None:
    assert convergence_text(None, None, 0.01) == "never below ε = 1 %"
    once = convergence_text(5, None, 0.01)
    assert once == "first below ε = 1 % at iteration 5; not sustained (the last is above)"
    assert "converged" not in once
    assert convergence_text(2, 2, 0.05) == "below ε = 5 % from iteration 2 on"
    later = convergence_text(1, 4, 0.01)
    assert later == "first below ε = 1 % at iteration 1; below it from iteration 4 on"


def test_undefined_step_characteristics_print_null_as_summary_json_has_them() -> None:
    assert step_text(0.25, math.nan, 3.0) == (
        "final step: rise 0.25 s, settling not settled (null), overshoot 3.0 %"
    )
    assert step_text(math.nan, math.nan, math.nan) == (
        "final step: too small to characterise (rise, settling, overshoot null)"
    )


def test_a_run_killed_before_its_first_iteration_prints_no_nans(tmp_path) -> None:
    empty = summarize([], [], 0.01, StepInfo(), 0.0, 0.0)
    result = RunResult([], Timeseries(), empty, "KILLED", "SIGINT")
    text = summary_text(result, 0.01)
    assert "nan" not in text.lower() and "no iteration completed (run KILLED)" in text


def test_the_ui_hint_is_make_ui() -> None:
    from pmoloc.tracking.provenance import PROJECT_ROOT

    assert ui_command(f"sqlite:///{PROJECT_ROOT / 'mlflow.db'}") == f"make -C {PROJECT_ROOT} ui"
    assert ui_command("sqlite:////x/m.db").endswith("ui STORE=sqlite:////x/m.db")
    assert ui_command("http://host:5000") == "open http://host:5000"


class _SlowFirstFit:
    """A constant controller whose first ``learn`` waits until the plant took 5 steps."""

    name = "slow"

    def __init__(self, go: threading.Event) -> None:
        self.go, self.fits = go, 0

    def learn(self, X, U, Y) -> None:
        self.fits += 1
        if self.fits == 1:
            assert self.go.wait(60)

    def begin_iteration(self, reference) -> None:
        pass

    def act(self, x, r) -> Decision:
        return Decision(u=50.0, u_opt=50.0)


class _CountingPlant(SoftActuatorSim):
    def __init__(self, go: threading.Event) -> None:
        super().__init__(ACTUATORS["A"], seed=0)
        self.go, self.steps = go, 0

    def step(self, u: float):
        self.steps += 1
        if self.steps == 10 + 5:  # 10 random samples, then 5 steps of iteration 0
            self.go.set()
        return super().step(u)


def test_iteration_0_of_background_learning_says_it_held_the_command(capsys) -> None:
    go = threading.Event()
    config = LoopConfig(
        num_init_samples=10, background_learning=True, init_low=0.0, init_high=120.0
    )
    result = run_closed_loop(
        _CountingPlant(go),
        _SlowFirstFit(go),
        [np.full(20, 40.0)] * 2,
        config,
        callbacks=[ConsoleTable()],
    )
    first, second = result.iterations
    assert 5 <= first.held_steps <= 20 and second.held_steps == 0
    out = capsys.readouterr().out
    assert f"note: iteration 0 held the last random command for {first.held_steps} steps" in out
    assert out.count("note:") == 1
    commands = result.timeseries.as_arrays()["u"]
    assert len(set(commands[10 : 10 + first.held_steps])) == 1  # the held one
