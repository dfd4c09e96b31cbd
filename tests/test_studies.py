"""The mechanism studies (experiments/studies/) and the paper's protocol of the figures:
listed entries, the finding's sentence on synthetic results, a smoke run of every study, Fig. 9b's
random and grid rows."""

from __future__ import annotations

import copy
import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest
from shared import new_store

from experiments.__main__ import main as experiments_main
from experiments.figures import FIGURES, PAPER, primary
from experiments.reports import parse_header
from experiments.results import Task
from experiments.runner import compose_run, run_figures, shared_runs
from experiments.studies import ENTRIES, STUDIES, finding
from pmoloc.analysis.verdicts import WORDS as VERDICTS
from pmoloc.tracking import runcache


@functools.cache
def _composed(overrides: tuple[str, ...]) -> dict:
    """``compose_run(overrides)`` once per distinct list in the module: the protocol test and
    the sharing test compose the same figure runs (a composition costs ~0.1 s of CPU)."""
    return compose_run(list(overrides))


def run_config(overrides) -> dict:
    """The resolved config of ``overrides`` (a copy: the caller's to change)."""
    return copy.deepcopy(_composed(tuple(overrides)))


def test_studies_are_entries_of_the_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert experiments_main(["list"]) == 0
    out = capsys.readouterr().out
    assert {"study-cost", "study-sigma", "study-lambda", "study-ilmpc", "study-small-data"} <= set(
        STUDIES
    )
    for sid, study in STUDIES.items():
        assert sid in out and sid in ENTRIES and ENTRIES[sid].study is study
        assert study.seeds >= 5
    assert list(ENTRIES)[: len(FIGURES)] == list(FIGURES)


def _cmp(diff: float, spread: float = 0.1):
    """A condition's deciding test: tracking-error differences over 8 seeds, mean ``diff``."""
    noise = np.linspace(-spread, spread, 8)
    return primary("error", "d", diff + noise, "less", 10.0)


def test_finding_says_where_the_claim_holds_where_it_is_reversed_and_the_rest() -> None:
    cells = [
        [("N=10, latent", _cmp(-1.0)), ("N=10, total", _cmp(0.0, 2.0))],
        [("N=120, latent", _cmp(0.8)), ("N=120, total", _cmp(0.01, 0.1))],
    ]
    f = finding("the saturating cost tracks better", "sat − quad, error (°), < 0", cells, "°")
    assert f.verdict == "mixed"  # surviving conditions point both ways
    assert f.verdicts == (("reproduced", "inconclusive"), ("contradicted", "equivalent"))
    assert f.decision.roles == ("for", "open", "against", "equivalent")
    s = f.sentence
    assert s.startswith(
        "The paper's claim that the saturating cost tracks better holds under 1 "
        "of the 4 tried conditions (sat − quad, error (°), < 0; Holm over the 4 "
        "conditions, SESOI ±0.5°): N=10, latent (-1.00°"
    )
    assert "reversed under N=120, latent (+0.80°" in s and "1 show an effect within ±SESOI" in s
    assert "the other 1 decide nothing" in s and "N=10, total (" not in s and s.endswith(".")
    np.testing.assert_allclose(f.estimate, [[-1.0, 0.0], [0.8, 0.01]], atol=1e-12)
    assert np.all(f.ci_low <= f.estimate) and np.all(f.estimate <= f.ci_high)
    q = f.decision.adjusted_p[0]
    assert f"Holm p = {q:.3g}" in s


def test_finding_when_the_claim_is_only_reversed_or_nowhere_decided() -> None:
    f = finding("X", "t", [[("a", _cmp(0.9)), ("b", _cmp(0.0, 2.0))]])
    assert f.verdict == "contradicted"
    assert "holds under none of the 2 tried conditions" in f.sentence
    assert "reversed under a (+0.90" in f.sentence and "the other 1 decide nothing" in f.sentence
    f = finding("X", "t", [[("a", _cmp(0.3, 2.0)), ("b", _cmp(-0.1, 1.0))]])
    assert f.verdict == "inconclusive"
    assert "holds under none of the 2 tried conditions" in f.sentence
    assert "2 decide nothing" in f.sentence and "reversed" not in f.sentence
    f = finding("X", "t", [[("a", _cmp(0.01, 0.1)), ("b", _cmp(-0.02, 0.1))]])
    assert f.verdict == "equivalent" and "2 show an effect within ±SESOI" in f.sentence


def test_a_lone_raw_hit_does_not_survive_holm_over_the_conditions() -> None:
    """One condition at raw p ≈ 0.03 among 12: reproduced alone, not after Holm (the former
    any-condition rule called such a study reproduced)."""
    z = np.linspace(-1.0, 1.0, 10)
    hit = primary("error", "d", -0.8 + z / z.std(ddof=1), "less", 10.0)  # t = 2.53, 9 df
    assert 0.05 / 12 < hit.evidence.p_value < 0.05
    assert finding("X", "t", [[("hit", hit)]]).verdict == "reproduced"
    rest = [[(f"c{i}", _cmp(0.0, 2.0))] for i in range(11)]
    f = finding("X", "t", [[("hit", hit)], *rest])
    assert f.decision.roles[0] == "open" and f.verdict == "inconclusive"
    assert f.decision.adjusted_p[0] == min(1.0, 12 * hit.evidence.p_value)


def _row(err: float, overshoot: float = 3.0) -> dict:
    return {
        "mean_tracking_error": err,
        "overshoot_pct": overshoot,
        "final_tracking_error": err,
        "iterations": [{"tracking_error": err}] * 5,
    }


def test_study_cost_judges_every_condition_from_its_own_runs() -> None:
    """Synthetic rows: the saturating cost is better in one condition only; the finding names
    exactly that condition."""
    study = STUDIES["study-cost"]
    rng = np.random.default_rng(0)
    rows = {}
    for r, _ in study.rows:
        for c, _ in study.cols:
            base = 3.0 + rng.normal(0, 0.5, 6)
            better = (r, c) == (study.rows[0][0], study.cols[0][0])
            rows[study.label(r, c, "quadratic")] = [_row(b) for b in base]
            rows[study.label(r, c, "saturating")] = [
                _row(b - (1.0 if better else 0.0) + 0.05 * (-1) ** k) for k, b in enumerate(base)
            ]
    claim = study.judge(rows)
    assert claim.verdict == "reproduced"
    where = f"{study.rows[0][0]}, {study.cols[0][0]} (-1.00°"
    assert f"holds under 1 of the {len(study.rows) * len(study.cols)}" in claim.finding.sentence
    assert where in claim.finding.sentence
    assert len(claim.primary) == len(study.rows) * len(study.cols)
    assert not any(t.primary for t in claim.tests)
    assert study.identical_columns(rows) == []
    (c0, _), (c1, _) = study.cols[:2]
    for r, _ in study.rows:  # the second column a copy of the first: it changed nothing
        for a, _ in study.arms:
            rows[study.label(r, c1, a)] = rows[study.label(r, c0, a)]
    assert study.identical_columns(rows) == [(c0, c1, [r for r, _ in study.rows])]


def _mini(sid: str):
    """The study on its first row and column (the full grid is the committed report's)."""
    study = STUDIES[sid]
    return dataclasses.replace(study, rows=study.rows[:1], cols=study.cols[:1]).figure()


@pytest.fixture(scope="module")
def smoke_run_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run cache shared by the smoke runs of this module: study-lambda's smoke test and the
    held-out test explore the same runs (same configs, seeds 0-1), computed once; no assertion
    here counts computed runs or cache hits, and a run read back is the run computed."""
    return tmp_path_factory.mktemp("run-cache")


def smoke_study(sid: str, tmp_path: Path, cache: Path):
    """``sid`` in smoke mode at 2 seeds, one worker, into a fresh store under ``tmp_path`` and
    the module's run cache: the store's URI and the study's result."""
    uri = new_store(tmp_path / "mlflow.db")
    (res,) = run_figures(
        [sid],
        ["smoke=true", f"mlflow.tracking_uri={uri}"],
        tmp_path / "out",
        seeds=2,
        jobs=1,
        cache=cache,
    )
    return uri, res


@pytest.mark.parametrize("sid", list(STUDIES))
def test_every_study_runs_in_smoke_mode_and_writes_report_heatmap_and_finding(
    sid: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, smoke_run_cache: Path
) -> None:
    monkeypatch.setitem(ENTRIES, sid, _mini(sid))
    uri, res = smoke_study(sid, tmp_path, smoke_run_cache)
    assert res.claim is not None and res.claim.verdict in VERDICTS, res.failed
    source = STUDIES[sid].source  # "The paper's claim", or "The hypothesis" beyond the paper
    assert res.claim.finding.sentence.startswith(f"{source} that ")
    report = (tmp_path / "out" / f"{sid}.md").read_text()
    assert f"**Finding ({res.claim.verdict}).** {res.claim.finding.sentence}" in report
    assert parse_header(report)["seeds"] == "0-1" and parse_header(report)["smoke"] != "no"
    assert "### Conditions" in report and "[95 % CI]" in report
    assert "**Below the 10-seed floor: underpowered.** This study runs at n = 2 seeds" in report
    assert "### Held-out confirmation (fresh seeds)" in report
    if STUDIES[sid].budget is not None:  # the budget-scaled arms, their own family, beside
        assert "### Search budget scaled with the horizon" in report
        assert "**Scaled budget (" in report and "A, sines: H=10, 640 samples − H=10" in report
    if STUDIES[sid].also is not None:  # a second claim on the same runs: its own sentence
        also = "**Also tested on the same runs (reported beside, not deciding).** "
        assert also + res.claim.note in report and res.claim.note.startswith(source)
    assert (tmp_path / "out" / sid / f"{sid}.png").stat().st_size > 5000
    summary = (tmp_path / "out" / "summary.md").read_text()
    section = "## Beyond the paper" if STUDIES[sid].beyond else "## Mechanism studies"
    assert section in summary and f"[{sid}]({sid}.md)" in summary
    assert res.claim.finding.sentence in summary


def test_pmoloc_runs_of_the_figures_use_the_papers_protocol_and_baselines_are_untouched() -> None:
    for fig in FIGURES.values():
        for label, overrides in fig.runs:
            cfg = run_config([*fig.common, *overrides])["controller"]
            if cfg["name"] in ("pilco", "pilco_fast", "ilmpc"):
                assert "candidates" not in cfg and "variance" not in cfg, (fig.id, label)
                continue
            assert cfg["variance"] == "latent", (fig.id, label)
            expected = "grid" if label.endswith(", grid") else "random"
            assert cfg["candidates"] == expected, (fig.id, label)
    assert set(PAPER) == {"++controller.candidates=random", "++controller.variance=latent"}


def _m_rows(random_err, grid_err) -> dict:
    rows = {}  # noise varies with M too: equal slopes in every seed would decide nothing
    for kind, errs in (("random", random_err), ("grid", grid_err)):
        for m, e in zip((12, 120, 1200), errs, strict=True):
            rows[f"M={m}, {kind}"] = [
                {"mean_tracking_error": e + 0.1 * np.sin(s + m), "compute_time_s": 1.0 + s}
                for s in range(6)
            ]
    return rows


def test_fig9b_has_random_and_grid_rows_and_the_claim_is_judged_on_the_random_ones() -> None:
    fig = FIGURES["fig9b"]
    labels = [label for label, _ in fig.runs]
    assert labels == [f"M={m}, {k}" for k in ("random", "grid") for m in (12, 120, 1200)]
    assert set(fig.paper) == {"M=12, random", "M=120, random", "M=1200, random"}
    holds = fig.claim(_m_rows((10.0, 4.0, 2.5), (3.0, 3.0, 3.0)))
    assert holds.verdict == "reproduced"
    flat = fig.claim(_m_rows((3.0, 3.0, 3.0), (10.0, 4.0, 2.5)))
    assert flat.verdict == "equivalent"  # the slopes are shown within ±SESOI
    grid_tests = [t for t in flat.tests if "grid" in t.name]
    assert grid_tests and not any(t.primary for t in grid_tests)
    assert any(t.result.verdict == "reproduced" for t in grid_tests)  # reported beside


def test_runs_shared_by_several_figures_are_found_from_their_identities() -> None:
    """fig9a PMOLOC, fig9b M=120 random, fig9c PMOLOC and fig9d saturating are one set of
    runs; fig3a, fig3b σc=0.1 and fig3c λ=0.1 another: found by composing them. fig5's A runs
    a fixed reference of its own: it shares none of them."""
    tasks = []
    for fid in ("fig3a", "fig3b", "fig3c", "fig5", "fig9a", "fig9b", "fig9c", "fig9d"):
        fig = FIGURES[fid]
        for label, overrides in fig.runs:
            cfg = run_config([*fig.common, *overrides])
            assert cfg["seed"] == 0  # the default seed: the runs' identities at seed 0
            tasks.append(
                Task(fid, label, (), 0, "", "", False, identity=runcache.identity(cfg).as_dict())
            )
    shared = shared_runs(tasks)
    assert sorted(shared["fig9a"]["PMOLOC"]) == [
        "fig9b: M=120, random",
        "fig9c: PMOLOC",
        "fig9d: saturating",
    ]
    assert sorted(shared["fig3a"]["PMOLOC"]) == ["fig3b: σc=0.1", "fig3c: λ=0.1"]
    assert "fig5" not in shared and "fig9a: PMOLOC" in shared["fig9d"]["saturating"]
    assert "PILCO" not in shared.get("fig9a", {}) and "quadratic" not in shared["fig9d"]


def _synthetic_row(rng: np.random.Generator, seed: int) -> dict:
    """A run's summary with every metric a claim reads (random, positive, seeded)."""
    its = [
        {
            "tracking_error": float(rng.gamma(4.0, 1.0)),
            "relative_error": float(rng.uniform(0.0, 0.1)),
            "num_data": 10 + 5 * i,
        }
        for i in range(6)
    ]
    hit = int(rng.integers(0, 6)) if rng.random() < 0.6 else None
    return {
        "seed": seed,
        "mean_tracking_error": float(rng.gamma(4.0, 1.0)),
        "final_tracking_error": float(rng.gamma(3.0, 1.0)),
        "overshoot_pct": float(rng.lognormal(1.0, 0.8)),
        "settling_time_s": float(rng.uniform(0.2, 2.5)),
        "step_duration_s": 3.0,
        "converged": int(hit is not None),
        "converged_iteration": hit,
        "sustained_iteration": hit if rng.random() < 0.5 else None,
        "compute_time_s": float(rng.uniform(1, 2)),
        "policy_time_s": float(rng.uniform(1, 2)),
        "model_rmse_deg_mean": float(rng.uniform(0.3, 0.6)),
        "iterations": its,
    }


@pytest.mark.parametrize("fid", list(ENTRIES))
def test_every_claim_decides_by_declared_sesois_and_the_metrics_decider(fid: str) -> None:
    """Every figure and study: each deciding test has a SESOI > 0 with a rationale and its
    metric's decider (sign-flip for overshoot and settling, log-rank for iterations to ε, the
    exact binomial for rates, t for tracking errors); fig3a, fig3c, fig5, fig6 are
    conjunctions."""
    rng = np.random.default_rng(7)
    fig = ENTRIES[fid]
    rows = {label: [_synthetic_row(rng, s) for s in range(10)] for label, _ in fig.runs}
    claim = fig.claim(rows)
    assert claim.primary and claim.verdict in VERDICTS
    assert len(claim.decision.adjusted_p) == len(claim.primary)
    assert claim.conjunction == (fid in ("fig3a", "fig3c", "fig5", "fig6"))
    for p in claim.primary:
        e = p.evidence
        assert e.sesoi > 0 and len(p.rationale) > 20 and p.decider, e.name
        if "overshoot" in e.name or "settling" in e.name or "relative error" in e.name:
            assert e.kind == "signflip" and "sign-flip" in p.decider, e.name
        elif "iterations to ε" in e.name:
            assert e.test.startswith("log-rank") and "censored" in p.decider, e.name
        elif "converged" in e.name:
            assert e.kind == "rate" and "binomial" in p.decider, e.name
        elif "tracking error" in e.name or "error of the last" in e.name:
            assert e.kind == "t" and p.unit.startswith("°"), e.name
    if fig.study is None:
        assert claim.paper.startswith(("Fig.", "Table I"))


# ---------------------------------------------------------------- held-out confirmation
def _lambda_rows(effects: dict[tuple[str, str], float], seeds: int, seed: int) -> dict:
    """Synthetic rows of study-lambda: per condition, λ=0.01's final error minus λ=0.1's is
    ``effects`` (default 0) plus seeded noise of SD 0.3°."""
    study = STUDIES["study-lambda"]
    rng = np.random.default_rng(seed)
    rows = {}
    for r, c in study.conditions():
        base = 2.0 + rng.normal(0.0, 0.5, seeds)
        d = effects.get((r, c), 0.0) + rng.normal(0.0, 0.3, seeds)
        rows[study.label(r, c, "λ=0.1")] = [_row(b) for b in base]
        rows[study.label(r, c, "λ=0.01")] = [_row(b + x) for b, x in zip(base, d, strict=True)]
    return rows


def test_held_out_stage_confirms_exactly_the_surviving_conditions() -> None:
    """Two conditions for the claim and one against survive Holm in the exploration; the
    held-out figure runs exactly their arms at seeds 1000.., and the confirmation says which
    replicate (one of the three here: the others' effects vanish on the fresh seeds)."""
    study = STUDIES["study-lambda"]
    conds = study.conditions()
    effects = {conds[0]: 2.0, conds[3]: 1.5, conds[4]: -2.0}
    claim = study.judge(_lambda_rows(effects, 10, 0))
    survivors = study.survivors(claim)
    assert survivors == [(conds[0], "for"), (conds[3], "for"), (conds[4], "against")]
    fig = study.confirmation_figure([c for c, _ in survivors])
    assert fig.seed_start == 1000 and fig.seeds == study.confirm_seeds >= 10
    assert [label for label, _ in fig.runs] == [
        study.label(r, c, a) for r, c in (conds[0], conds[3], conds[4]) for a, _ in study.arms
    ]
    grid = dict(study.figure().runs)  # the same overrides as the exploration's runs
    assert all(grid[label] == ov for label, ov in fig.runs)
    held = _lambda_rows({conds[0]: 2.0}, 10, 1)  # only the first effect is real
    conf = study.confirm(claim, {label: held[label] for label, _ in fig.runs}, range(1000, 1010))
    assert conf.conditions == (conds[0], conds[3], conds[4])
    assert conf.explored == ("for", "for", "against")
    assert conf.replicated == (True, False, False)
    assert conf.word == "partly replicates"
    assert len(conf.finding.decision.adjusted_p) == 3  # Holm over the confirmed ones only
    s = conf.sentence()
    assert s.startswith("1 of the 3 surviving condition(s) replicate at seeds 1000-1009")
    assert f"{conds[0][0]}, {conds[0][1]} (for → for" in s
    # every effect real on the fresh seeds: it replicates
    held = _lambda_rows(effects, 10, 2)
    conf = study.confirm(claim, {label: held[label] for label, _ in fig.runs}, range(1000, 1010))
    assert conf.replicated == (True, True, True) and conf.word == "replicates"


def test_a_study_with_no_surviving_condition_confirms_nothing() -> None:
    study = STUDIES["study-lambda"]
    claim = study.judge(_lambda_rows({}, 10, 3))
    assert study.survivors(claim) == []
    conf = study.confirm(claim)
    assert conf.finding is None and conf.conditions == () and conf.replicated == ()
    assert conf.word == "nothing to confirm" and "nothing to confirm" in conf.sentence()


class _ConfirmFirst:
    """A study whose first condition always counts as surviving (to run the held-out stage
    in smoke mode, where 2 seeds decide nothing)."""

    def __init__(self, study) -> None:
        self.study = study

    def figure(self):
        import experiments.studies as studies

        cls = type(
            "AlwaysFirst",
            (studies.Study,),
            {"survivors": lambda s, claim: [(s.conditions()[0], "for")]},
        )
        fields = {f.name: getattr(self.study, f.name) for f in dataclasses.fields(self.study)}
        return cls(**fields).figure()


def test_the_seed_offset_reaches_the_held_out_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, smoke_run_cache: Path
) -> None:
    """The held-out stage runs at seeds 1000, 1001 (smoke: 2), each its own identity (the
    seed is in the config), and the report has the held-out section and its runs."""
    sid = "study-lambda"
    study = dataclasses.replace(
        STUDIES[sid], rows=STUDIES[sid].rows[:1], cols=STUDIES[sid].cols[:1]
    )
    monkeypatch.setitem(ENTRIES, sid, _ConfirmFirst(study).figure())
    _, res = smoke_study(sid, tmp_path, smoke_run_cache)
    assert res.claim is not None, res.failed
    conf = res.confirmation
    assert conf.seeds == (1000, 1001) and conf.conditions == (study.conditions()[0],)
    for label, rows in res.held_rows.items():
        assert [r["seed"] for r in rows] == [1000, 1001], label
    for label, rows in res.rows.items():
        assert [r["seed"] for r in rows] == [0, 1], label
    held_keys = {k for ks in res.depends["held_out"]["runs"].values() for k in ks}
    explored_keys = {k for ks in res.depends["runs"].values() for k in ks}
    assert len(held_keys) == 4 and not held_keys & explored_keys
    report = (tmp_path / "out" / f"{sid}.md").read_text()
    assert "### Held-out confirmation (fresh seeds)" in report
    assert f"**Held-out confirmation: {conf.word}.**" in report
    assert "seeds 1000-1001 (n = 2)" in report
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert f"| {conf.word} | 0-1 |" in summary  # the held-out column of the studies' table
    runs = tmp_path / "out" / sid / "held-out"
    assert sorted(p.name for p in runs.glob("*/seed*")) == [
        "seed1000",
        "seed1000",
        "seed1001",
        "seed1001",
    ]


def test_the_scaled_budget_arms_have_h_times_the_base_samples() -> None:
    """study-horizon's scaled arms: samples and elites H × the fixed budget (whose values
    are the controller config's), on A's three references only, beside the grid."""
    from experiments.studies import BASE_ELITES, BASE_SAMPLES

    study = STUDIES["study-horizon"]
    b = study.budget
    fixed = compose_run(["actuator=A", "controller=pmoloc_mpc"])["controller"]
    assert (fixed["samples"], fixed["elites"]) == (BASE_SAMPLES, BASE_ELITES)
    fig = study.figure()
    runs = dict(fig.runs)
    grid = len(study.rows) * len(study.cols) * len(study.arms)
    assert [label for label, _ in fig.runs[:grid]] == [
        study.label(r, c, a) for r, _ in study.rows for c, _ in study.cols for a, _ in study.arms
    ]
    scaled = fig.runs[grid:]
    assert len(scaled) == len(study.cols) * len(b.arms) and b.rows == ("A",)
    for label, ov in scaled:
        assert label.startswith("A · ")
        cfg = compose_run([*fig.common, *ov])["controller"]
        h = cfg["horizon"]
        assert h in (3, 10)
        assert cfg["samples"] == h * BASE_SAMPLES and cfg["elites"] == h * BASE_ELITES
        assert cfg["iterations"] == fixed["iterations"]
        same_h = runs[label.rsplit(" · ", 1)[0] + f" · H={h}"]
        assert compose_run([*fig.common, *same_h])["controller"]["samples"] == BASE_SAMPLES


def test_studies_run_at_ten_seeds_or_say_why_not() -> None:
    from experiments.studies import MIN_SEEDS

    for sid, study in STUDIES.items():
        assert study.confirm_seeds >= MIN_SEEDS, sid
        if study.seeds < MIN_SEEDS:
            assert sid in ("study-horizon", "study-propagation") and "compute" in study.cost_note
    for sid in (
        "study-sigma",
        "study-lambda",
        "study-history",
        "study-horizon",
        "study-propagation",
    ):
        assert STUDIES[sid].seeds >= MIN_SEEDS


def test_runs_shared_at_some_seeds_only_are_named_with_those_seeds() -> None:
    """An entry at 10 seeds whose first 5 runs are another's (at 5 seeds): both name the
    sharing, the larger one with the seeds it shares."""

    def task(fid: str, label: str, seed: int, key: str) -> Task:
        return Task(fid, label, (), seed, "", "", False, identity={"key": key})

    tasks = [task("fig3b", "σc=0.1", s, f"k{s}") for s in range(10)]
    tasks += [task("study-sigma", "N=120 · latent · σc=0.1", s, f"k{s}") for s in range(5)]
    tasks += [task("fig3b", "σc=1.0", s, f"other{s}") for s in range(10)]
    shared = shared_runs(tasks)
    assert shared["fig3b"] == {"σc=0.1": ["study-sigma: N=120 · latent · σc=0.1 (seeds 0-4)"]}
    assert shared["study-sigma"] == {"N=120 · latent · σc=0.1": ["fig3b: σc=0.1"]}
