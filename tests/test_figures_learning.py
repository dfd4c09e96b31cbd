"""The claims of fig3a, fig3c, fig5, fig6 and fig9e on synthetic runs: a learning effect (or
an offset, or a converged step's overshoot) that is there is reproduced, one that is not is
not, and each reading of the paper's words is the one the claim decides on.

The rows are built per seed with fixed random generators; the effects are several SESOI
from 0 (or exactly 0), so a verdict does not hang on one draw.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from test_configs import CONF_DIR

from experiments.figures import (
    FIG3A_NOISE_FREE,
    FIG9E,
    FIG9E_STEPS,
    FIGURES,
    FIXED_PASS,
    FIXED_STEPS,
    NO_LEARNING,
    converged_step,
    learning_change,
)

SEEDS = 10
PASS = len(FIXED_PASS)


def its(errors, **per_iteration) -> list[dict]:
    """Per-iteration rows with the given tracking errors (and other keys, per iteration)."""
    rows = []
    for i, e in enumerate(errors):
        row = {"iteration": i, "tracking_error": float(e), "relative_error": 0.05}
        for key, vals in per_iteration.items():
            row[key] = vals[i]
        rows.append(row)
    return rows


def run_row(errors, converged: int | None = None, **extra) -> dict:
    return {
        "iterations": its(errors, **extra.pop("per_iteration", {})),
        "converged": int(converged is not None),
        "converged_iteration": converged,
        "sustained_iteration": None,
        "mean_tracking_error": float(np.mean(errors)),
        "step_duration_s": 3.0,
        **extra,
    }


def learning_rows(labels, drop_learning, drop_frozen, seed=0) -> dict[str, list[dict]]:
    """Per label, a learning arm whose error falls by ``drop_learning[label]`` from the first
    pass to the second and a frozen arm (same seed: the same first iteration) that falls by
    ``drop_frozen``, with per-seed noise of 0.3° on each iteration."""
    rng = np.random.default_rng(seed)
    rows: dict[str, list[dict]] = {}
    for label in labels:
        learn, frozen = [], []
        for _ in range(SEEDS):
            base = rng.uniform(2.0, 5.0, PASS)
            noise = rng.normal(0.0, 0.3, (2, 2 * PASS))
            noise[1, 0] = noise[0, 0]  # iteration 0 is the same run in both arms
            e_l = np.r_[base, base - drop_learning[label]] + noise[0]
            e_f = np.r_[base, base - drop_frozen[label]] + noise[1]
            hit = 7 if drop_learning[label] > 1 else None
            learn.append(run_row(np.abs(e_l), hit))
            frozen.append(run_row(np.abs(e_f), None))
        rows[label], rows[label + NO_LEARNING] = learn, frozen
    return rows


# ---------------------------------------------------------------- fig5, fig6
@pytest.mark.parametrize(
    ("fid", "labels"), [("fig5", "ABC"), ("fig6", ("unit 0", "unit 1", "unit 2"))]
)
def test_learning_beyond_the_frozen_model_in_every_arm_is_reproduced(fid, labels) -> None:
    fig = FIGURES[fid]
    assert [label for label, _ in fig.runs] == [
        f"{x}{arm}" for x in labels for arm in ("", NO_LEARNING)
    ]
    rows = learning_rows(labels, dict.fromkeys(labels, 2.0), dict.fromkeys(labels, 0.5))
    claim = fig.claim(rows)
    assert claim.conjunction and len(claim.primary) == 3
    assert claim.verdict == "reproduced", claim.decision
    for p, label in zip(claim.primary, labels, strict=True):
        assert p.evidence.name.startswith(f"{label}: learning effect")
        assert p.evidence.sesoi == 0.5 and p.evidence.kind == "t"
        assert p.evidence.estimate == pytest.approx(-1.5, abs=0.3)  # −2 − (−0.5)
    rates = [t for t in claim.tests if "converged" in t.name]
    assert len(rates) == 6 and not any(t.primary for t in claim.tests)  # beside, not deciding


def test_an_improvement_the_frozen_model_shows_too_is_not_learning() -> None:
    """Both arms improve alike (the virtual action does it): no learning effect. Deciding on
    the learning arm alone (last − first iterations, < 0) would say reproduced: it does not
    here; the learning arm's own change is reported beside, and it is negative."""
    labels = "ABC"
    rows = learning_rows(labels, dict.fromkeys(labels, 2.0), dict.fromkeys(labels, 2.0))
    claim = FIGURES["fig5"].claim(rows)
    assert claim.verdict in ("equivalent", "inconclusive"), claim.decision
    assert all(abs(p.evidence.estimate) < 0.3 for p in claim.primary)
    own = [t for t in claim.tests if t.name.endswith("with learning")]
    assert len(own) == 3 and all(t.result.mean_diff < -1.5 for t in own)


def test_one_design_that_does_not_learn_defeats_the_conjunction() -> None:
    labels = "ABC"
    rows = learning_rows(labels, {"A": 2.0, "B": 2.0, "C": 0.5}, dict.fromkeys(labels, 0.5))
    claim = FIGURES["fig5"].claim(rows)
    assert claim.verdict != "reproduced"
    assert claim.decision.roles[:2] == ("for", "for") and claim.decision.roles[2] != "for"
    worse = learning_rows(labels, {"A": 2.0, "B": 2.0, "C": -1.0}, dict.fromkeys(labels, 0.5))
    assert FIGURES["fig5"].claim(worse).verdict == "contradicted"  # C worsens with learning


def test_the_learning_change_compares_the_last_pass_with_the_first() -> None:
    row = run_row([5, 5, 5, 5, 5, 1, 1, 1, 1, 3])
    assert learning_change(row, 5, 5) == pytest.approx(1.4 - 5.0)
    assert math.isnan(learning_change(run_row([1.0, 2.0]), 5, 5))  # a run cut short


def composed(overrides) -> dict:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


@pytest.mark.parametrize("fid", ["fig5", "fig6"])
def test_every_arm_runs_the_one_fixed_reference_and_each_has_its_frozen_twin(fid) -> None:
    """Real Hydra composition of every run: one reference for every design/unit and arm (a
    repeated pass), the frozen arm differing from its learning arm in loop.learn only."""
    fig = FIGURES[fid]
    cfgs = {label: composed([*fig.common, *ov, "seed=3"]) for label, ov in fig.runs}
    for label, cfg in cfgs.items():
        assert cfg["reference"]["name"] == "steps"
        assert cfg["reference"]["values"] == list(FIXED_STEPS)
        assert cfg["loop"]["learn"] is (not label.endswith(NO_LEARNING))
    assert FIXED_STEPS[:PASS] == FIXED_STEPS[PASS:]
    for label in [x for x in cfgs if not x.endswith(NO_LEARNING)]:
        a, b = cfgs[label], cfgs[label + NO_LEARNING]
        b["loop"]["learn"] = True
        assert a == b, label
    assert max(FIXED_STEPS) <= 110.0  # within what actuator A reaches (127° at 120 kPa)


# ---------------------------------------------------------------- fig3a
def fig3a_rows(over_at_hit: float, over_final: float, hit_every: int = 1) -> dict:
    rng = np.random.default_rng(3)
    rows: dict[str, list[dict]] = {}
    for label in ("PMOLOC", FIG3A_NOISE_FREE):
        runs = []
        for s in range(SEEDS):
            hit = 4 if s % hit_every == 0 else None
            over = rng.lognormal(0, 0.3, 10) * over_final
            settle = np.full(10, 2.6)
            if hit is not None:
                over[hit] = over_at_hit * rng.uniform(0.5, 1.5)
                settle[hit] = rng.uniform(0.4, 1.0)
            rel = [0.005 if i == hit else 0.05 for i in range(10)]
            runs.append(
                run_row(
                    np.full(10, 2.0),
                    hit,
                    overshoot_pct=float(over[-1]),
                    settling_time_s=float(settle[-1]),
                    per_iteration={
                        "overshoot_pct": list(over),
                        "settling_time_s": list(settle),
                        "relative_error": rel,
                    },
                )
            )
        rows[label] = runs
    return rows


def test_fig3a_decides_on_the_converged_step_not_the_final_one() -> None:
    """Small overshoot where tracking converged, a large one on the (unconverged) final step:
    reproduced (deciding on the final step would contradict it)."""
    claim = FIGURES["fig3a"].claim(fig3a_rows(over_at_hit=1.0, over_final=15.0))
    assert claim.verdict == "reproduced", claim.decision
    over, settle = claim.primary
    assert over.evidence.estimate == pytest.approx(1.0 - 5.0, abs=0.5)
    assert settle.evidence.estimate < -1.0
    former = [t for t in claim.tests if "final step" in t.name]
    assert former and former[0].result.estimate > 5.0  # the old reading, beside
    assert any(FIG3A_NOISE_FREE in t.name for t in claim.tests)
    flipped = FIGURES["fig3a"].claim(fig3a_rows(over_at_hit=15.0, over_final=1.0))
    assert flipped.verdict == "contradicted"


def test_fig3a_counts_the_seeds_that_never_converged() -> None:
    claim = FIGURES["fig3a"].claim(fig3a_rows(over_at_hit=1.0, over_final=15.0, hit_every=2))
    assert claim.primary[0].evidence.n == 5
    assert "PMOLOC: 5 of 10 seeds never converged and 0 converged only on steps under 2°" in (
        claim.note
    )


def test_converged_step_is_the_first_iteration_below_tolerance_with_a_defined_step() -> None:
    rel = [0.5, 0.005, 0.02, 0.009]
    row = run_row([3, 2, 1, 1], 1, per_iteration={"overshoot_pct": [9.0, 1.5, 0.0, 3.0]})
    for it, r in zip(row["iterations"], rel, strict=True):
        it["relative_error"] = r
    assert converged_step(row)["overshoot_pct"] == 1.5
    assert converged_step(run_row([3, 2, 1], None)) is None
    row["iterations"][1]["overshoot_pct"] = None  # a zero-size step: no overshoot
    assert converged_step(row)["overshoot_pct"] == 3.0  # the next one below ε, not iteration 2
    row["iterations"][3]["relative_error"] = 0.2
    assert converged_step(row) is None  # converged only on a zero-size step


def test_fig3a_counts_the_seeds_that_converged_only_on_a_zero_size_step() -> None:
    rows = fig3a_rows(over_at_hit=1.0, over_final=15.0)
    for run in rows["PMOLOC"][:3]:
        run["iterations"][4]["overshoot_pct"] = None
    claim = FIGURES["fig3a"].claim(rows)
    assert claim.primary[0].evidence.n == 7
    assert "PMOLOC: 0 of 10 seeds never converged and 3 converged only on steps under 2°" in (
        claim.note
    )


def test_fig3a_runs_the_noise_free_surrogate_beside() -> None:
    fig = FIGURES["fig3a"]
    (_, a), (label, b) = fig.runs
    assert label == FIG3A_NOISE_FREE and a == () and b == ("plant.sample=false",)
    cfg = composed([*fig.common, *b])
    assert cfg["plant"]["name"] == "gp_surrogate" and cfg["plant"]["sample"] is False


# ---------------------------------------------------------------- fig3c
def fig3c_rows(ss_lo: float, ss_mid: float, over_lo: float) -> dict:
    rng = np.random.default_rng(5)
    rows = {}
    for label, ss, over in (
        ("λ=0.01", ss_lo, over_lo),
        ("λ=0.1", ss_mid, 4.0),
        ("λ=0.3", ss_mid, 12.0),
    ):
        runs = []
        for _ in range(SEEDS):
            o = np.abs(rng.normal(over, 0.3 + 0.1 * over, 10))
            st = np.abs(rng.normal(ss, 0.2, 10))
            runs.append(
                run_row(
                    np.full(10, 3.0),
                    None,
                    overshoot_pct=float(o[-1]),
                    final_tracking_error=3.0 + rng.normal(0, 0.2),
                    per_iteration={"overshoot_pct": list(o), "steady_state_error": list(st)},
                )
            )
        rows[label] = runs
    return rows


def test_fig3c_is_the_conjunction_of_the_papers_three_statements() -> None:
    claim = FIGURES["fig3c"].claim(fig3c_rows(ss_lo=3.0, ss_mid=0.5, over_lo=0.3))
    assert claim.conjunction and len(claim.primary) == 3
    assert claim.verdict == "reproduced", claim.decision
    ss, none, slope = claim.primary
    assert "steady-state" in ss.evidence.name and ss.evidence.estimate == pytest.approx(
        2.5, abs=0.3
    )
    assert none.evidence.kind == "signflip" and "overshoot" in none.evidence.name
    assert none.evidence.estimate == pytest.approx(0.3 - 2.0, abs=0.3)
    # an overshoot shown inside (0, 2) points is "no overshoot", not negligible
    assert math.isnan(none.evidence.p_equivalence) and claim.decision.roles[1] == "for"
    assert "slope" in slope.evidence.name


def test_fig3c_an_offset_without_the_no_overshoot_part_is_not_reproduced() -> None:
    overshooting = FIGURES["fig3c"].claim(fig3c_rows(ss_lo=3.0, ss_mid=0.5, over_lo=8.0))
    assert overshooting.verdict == "contradicted"
    assert overshooting.decision.roles[1] == "against"
    no_offset = FIGURES["fig3c"].claim(fig3c_rows(ss_lo=0.5, ss_mid=0.5, over_lo=0.3))
    assert no_offset.verdict != "reproduced" and no_offset.decision.roles[0] != "for"


# ---------------------------------------------------------------- fig9e
def fig9e_rows(first: float, last: float, frozen_last: float) -> dict:
    rng = np.random.default_rng(9)
    n = len(FIG9E_STEPS)
    rows: dict[str, list[dict]] = {FIG9E: [], FIG9E + NO_LEARNING: []}
    for _ in range(SEEDS):
        for label, end in ((FIG9E, last), (FIG9E + NO_LEARNING, frozen_last)):
            e = np.linspace(first, end, n) + rng.normal(0, 0.3, n)
            rows[label].append(run_row(np.abs(e), None))
    return rows


def test_fig9e_compares_the_same_targets_first_and_last() -> None:
    fig = FIGURES["fig9e"]
    assert FIG9E_STEPS[:2] == FIG9E_STEPS[-2:] and min(FIG9E_STEPS) > 60.0
    for _, ov in fig.runs:
        cfg = composed([*fig.common, *ov])
        assert cfg["reference"]["values"] == list(FIG9E_STEPS)
    claim = fig.claim(fig9e_rows(first=10.0, last=2.0, frozen_last=9.0))
    assert claim.verdict == "reproduced", claim.decision
    assert claim.primary[0].evidence.estimate < -6.0
    beside = [t for t in claim.tests if "learning effect" in t.name]
    assert beside and beside[0].result.estimate < -5.0
    flat = fig.claim(fig9e_rows(first=5.0, last=5.0, frozen_last=5.0))
    assert flat.verdict != "reproduced"
