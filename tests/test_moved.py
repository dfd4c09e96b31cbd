"""The old import paths of moved modules: each forwards its names, with a DeprecationWarning
that names the new path, for one release; nothing inside the project uses them."""

from __future__ import annotations

import ast
import importlib
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: old path -> (new path, a name users import or configs name through the old path)
MOVED = {
    "pmoloc.build": ("pmoloc.config.build", "build_reference"),
    "pmoloc.config.builders": ("pmoloc.config.builders.pmoloc", "build_pmoloc"),
    "pmoloc.stats": ("pmoloc.analysis.stats", "paired"),
    "pmoloc.aggregate": ("pmoloc.analysis.aggregate", "main"),
    "pmoloc.tune": ("pmoloc.integrations.tune", "tpe_sampler"),
    "pmoloc.store": ("pmoloc.tracking.store", "main"),
    "pmoloc.envs": ("pmoloc.integrations.envs", "SoftActuatorEnv"),
    "pmoloc.hydra_callbacks": ("pmoloc.integrations.hydra_callbacks", "MlflowSweepCallback"),
    "pmoloc.tracking": ("pmoloc.tracking.tracker", "RunTracker"),
    "pmoloc.controllers.pilco": ("pmoloc.controllers.pilco.controller", "PilcoController"),
}


@pytest.mark.parametrize("old", sorted(MOVED))
def test_an_old_path_forwards_with_a_deprecation_warning(old: str) -> None:
    new, name = MOVED[old]
    module = importlib.import_module(old)
    with pytest.warns(DeprecationWarning, match=rf"{old}\.{name} moved to {new}\.{name}"):
        value = getattr(module, name)
    assert value is getattr(importlib.import_module(new), name)


def test_an_old_path_has_only_the_new_modules_names() -> None:
    module = importlib.import_module("pmoloc.build")
    with pytest.warns(DeprecationWarning), pytest.raises(AttributeError, match="no_such_name"):
        module.no_such_name  # noqa: B018


def test_a_users_config_naming_an_old_target_still_builds() -> None:
    """``_target_: pmoloc.build.build_pmoloc`` (a config written before the move) composes and
    builds the same controller as the new path, with the warning."""
    from pmoloc.config.build import import_target

    with pytest.warns(DeprecationWarning):
        old = import_target("pmoloc.build.build_pmoloc", "controller._target_")
    assert old is import_target("pmoloc.config.builders.pmoloc.build_pmoloc", "controller._target_")


def _stale(module: str, name: str | None = None) -> bool:
    """Whether ``from module import name`` (or ``import module``) goes through a forwarding stub.

    The flat stubs (``pmoloc/build.py``) forward everything; the two packages that replaced a
    module (``pmoloc.tracking``, ``pmoloc.controllers.pilco``) forward only the old module's names,
    their submodules are their own."""
    if module not in MOVED:
        return False
    if importlib.util.find_spec(module).submodule_search_locations is None:
        return True  # a flat stub
    return name is not None and importlib.util.find_spec(f"{module}.{name}") is None


def test_nothing_in_the_project_imports_an_old_path() -> None:
    offenders = []
    for path in [*ROOT.glob("pmoloc/**/*.py"), *ROOT.glob("experiments/*.py"), ROOT / "run.py"]:
        dotted = path.relative_to(ROOT).with_suffix("").as_posix().replace("/", ".")
        if path.name == "_moved.py" or dotted in MOVED or dotted.removesuffix(".__init__") in MOVED:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            found = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found = [
                    f"{node.module}.{a.name}" for a in node.names if _stale(node.module, a.name)
                ]
            elif isinstance(node, ast.Import):
                found = [a.name for a in node.names if _stale(a.name)]
            offenders += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in found]
    assert not offenders, offenders


@pytest.mark.process
def test_a_package_that_replaced_a_module_gives_its_submodules_without_a_warning() -> None:
    """``from pmoloc.tracking import runcache`` is the package's own submodule: no warning, and
    the module itself (not a same-named attribute of the old module's new home)."""
    import subprocess
    import sys

    code = (
        "import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
        "from pmoloc.tracking import runcache, store\n"
        "from pmoloc.controllers.pilco import value\n"
        "print(runcache.__name__, store.__name__, value.__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [
        "pmoloc.tracking.runcache",
        "pmoloc.tracking.store",
        "pmoloc.controllers.pilco.value",
    ]


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("pmoloc.build.build_pmoloc", "pmoloc.config.builders.pmoloc"),
        ("pmoloc.build.build_sim", "pmoloc.config.builders.sim"),
        ("pmoloc.controllers.pilco.build_pilco", "pmoloc.config.builders.pilco"),
        ("pmoloc.controllers.mpc.build_pmoloc_mpc", "pmoloc.config.builders.mpc"),
        ("pmoloc.plants.surrogate.build_gp_surrogate", "pmoloc.config.builders.surrogate"),
        ("pmoloc.config.builders.build_pilco", "pmoloc.config.builders.pilco"),
    ],
)
def test_an_old_builder_path_forwards_to_the_builders_own_module(old: str, new: str) -> None:
    module, _, name = old.rpartition(".")
    with pytest.warns(DeprecationWarning, match=rf"moved to {new}\.{name}"):
        value = getattr(importlib.import_module(module), name)
    assert value is getattr(importlib.import_module(new), name)
