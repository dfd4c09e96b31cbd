"""Run identities, the run cache and freshness by dependency: what a run's identity is made
of, that a cached figure computes nothing and gives the same report, that check-reports
stales exactly the reports whose runs' code changed, and the figure runner's process pool and
one-line errors under signals."""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pytest
from shared import new_store

from experiments.__main__ import main as experiments_main
from experiments.figures import FIGURES
from experiments.reports import DEPENDS, check_reports, depends_digest
from experiments.runner import CONF_DIR, compose_run, compose_seeds, run_figures
from pmoloc.tracking import runcache
from pmoloc.tracking.runcache import RunCache

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------- identity
def test_a_docstring_or_comment_changes_no_module_hash_and_code_does(tmp_path: Path) -> None:
    pkg = tmp_path / "pmoloc"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    src = (
        '"""Module doc."""\n\nK = 1  # a comment\n\n\ndef f(x):\n    """Doc."""\n    return K * x\n'
    )
    (pkg / "m.py").write_text(src)
    before = runcache.module_hash("pmoloc.m", tmp_path)
    (pkg / "m.py").write_text(
        src.replace("Module doc.", "Other words, longer.")
        .replace("# a comment", "# another")
        .replace('"""Doc."""', "")
    )
    assert runcache.module_hash("pmoloc.m", tmp_path) == before
    (pkg / "m.py").write_text(src.replace("K = 1", "K = 2"))
    assert runcache.module_hash("pmoloc.m", tmp_path) != before


def test_the_import_closure_follows_lazy_and_relative_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "pmoloc"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("import numpy\n\ndef f():\n    from pmoloc.sub import b\n")
    (pkg / "sub" / "b.py").write_text("from . import c\n")
    (pkg / "sub" / "c.py").write_text("X = 1\n")
    (pkg / "unused.py").write_text("X = 1\n")
    assert runcache.closure(["pmoloc.a"], tmp_path) == (
        "pmoloc",
        "pmoloc.a",
        "pmoloc.sub",
        "pmoloc.sub.b",
        "pmoloc.sub.c",
    )


def test_only_pilco_runs_depend_on_the_pilco_controller() -> None:
    pilco = runcache.identity(compose_run(["controller=pilco"]))
    pmoloc = runcache.identity(compose_run(["controller=pmoloc"]))
    ilmpc = runcache.identity(compose_run(["controller=ilmpc"]))
    assert "pmoloc.controllers.pilco.controller" in pilco.modules
    assert "pmoloc.controllers.pilco.controller" not in pmoloc.modules | ilmpc.modules
    assert (
        "pmoloc.controllers.ilmpc" in ilmpc.modules and "pmoloc.analysis.plots" not in pilco.modules
    )
    assert {"pmoloc.loop", "pmoloc.runner", "pmoloc.models.gp"} <= set(pmoloc.modules)


def test_identity_covers_seed_config_and_data_but_not_where_runs_are_logged() -> None:
    a = compose_run(["plant=gp_surrogate", "seed=0"])
    ident = runcache.identity(a)
    assert set(ident.data) == {"data/A/D1.csv", "data/A/D1.gp.json", "data/A/D2.csv"}
    assert runcache.identity({**a, "mlflow": {"experiment": "x"}}).key == ident.key
    assert runcache.identity({**a, "seed": 1}).key != ident.key
    other = runcache.combine(ident.config, ident.modules, {**ident.data, "data/A/D1.csv": "0"})
    assert other != ident.key
    assert runcache.identity(compose_run(["seed=0"])).data == {}


def test_one_composition_per_run_gives_the_configs_of_seed_overrides() -> None:
    from hydra import initialize_config_dir

    ov = FIGURES["fig9a"].runs[1][1] + FIGURES["fig9a"].common
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfgs, choices = compose_seeds(ov, [0, 3])
    assert cfgs == [compose_run([*ov, "seed=0"]), compose_run([*ov, "seed=3"])]
    assert choices["controller"] == "pilco"
    assert "conf/controller/pilco.yaml" in runcache.conf_files(choices, CONF_DIR)
    fast = runcache.conf_files({**choices, "controller": "pilco_fast"}, CONF_DIR)
    assert {"conf/controller/pilco.yaml", "conf/controller/pilco_fast.yaml"} <= set(fast)


# ---------------------------------------------------------------- the cache
def _put(directory: str, key: str, n: int, results) -> None:
    import numpy as np

    ok = RunCache(directory).put(key, {"identity": {"key": key}, "n": n}, {"t": np.arange(n)})
    results.put(ok)


@pytest.mark.process
def test_the_cache_stores_once_under_concurrent_writers(tmp_path: Path) -> None:
    key = "ab" + "0" * 62
    ctx = multiprocessing.get_context("spawn")
    results = ctx.Queue()
    procs = [ctx.Process(target=_put, args=(str(tmp_path), key, n, results)) for n in (3, 4, 5)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    oks = [results.get(timeout=5) for _ in procs]
    assert oks.count(True) == 1  # the first rename wins; the others find the entry there
    got = RunCache(tmp_path).get(key)
    assert list(got["series"]["t"]) == list(range(got["n"]))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]
    (tmp_path / key[:2] / key / "record.json").write_text("{trunc")
    assert RunCache(tmp_path).get(key) is None  # a damaged entry is a miss, not an error


# ---------------------------------------------------------------- figures through the cache
def _js(value) -> str:
    """``value`` as canonical JSON (NaN == NaN there, as in the cache's records)."""
    return json.dumps(value, sort_keys=True)


def _untimed_csv(path: Path) -> list[list[str]]:
    rows = [line.split(",") for line in path.read_text().splitlines()]
    keep = [i for i, h in enumerate(rows[0]) if not h.endswith("_time_s")]
    return [[r[i] for i in keep] for r in rows]


def _body(report: Path) -> str:
    """A report without its header lines of when/how it was made."""
    return "\n".join(
        line
        for line in report.read_text().splitlines()
        if not line.startswith(("generated:", "dirty:", "source:"))
    )


@pytest.fixture(scope="module")
def cached(tmp_path_factory) -> dict:
    """fig9a (PILCO among its runs) and fig9d in smoke mode, 1 seed, through a fresh cache."""
    tmp = tmp_path_factory.mktemp("cached")
    uri = new_store(tmp / "mlflow.db")  # a fresh store (a copy of the session's)
    args = (["fig9a", "fig9d"], ["smoke=true", f"mlflow.tracking_uri={uri}"])
    first = run_figures(*args, tmp / "first", seeds=1, jobs=2, cache=tmp / "cache")
    return {"tmp": tmp, "uri": uri, "args": args, "first": first}


@pytest.mark.process
def test_a_figure_run_twice_computes_nothing_the_second_time(cached: dict) -> None:
    tmp, first = cached["tmp"], cached["first"]
    assert [r.hits for r in first] == [0, 0]
    again = run_figures(*cached["args"], tmp / "again", seeds=1, jobs=2, cache=tmp / "cache")
    assert [r.hits for r in again] == [len(FIGURES[f].runs) for f in ("fig9a", "fig9d")]
    for a, b in zip(first, again, strict=True):
        assert _js(a.rows) == _js(b.rows)  # the cached summaries, compute times included
        assert _body(a.report) == _body(b.report).replace(
            f"; {b.hits} of them from the run cache", ""
        )
    client = mlflow.MlflowClient(cached["uri"])
    exp = client.get_experiment_by_name("figure-fig9d")
    parents = [
        r
        for r in client.search_runs([exp.experiment_id])
        if "mlflow.parentRunId" not in r.data.tags
    ]
    assert sorted(r.data.tags["cache_hits"] for r in parents) == ["0 of 2", "2 of 2"]


@pytest.mark.process
def test_no_cache_recomputes_the_same_numbers(cached: dict) -> None:
    tmp = cached["tmp"]
    (fresh,) = run_figures(["fig9d"], cached["args"][1], tmp / "nocache", seeds=1, jobs=1)
    assert fresh.hits == 0
    first = cached["first"][1]
    assert _untimed_csv(tmp / "nocache" / "fig9d" / "runs.csv") == _untimed_csv(
        tmp / "first" / "fig9d" / "runs.csv"
    )
    dep_a = json.loads((tmp / "nocache" / "fig9d" / DEPENDS).read_text())
    dep_b = json.loads((tmp / "first" / "fig9d" / DEPENDS).read_text())
    assert (
        dep_a["runs"]
        == dep_b["runs"]
        == {
            label: [
                json.loads(
                    (tmp / "first" / "fig9d" / "runs" / s / "seed0" / "summary.json").read_text()
                )["identity"]["key"]
            ]
            for label, s in (("saturating", "saturating"), ("quadratic", "quadratic"))
        }
    )
    assert first.rows.keys() == fresh.rows.keys()


@pytest.mark.process
def test_every_run_records_its_identity_as_an_mlflow_tag(cached: dict) -> None:
    client = mlflow.MlflowClient(cached["uri"])
    exp = client.get_experiment_by_name("figure-fig9a")
    children = [
        r for r in client.search_runs([exp.experiment_id]) if "mlflow.parentRunId" in r.data.tags
    ]
    dep = json.loads((cached["tmp"] / "first" / "fig9a" / DEPENDS).read_text())
    assert sorted(r.data.tags["run_identity"] for r in children) == sorted(
        k for keys in dep["runs"].values() for k in keys
    )
    drawn = {
        r.data.tags["label"]: {a.path for a in client.list_artifacts(r.info.run_id)}
        for r in children
    }
    assert all("tracking.png" in arts for arts in drawn.values())  # seed 0: the one drawn


def _project_copy(dest: Path) -> Path:
    for d in ("pmoloc", "experiments", "conf", "data"):
        shutil.copytree(ROOT / d, dest / d, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def _as_committed(out: Path, reports: Path, fids: list[str]) -> None:
    """Copy generated smoke reports to ``reports`` as a committed report would read: its
    figure's own seed count, no overrides, clean, not smoke. The runs and their identities
    are the generated ones."""
    reports.mkdir()
    for fid in fids:
        (reports / fid).mkdir()
        shutil.copyfile(out / fid / f"{fid}.png", reports / fid / f"{fid}.png")
        dep = json.loads((out / fid / DEPENDS).read_text())
        dep.update(seeds=FIGURES[fid].seeds, overrides=[], smoke=False)
        text = json.dumps(dep)
        (reports / fid / DEPENDS).write_text(text)
        report = (out / f"{fid}.md").read_text()
        report = re.sub(r"^depends: \w+", f"depends: {depends_digest(text)}", report, flags=re.M)
        report = re.sub(r"^(dirty|smoke): .*$", r"\1: no", report, flags=re.M)
        (reports / f"{fid}.md").write_text(report)


@pytest.mark.process
def test_check_reports_stales_exactly_the_reports_whose_runs_changed(
    cached: dict, tmp_path: Path
) -> None:
    root = _project_copy(tmp_path / "project")
    reports = tmp_path / "reports"
    fids = ["fig9a", "fig9d"]
    _as_committed(cached["tmp"] / "first", reports, fids)
    assert check_reports(reports, root, fids) == []
    loop = root / "pmoloc" / "loop.py"  # every run's: a docstring edit changes nothing
    text = loop.read_text()
    doc = text.split('"""', 2)[1]
    loop.write_text(
        text.replace(doc, doc + "\nA sentence more, and a fix of a typo.", 1).replace(
            "\n", "\n# a comment\n", 1
        )
    )
    assert check_reports(reports, root, fids) == []
    pilco = root / "pmoloc" / "controllers" / "pilco" / "controller.py"
    src = pilco.read_text()
    assert "    resolution: float = 1.0\n" in src
    pilco.write_text(src.replace("    resolution: float = 1.0\n", "    resolution: float = 2.0\n"))
    assert check_reports(reports, root, fids) == [
        ("fig9a", "changed since: pmoloc/controllers/pilco/controller.py")
    ]
    conf = root / "conf" / "controller" / "pmoloc_quadratic.yaml"
    conf.write_text(conf.read_text() + "\n# a comment only\n")
    assert [f for f, _ in check_reports(reports, root, fids)] == ["fig9a"]
    conf.write_text(conf.read_text() + "extra_key_for_the_test: 1\n")
    stale = dict(check_reports(reports, root, fids))
    assert stale["fig9d"] == "changed since: conf/controller/pmoloc_quadratic.yaml"


@pytest.mark.process
def test_check_reports_finds_incomplete_and_smoke_reports(cached: dict, tmp_path: Path) -> None:
    reports = tmp_path / "reports"
    fids = ["fig9a", "fig9d"]
    _as_committed(cached["tmp"] / "first", reports, fids)
    text = (reports / "fig9a.md").read_text()
    (reports / "fig9a.md").write_text("\n".join(text.splitlines()[:7]))
    (reports / "fig9d" / "fig9d.png").write_bytes(b"")
    stale = dict(check_reports(reports, ROOT, fids))
    assert stale["fig9a"].startswith("incomplete: ") and "runs table" in stale["fig9a"]
    assert stale["fig9d"] == "incomplete: fig9d/fig9d.png is empty or not a PNG"
    shutil.copyfile(cached["tmp"] / "first" / "fig9d.md", reports / "fig9d.md")
    shutil.copyfile(
        cached["tmp"] / "first" / "fig9d" / "fig9d.png", reports / "fig9d" / "fig9d.png"
    )
    assert "not the record of this report" in dict(check_reports(reports, ROOT, ["fig9d"]))["fig9d"]
    (reports / "fig9d" / DEPENDS).unlink()
    assert "no dependency record" in dict(check_reports(reports, ROOT, ["fig9d"]))["fig9d"]


def test_a_test_has_a_run_cache_of_its_own_outside_the_checkout(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """The default cache of this test, as any process it starts finds it: in the session's
    temporary directory and this test's alone, never the checkout's ``.cache/runs`` (a
    second ``make test`` would read the first one's runs from there, and a figure served from
    the cache logs none to the store a test then reads)."""
    here = RunCache().directory
    assert here.is_relative_to(tmp_path_factory.getbasetemp()), here
    assert not here.is_relative_to(runcache.DEFAULT_DIR), here
    assert os.environ[runcache.CACHE_ENV] == str(here)


def test_check_reports_reads_hashes_only(tmp_path: Path, monkeypatch) -> None:
    """The freshness check composes no config (it answers in seconds, from file hashes): Hydra's
    compose API refuses, wherever it is called from."""
    import experiments.runner as runner

    def refuse(*_a, **_k):
        raise AssertionError("check-reports composed a config")

    for name in ("compose", "initialize", "initialize_config_dir", "initialize_config_module"):
        monkeypatch.setattr(f"hydra.{name}", refuse)
    monkeypatch.setattr(runner, "compose_run", refuse)
    check_reports(ROOT / "reports")  # stale or not: it must answer without composing


# ---------------------------------------------------------------- the command line
def test_update_reports_refuses_overrides_and_other_seed_counts(capsys) -> None:
    assert experiments_main(["fig8", "seeds=2", "--update-reports"]) == 2
    err = capsys.readouterr().err
    assert "refused with seeds=2: fig8 states 10 seeds" in err and err.count("\n") == 1
    assert experiments_main(["fig8", "controller.error_gain=0.9", "--update-reports"]) == 2
    err = capsys.readouterr().err
    assert "refused with overrides (controller.error_gain=0.9)" in err and err.count("\n") == 1
    assert experiments_main(["fig8", "--stale-only"]) == 2
    assert "--stale-only goes with --update-reports" in capsys.readouterr().err


def test_an_unwritable_out_is_one_line(capsys) -> None:
    assert experiments_main(["fig9d", "smoke=true", "--out", "/proc/nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --out /proc/nope: cannot be written") and err.count("\n") == 1


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.process
@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGTERM to the parent", "Ctrl-C to the process group"])
def test_an_interrupted_figure_leaves_no_worker_and_no_traceback(how: str, tmp_path: Path) -> None:
    env = {
        k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "PMOLOC_COMMAND")
    }
    env["PMOLOC_RUN_CACHE"] = str(tmp_path / "cache")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "experiments",
            "fig9a",
            "smoke=true",
            "seeds=2",
            "jobs=2",
            f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}",
            "--out",
            str(tmp_path / "o"),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    workers: list[int] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        workers = [
            c
            for c in _children(proc.pid)
            if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text(errors="replace")
        ]
        if len(workers) == 2:
            break
        time.sleep(0.5)
    assert len(workers) == 2, "the figure's two workers never started"
    time.sleep(3.0)  # inside their first runs
    if how.startswith("SIGTERM"):
        proc.send_signal(signal.SIGTERM)
    else:
        os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, out + err
    assert "Traceback" not in err and "interrupted" in err
    gone = time.monotonic() + 15
    while time.monotonic() < gone and any(map(_alive, workers)):
        time.sleep(0.2)
    assert not [w for w in workers if _alive(w)]


# ---------------------------------------------------------------- smoke
def test_smoke_caps_pilcos_search_and_keeps_its_settings_otherwise() -> None:
    from pmoloc.config.smoke import apply_smoke

    cfg = compose_run(["controller=pilco"])
    full = dict(cfg["controller"])
    ctrl = apply_smoke(cfg)["controller"]
    assert (ctrl["line_searches"], ctrl["max_evals"]) == (10, 10)
    assert (ctrl["model"]["first_iters"], ctrl["model"]["refit_iters"]) == (20, 20)
    assert (ctrl["horizon"], ctrl["num_basis"]) == (full["horizon"], full["num_basis"])
    fast = apply_smoke(compose_run(["controller=pilco_fast"]))["controller"]
    assert (fast["line_searches"], fast["max_evals"], fast["model"]["refit_iters"]) == (10, 10, 5)


def test_a_smoke_figure_runs_two_seeds_and_draws_only_the_first(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    (res,) = run_figures(
        ["fig7"], ["smoke=true", f"mlflow.tracking_uri={uri}"], tmp_path / "o", jobs=1
    )
    assert res.seeds == (0, 1)
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name("figure-fig7")
    drawn = {
        r.data.tags["seed"]: {a.path for a in client.list_artifacts(r.info.run_id)}
        for r in client.search_runs([exp.experiment_id])
        if "mlflow.parentRunId" in r.data.tags
    }
    assert {"tracking.png", "model.png", "summary.json"} <= drawn["0"]
    assert "summary.json" in drawn["1"] and not {"tracking.png", "model.png"} & drawn["1"]


@pytest.mark.process
def test_a_library_upgrade_changes_identities_and_stales_reports(
    cached: dict, tmp_path: Path
) -> None:
    ident = runcache.identity(compose_run([]))
    env = runcache.environment()
    assert ident.environment == env and set(env) == {"python", *runcache.LIBRARIES}
    older = {**env, "torch": "0.1"}
    assert runcache.combine(ident.config, ident.modules, ident.data, older) != ident.key
    reports = tmp_path / "reports"
    _as_committed(cached["tmp"] / "first", reports, ["fig9d"])
    dep = json.loads((reports / "fig9d" / DEPENDS).read_text())
    dep["environment"]["torch"] = "0.1"
    text = json.dumps(dep)
    (reports / "fig9d" / DEPENDS).write_text(text)
    report = (reports / "fig9d.md").read_text()
    (reports / "fig9d.md").write_text(
        re.sub(r"^depends: \w+", f"depends: {depends_digest(text)}", report, flags=re.M)
    )
    assert check_reports(reports, ROOT, ["fig9d"]) == [
        ("fig9d", f"changed since: torch 0.1 -> {env['torch']}")
    ]


def test_a_target_through_an_old_path_depends_on_the_module_it_forwards_to() -> None:
    """A config written before a move (``_target_: pmoloc.build.build_pmoloc``) runs the same
    builder as the new path, so its closure holds the builder and its controller."""
    assert runcache.defining_module("pmoloc.build.build_pmoloc") == "pmoloc.config.builders.pmoloc"
    assert (
        runcache.defining_module("pmoloc.controllers.pilco.build_pilco")
        == "pmoloc.config.builders.pilco"
    )
    new = runcache.identity(compose_run(["controller=pilco"]))
    old = runcache.identity(
        compose_run(
            ["controller=pilco", "controller._target_=pmoloc.controllers.pilco.build_pilco"]
        )
    )
    assert set(new.modules) <= set(old.modules)
    assert "pmoloc.controllers.pilco.controller" in old.modules
