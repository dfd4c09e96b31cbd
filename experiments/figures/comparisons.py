"""The claims that compare controllers or settings: one tracks better than another (fig9a,
fig9d), the number of candidates M (fig9b) and iterations to ε against ILMPC (fig9c)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from experiments.figures.deciding import (
    SESOI,
    beside_trend,
    iterations_primary,
    magnitude,
    primary,
    slope_primary,
)
from experiments.figures.protocol import PAPER_SAYS
from experiments.figures.rows import event_times, values
from experiments.figures.types import Claim, Rows, Test
from pmoloc.analysis import stats, verdicts


def claim_better(a: str, b: str, extra: Sequence[str] = (), note: str = "", paper: str = ""):
    """fig9a, fig9d: ``a`` tracks better than ``b`` (their paired mean tracking error, < 0);
    ``extra`` runs compared with ``b`` beside, and ``a``'s compute time."""

    def claim(rows: Rows) -> Claim:
        def diff(x: str, key: str) -> Test:
            timing = key == "compute_time_s"
            what = "compute time (s)" if timing else "mean tracking error (°)"
            return Test(
                f"{x} − {b}, {what}",
                stats.paired(
                    values(rows, x, key), values(rows, b, key), "less" if x == a else None
                ),
                timing=timing,
            )

        ea, eb = values(rows, a, "mean_tracking_error"), values(rows, b, "mean_tracking_error")
        deciding = primary(
            "error",
            f"{a} − {b}, mean tracking error (°), < 0",
            ea - eb,
            "less",
            magnitude(np.r_[ea, eb]),
        )
        tests = [diff(a, "compute_time_s"), *(diff(x, "mean_tracking_error") for x in extra)]
        return Claim(
            f"{a} tracks better than {b} (lower mean tracking error).",
            (deciding,),
            tuple(tests),
            note,
            paper,
        )

    return claim


def claim_candidates(rows: Rows) -> Claim:
    """The paper's trade-off judged on its random candidates; the grid rows beside it."""
    random = {label: r for label, r in rows.items() if label.endswith(", random")}
    grid = {label: r for label, r in rows.items() if label.endswith(", grid")}
    tests = [
        *beside_trend(random, "mean_tracking_error", "decreasing", True, "mean tracking error (°)"),
        *beside_trend(
            random, "compute_time_s", "increasing", True, "compute time (s)", timing=True
        )[:1],
    ]

    def grid_trend(key: str, direction: str, what: str, suffix: str, timing: bool) -> Test:
        (t, *_) = beside_trend(grid, key, direction, True, what, timing)
        return dataclasses.replace(t, name=t.name + suffix)

    tests.append(
        grid_trend(
            "mean_tracking_error",
            "decreasing",
            "mean tracking error (°)",
            " (grid, project's variant)",
            False,
        )
    )
    for r, g in zip(random, grid, strict=True):
        tests.append(
            Test(
                f"{r} − {g}, mean tracking error (°)",
                stats.paired(
                    values(rows, r, "mean_tracking_error"), values(rows, g, "mean_tracking_error")
                ),
            )
        )
    tests.append(grid_trend("compute_time_s", "increasing", "compute time (s)", " (grid)", True))
    return Claim(
        "more candidates M track better (error decreases with M), at a compute cost growing "
        "with M.",
        (
            slope_primary(
                "error", random, "mean_tracking_error", "less", True, "mean tracking error (°)"
            ),
        ),
        tuple(tests),
        note="judged on the paper's random candidates (M uniform draws per decision, seeded); "
        "the evenly spaced grid, the project's default, is reported beside (not deciding): "
        "at small M the grid covers the input range evenly where random draws leave gaps. "
        "Slopes per seed against log10 M. The decision cache makes a candidate cheap "
        "(O(r) per candidate after one solve per fit), for random candidates too, so compute "
        "hardly grows with M here (the paper: 37× from M = 12 to 1200).",
        paper=PAPER_SAYS["fig9b"],
    )


def claim_iterations(rows: Rows) -> Claim:
    """fig9c: PMOLOC reaches ε in fewer iterations than ILMPC (log-rank of censored
    iterations to the first hit)."""
    p, i = "PMOLOC", "ILMPC (reconstruction)"
    return Claim(
        "ILMPC needs more iterations than PMOLOC to reach ε.",
        (
            iterations_primary(
                f"{p} − ILMPC, iterations to ε (first hit), < 0",
                event_times(rows, p, "converged_iteration"),
                event_times(rows, i, "converged_iteration"),
                "less",
            ),
        ),
        (
            Test(
                f"{p} − ILMPC, iterations to sustained ε (log-rank)",
                verdicts.logrank_evidence(
                    f"{p} − ILMPC, iterations to sustained ε",
                    *event_times(rows, p, "sustained_iteration"),
                    *event_times(rows, i, "sustained_iteration"),
                    "less",
                    SESOI["iterations"][0],
                ),
            ),
            Test(
                f"{p} − ILMPC, mean tracking error (°)",
                stats.paired(
                    values(rows, p, "mean_tracking_error"), values(rows, i, "mean_tracking_error")
                ),
            ),
        ),
        note="ILMPC is a documented reconstruction (its paper is not available). A run that "
        "never reaches ε is censored at its length (never counted as length + 1).",
        paper=PAPER_SAYS["fig9c"],
    )
