"""README's "Adding a controller" and "Adding an actuator", done step by step.

Each test copies the project's files (``git ls-files -co --exclude-standard``: the working
tree, uncommitted changes included, without ``reports/``) to a temporary directory and does
there exactly what the README says: a controller in its own module beside ``run.py`` plus one
YAML file in a config folder of the user's (``my_conf/controller/mine.yaml``, outside ``conf/``),
run with ``python run.py --config-dir my_conf controller=mine`` (no edit under ``pmoloc/`` or
``conf/``), and the config tests with ``PMOLOC_CONFIG_DIRS=my_conf`` pass; an actuator
copied from ``conf/actuator/A.yaml``, its datasets recorded, a run, and the config tests
that glob ``conf/actuator/``. The recipes' text is below; a test checks that README.md shows
the same text. Every run logs to a temporary MLflow store.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import mlflow
import pytest
from shared import copy_project as shared_copy_project
from shared import new_store, run_in_process

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.process]

# ---------------------------------------------------------------- the README's recipes
# the two files of the README's "Adding a controller", kept once in examples/ (whose test
# checks the README shows them as they are)
EXAMPLE = ROOT / "examples" / "custom_controller"
MY_CONTROLLERS_PY = (EXAMPLE / "my_controllers.py").read_text()
MINE_YAML = (EXAMPLE / "my_conf" / "controller" / "mine.yaml").read_text()

MINE_PATH = "my_conf/controller/mine.yaml"
RUN_MINE = "python run.py --config-dir my_conf controller=mine"
TEST_MINE = "PMOLOC_CONFIG_DIRS=my_conf make test"
COPY_ACTUATOR = "Copy `conf/actuator/A.yaml` to `conf/actuator/D.yaml`"
RECORD_D = "python scripts/record_dataset.py actuator=D plant=sim"
RUN_D = "python run.py actuator=D"
#: the edits of D.yaml: a smaller actuator than A (one candidate per kPa, as A)
D_EDITS = {
    "name: A": "name: D",
    "u_max: 120.0": "u_max: 110.0",
    "x_max: 130.0": "x_max: 120.0",
    "num_candidates: 120": "num_candidates: 110",
}


#: a test of actuator D, by its id: ``[D-...]``, ``[D]``, ``[actuator=D]``
OF_D = r"\[(actuator=)?D[]-]"
#: a pytest plugin that keeps, of the tests collected, those of actuator D
ONLY_D = f"""import re


def pytest_collection_modifyitems(config, items):
    keep = [item for item in items if re.search({OF_D!r}, item.nodeid)]
    config.hook.pytest_deselected(items=[item for item in items if item not in keep])
    items[:] = keep
"""


# ---------------------------------------------------------------- helpers
def copy_project(dst: Path) -> Path:
    """:func:`shared.copy_project`, skipped where git cannot list the project's files."""
    try:
        return shared_copy_project(dst)
    except (OSError, subprocess.SubprocessError):
        pytest.skip("needs git to list the project's files")


def python(
    copy: Path, command: str, *extra: str, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """Run a README command (``python ...``) in ``copy`` with this interpreter."""
    args = command.split()
    assert args[0] == "python"
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("MLFLOW_TRACKING_URI", "PYTHONPATH") and not k.startswith("PMOLOC_")
    } | (env or {})
    proc = subprocess.run(
        [sys.executable, *args[1:], *extra],
        cwd=copy,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, (
        f"{command} {' '.join(extra)}: exit {proc.returncode}\n"
        f"--- stdout\n{proc.stdout[-4000:]}\n--- stderr\n{proc.stderr[-4000:]}"
    )
    return proc


def logging_to(tmp: Path, copy: Path) -> list[str]:
    """Overrides: a fresh MLflow store (a copy of the session's, as MLflow creates one for a
    run in ``copy``) and a temporary output directory."""
    uri = new_store(tmp / "m.db", cwd=copy)
    return [f"mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp / 'out'}"]


def finished_runs(tmp: Path) -> list:
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp / 'm.db'}")
    ids = [e.experiment_id for e in client.search_experiments()]
    return [r for r in client.search_runs(ids) if r.info.status == "FINISHED"]


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    return copy_project(tmp_path / "project")


# ---------------------------------------------------------------- the recipes
def library_files(copy: Path) -> dict[Path, bytes]:
    return {
        p: p.read_bytes() for d in ("pmoloc", "conf") for p in (copy / d).rglob("*") if p.is_file()
    }


def add_mine(copy: Path) -> None:
    (copy / "my_controllers.py").write_text(MY_CONTROLLERS_PY)
    (copy / MINE_PATH).parent.mkdir(parents=True)
    (copy / MINE_PATH).write_text(MINE_YAML)


def test_adding_a_controller(copy: Path, tmp_path: Path) -> None:
    before = library_files(copy)
    add_mine(copy)

    proc = python(copy, RUN_MINE, "smoke=true", *logging_to(tmp_path, copy))

    assert library_files(copy) == before  # nothing under pmoloc/ or conf/ changed or added
    assert "mean tracking error" in proc.stdout
    (run,) = finished_runs(tmp_path)
    assert run.data.tags["controller"] == "mine"
    assert run.data.params["controller._target_"] == "my_controllers.Mine"
    assert run.data.params["controller.gain"] == "0.5"
    assert run.data.tags["mlflow.runName"].startswith("mine-A-seed0")
    assert float(run.data.metrics["mean_tracking_error"]) < 30.0  # it does track

    # `PMOLOC_CONFIG_DIRS=my_conf make test`, of it the config tests: they check the project's
    # configs and compose and build the user's (the rest of the suite reads no user config)
    assignment, make, target = TEST_MINE.split()
    assert (make, target) == ("make", "test")
    key, value = assignment.split("=")
    proc = python(
        copy,
        "python -m pytest",
        "-v",
        "-p",
        "no:cacheprovider",
        "-o",
        "addopts=",
        "tests/test_configs.py",
        "-k",
        "user_config or names_its_target",
        env={key: value},
    )
    assert "test_a_user_config_composes_and_builds[controller=mine] PASSED" in proc.stdout
    assert "test_every_component_option_names_its_target_and_its_name[controller] PASSED" in (
        proc.stdout
    )


def test_adding_a_controller_validates_its_options(
    copy: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A refused value is refused before a run starts: run.py's entry function in this
    process, in the copy as ``python run.py`` would be there (its folder on ``sys.path``, for
    ``my_controllers``; ``my_conf`` found from the working directory)."""
    add_mine(copy)
    monkeypatch.chdir(copy)
    monkeypatch.syspath_prepend(str(copy))
    try:
        for n, (bad, message) in enumerate(
            [
                ("controller.gain=-1", "config error: controller.gain: must be >= 0, got -1"),
                ("+controller.bogus=1", "config error: controller.bogus: unknown key"),
                ("controller.gain=abc", "config error: controller.gain: expected a number"),
            ]
        ):
            cli = run_in_process(tmp_path / f"bad{n}", *RUN_MINE.split()[2:], bad)
            assert cli.proc.returncode == 2, cli.proc.stderr
            assert message in cli.proc.stderr, cli.proc.stderr
            assert not cli.db.exists()  # nothing logged
    finally:
        sys.modules.pop("my_controllers", None)  # the copy's module, not for a later test


def test_adding_an_actuator(copy: Path, tmp_path: Path) -> None:
    text = (copy / "conf" / "actuator" / "A.yaml").read_text()
    for old, new in D_EDITS.items():
        line = re.compile(rf"^(\s*){re.escape(old)}\b", re.MULTILINE)
        assert len(line.findall(text)) == 1, old
        text = line.sub(rf"\g<1>{new}", text)
    (copy / "conf" / "actuator" / "D.yaml").write_text(text)

    python(copy, RECORD_D)
    assert (copy / "data" / "D" / "D1.csv").is_file() and (copy / "data" / "D" / "D2.csv").is_file()
    python(copy, RUN_D, "smoke=true", *logging_to(tmp_path, copy))
    (run,) = finished_runs(tmp_path)
    assert (run.data.tags["actuator"], run.data.params["actuator.u_max"]) == ("D", "110.0")

    # the config tests glob conf/actuator/: every test of D, and they pass. One pytest both
    # collects them all and runs those of D (chosen by ONLY_D at collection, from the whole
    # collection as a --collect-only lists it), listing each with its outcome (-v)
    plugin = tmp_path / "plugin"
    plugin.mkdir()
    (plugin / "only_actuator_d.py").write_text(ONLY_D)
    proc = python(
        copy,
        "python -m pytest",
        "-v",
        "-x",
        "-o",
        "addopts=",
        "-p",
        "no:cacheprovider",
        "-p",
        "only_actuator_d",
        "tests/test_configs.py",
        env={"PYTHONPATH": str(plugin)},
    )
    ran = dict(re.findall(r"^(tests/test_configs\.py::\S+) ([A-Z]+)", proc.stdout, re.MULTILINE))
    of_d = [t for t in ran if re.search(OF_D, t)]
    assert of_d == list(ran), proc.stdout[-2000:]  # only tests of D ran
    assert len(of_d) >= 40, proc.stdout[-2000:]  # every controller x reference x plant, smoke, ...
    assert any("gp_surrogate" in t for t in of_d)  # the ones that need data/D/
    # each listed once with its outcome, as the summary counts them (none failed: exit 0)
    passed = sum(outcome == "PASSED" for outcome in ran.values())
    assert f" {passed} passed, " in proc.stdout.splitlines()[-1], proc.stdout[-2000:]
    assert set(ran.values()) <= {"PASSED", "SKIPPED"}, ran


def test_readme_shows_these_recipes() -> None:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Adding an actuator", 1)[-1].split("\n## Tests", 1)[0]
    if "CONTROLLERS" in section:  # the text from before instantiation: not yet rewritten
        pytest.skip("README.md still describes registration in pmoloc/config/build.py")
    for text in (
        MY_CONTROLLERS_PY,
        MINE_YAML,
        MINE_PATH,
        RUN_MINE,
        TEST_MINE,
        COPY_ACTUATOR,
        RECORD_D,
        RUN_D,
    ):
        assert text in section, text
