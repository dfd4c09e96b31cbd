"""The console summary of a run (pmoloc/runner.py): words that say what the numbers mean."""

from __future__ import annotations

import math

from pmoloc.loop import RunResult, Timeseries
from pmoloc.metrics import StepInfo, summarize
from pmoloc.runner import convergence_text, step_text, summary_text, ui_command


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
    from pmoloc.provenance import PROJECT_ROOT

    assert ui_command(f"sqlite:///{PROJECT_ROOT / 'mlflow.db'}") == f"make -C {PROJECT_ROOT} ui"
    assert ui_command("sqlite:////x/m.db").endswith("ui STORE=sqlite:////x/m.db")
    assert ui_command("http://host:5000") == "open http://host:5000"
