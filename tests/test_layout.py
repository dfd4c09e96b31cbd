"""The layout's rules: imports run one way (the import-linter contracts of ``pyproject.toml``,
``make lint``), modules stay small, private names stay in their module, and the package list
the wheel is built from is the tree's.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pmoloc", "experiments", "hydra_plugins")  #: the trees import-linter reads
MAX_LINES = 450  #: a module's length beyond which it holds more than one concept
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"


def lint_imports(tree: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` with the project's contracts on the packages under ``tree``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONPATH"] = str(tree)  # these packages, not the environment's editable install
    cmd = [str(LINT_IMPORTS), "--config", str(ROOT / "pyproject.toml"), "--no-cache", "--no-logo"]
    return subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)


@pytest.mark.process
def test_the_tree_keeps_the_import_contracts() -> None:
    out = lint_imports(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.process
@pytest.mark.parametrize(
    ("module", "line", "reported"),
    [
        ("pmoloc/errors.py", "import pmoloc.loop", "pmoloc.errors -> pmoloc.loop"),
        ("pmoloc/plants/sim.py", "import pmoloc.controllers.costs", "pmoloc.plants.sim ->"),
        ("pmoloc/metrics.py", "from pmoloc.stats import x", "pmoloc.metrics -> pmoloc.stats"),
    ],
    ids=["upward", "sibling", "stub"],
)
def test_a_forbidden_import_breaks_a_contract_and_is_named(
    tmp_path: Path, module: str, line: str, reported: str
) -> None:
    for top in PACKAGES:
        shutil.copytree(ROOT / top, tmp_path / top, ignore=shutil.ignore_patterns("__pycache__"))
    path = tmp_path / module
    text = path.read_text()
    path.write_text(f"{text.rstrip()}\n{line}\n")
    lineno = len(text.rstrip().splitlines()) + 1
    out = lint_imports(tmp_path)
    assert out.returncode == 1, out.stdout + out.stderr
    named = [s for s in out.stdout.splitlines() if reported in s and f"l.{lineno}" in s]
    assert named, out.stdout


def test_no_module_is_over_the_line_limit() -> None:
    lengths = {p: len(p.read_text().splitlines()) for p in (ROOT / "pmoloc").rglob("*.py")}
    over = sorted(f"{p.relative_to(ROOT)}: {n}" for p, n in lengths.items() if n > MAX_LINES)
    assert not over, f"modules over {MAX_LINES} lines: {over}"


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_reaches(path: Path, root: Path = ROOT) -> list[str]:
    """Every private name of another project module that ``path`` (under ``root``) imports
    (``from m import _x``; ``from p._m import x`` from outside package ``p``) or reaches
    (``m._x`` on an imported module ``m``), as ``file:line: name``, sorted."""
    here = module_name(path, root)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    tree = ast.parse(path.read_text(), str(path))
    aliases: dict[str, str] = {}  # local name -> the project module it is bound to
    found = []

    def project(name: str) -> bool:
        return name.split(".")[0] in PACKAGES

    def is_module(name: str) -> bool:
        base = root.joinpath(*name.split("."))
        return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()

    def outside(name: str) -> str | None:
        """The first private part of module ``name`` that ``here`` is outside of."""
        parts = name.split(".")
        for i, part in enumerate(parts):
            owner = ".".join(parts[:i])  # a private module is private to its package
            if is_private(part) and not (here == owner or here.startswith(f"{owner}.")):
                return ".".join(parts[: i + 1])
        return None

    for node in ast.walk(tree):
        where = f"{path.relative_to(root)}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package (level 1) or above
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, *([base] if base else [])])
            if not project(base) or base == here:
                continue
            if (private := outside(base)) is not None:
                found.append(f"{where}: {private}")
            for alias in node.names:
                if is_private(alias.name) and not is_module(f"{base}.{alias.name}"):
                    found.append(f"{where}: {base}.{alias.name}")
                elif is_module(f"{base}.{alias.name}"):
                    if (private := outside(f"{base}.{alias.name}")) is not None:
                        found.append(f"{where}: {private}")
                    aliases[alias.asname or alias.name] = f"{base}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if not project(alias.name):
                    continue
                if (private := outside(alias.name)) is not None:
                    found.append(f"{where}: {private}")
                if alias.asname:
                    aliases[alias.asname] = alias.name
                else:
                    aliases.setdefault(alias.name.split(".")[0], alias.name.split(".")[0])
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and is_private(node.attr)):
            continue
        chain, value = [], node.value
        while isinstance(value, ast.Attribute):
            chain.insert(0, value.attr)
            value = value.value
        if isinstance(value, ast.Name) and value.id in aliases:
            target = ".".join([aliases[value.id], *chain])
            if is_module(target) and target != here:
                found.append(f"{path.relative_to(root)}:{node.lineno}: {target}.{node.attr}")
    return sorted(found)


def test_no_private_name_is_imported_or_reached_across_modules() -> None:
    found = []
    for top in ("pmoloc", "experiments"):
        for path in sorted((ROOT / top).rglob("*.py")):
            found += private_reaches(path)
    assert not found, found


def test_the_scan_sees_private_imports_and_reaches(tmp_path: Path) -> None:
    """The scanner itself, on a small tree written for it (so that the test above cannot
    pass by seeing nothing)."""
    for module in (
        "pmoloc/__init__",
        "pmoloc/errors",
        "pmoloc/models/__init__",
        "pmoloc/models/gp",
        "pmoloc/models/_cache",
        "pmoloc/config/__init__",
        "pmoloc/config/build",
        "pmoloc/plants/__init__",
        "pmoloc/plants/_hidden",
    ):
        (tmp_path / module).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f"{module}.py").write_text("")
    path = tmp_path / "pmoloc" / "models" / "probe.py"
    path.write_text(
        "from pmoloc.models.gp import _cholesky, cholesky\n"
        "from ._cache import Cache\n"  # a private module of its own package: fine
        "from pmoloc.plants._hidden import y\n"
        "from pmoloc.models import gp\n"
        "import pmoloc.config.build as b\n"
        "import pmoloc.models.gp\n"
        "from pmoloc.errors import ConfigError, __doc__\n"
        "gp._L, b._check_kwargs, pmoloc.models.gp._beta, ConfigError._x, b.__name__\n"
    )
    rel = "pmoloc/models/probe.py"
    assert private_reaches(path, tmp_path) == [
        f"{rel}:1: pmoloc.models.gp._cholesky",
        f"{rel}:3: pmoloc.plants._hidden",
        f"{rel}:8: pmoloc.config.build._check_kwargs",
        f"{rel}:8: pmoloc.models.gp._L",
        f"{rel}:8: pmoloc.models.gp._beta",
    ]


def test_the_wheel_lists_every_package_of_the_tree() -> None:
    listed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    tree = {module_name(p) for top in PACKAGES for p in (ROOT / top).rglob("__init__.py")}
    assert set(listed["packages"]) - {"pmoloc.conf", "hydra_plugins"} == tree
    assert "hydra_plugins" in listed["packages"]  # Hydra lists the namespace for its plugins
    assert listed["package-dir"] == {"pmoloc.conf": "conf"}
