"""Tests use public names: no test module reaches a private attribute (``obj._x``,
``getattr(obj, "_x")``, ``monkeypatch.setattr(obj, "_x", ...)``, a patch of ``"pkg.mod._x"``),
imports a private name (``from m import _x``, ``import m._x``) or overrides a private method of
a project class -- of the project or of a library. The attributes the tests' own helper classes
define are theirs. What only a private piece shows gets a public accessor in the library.
"""

from __future__ import annotations

import ast
from pathlib import Path

from test_layout import PACKAGES, ROOT, is_private

#: private-looking names a test may use, each with why
ALLOWED = {
    "_target_": "Hydra's config key naming what a section instantiates: a config field",
}
#: calls whose second argument names an attribute of their first (getattr, monkeypatch.setattr,
#: mock.patch.object, ...)
BY_NAME = {"getattr", "setattr", "hasattr", "delattr", "object"}
#: calls whose first argument may be a dotted path to patch (monkeypatch.setattr("m.f", v),
#: mock.patch("m.f"))
BY_PATH = {"setattr", "delattr", "patch"}


def defined_privates(tree: ast.AST) -> set[str]:
    """The private names ``tree`` defines: functions, classes, assigned names and attributes."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
    return {n for n in names if is_private(n)}


def project_bound(tree: ast.Module) -> set[str]:
    """The local names ``tree`` binds by importing from the project's packages."""
    bound = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in PACKAGES:
                    bound.add(alias.asname or alias.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in PACKAGES:
            bound.update(alias.asname or alias.name for alias in node.names)
    return bound


def project_classes(tree: ast.Module) -> list[ast.ClassDef]:
    """The classes of ``tree`` derived from a class imported from the project."""
    bound = project_bound(tree)

    def root(expr: ast.expr) -> str | None:
        while isinstance(expr, ast.Attribute):
            expr = expr.value
        return expr.id if isinstance(expr, ast.Name) else None

    return [
        node
        for node in ast.walk(tree)
        if isinstance(node, ast.ClassDef) and any(root(b) in bound for b in node.bases)
    ]


def helper_privates(tests: list[Path], project: set[str]) -> set[str]:
    """The private attributes the tests' own helper classes define (not a project class's
    subclasses), less any name a project module defines too (a reach of that one would pass
    for a helper's)."""
    own = set()
    for path in tests:
        tree = ast.parse(path.read_text(), str(path))
        derived = {id(c) for c in project_classes(tree)}
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and id(node) not in derived:
                own |= defined_privates(node)
    return own - project


def private_uses(path: Path, helpers: set[str], root: Path = ROOT) -> list[str]:
    """Every private name test module ``path`` reaches, imports, patches or overrides, as
    ``file:line: what``, by line (see the module docstring)."""
    tree = ast.parse(path.read_text(), str(path))
    rel = path.relative_to(root)
    found: set[tuple[int, str]] = set()

    def fine(name: str) -> bool:
        return not is_private(name) or name in ALLOWED or name in helpers

    def report(node: ast.AST, what: str) -> None:
        found.add((node.lineno, what))

    derived = project_classes(tree)
    for cls in derived:
        for name in sorted(defined_privates(cls) - {cls.name}):
            report(cls, f"{cls.name}.{name} on a project class")
    own = set()  # self._x in a helper class that defines _x (whatever else has that name)
    for cls in ast.walk(tree):
        if isinstance(cls, ast.ClassDef) and cls not in derived:
            names = defined_privates(cls)
            own |= {
                id(node)
                for node in ast.walk(cls)
                if isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in ("self", "cls")
                and node.attr in names
            }
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if any(is_private(p) for p in alias.name.split(".")):
                    report(node, f"import {alias.name}")
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            for alias in node.names:
                if any(is_private(p) for p in [*module.split("."), alias.name]):
                    report(node, f"from {module} import {alias.name}")
        elif isinstance(node, ast.Attribute) and not fine(node.attr) and id(node) not in own:
            report(node, ast.unparse(node))
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            strings = [a.value if isinstance(a, ast.Constant) else None for a in node.args[:2]]
            strings = [s if isinstance(s, str) else None for s in strings]
            if name in BY_NAME and len(strings) == 2 and strings[1] and not fine(strings[1]):
                report(node, f"{name}(..., {strings[1]!r})")
            if name in BY_PATH and strings and strings[0] and "." in strings[0]:
                if not all(fine(p) for p in strings[0].split(".")):
                    report(node, f"{name}({strings[0]!r}, ...)")
    return [f"{rel}:{line}: {what}" for line, what in sorted(found)]


def scan(tests: Path, root: Path = ROOT) -> list[str]:
    """Every private use in the test modules ``tests/*.py``, the project read from ``root``."""
    project = set()
    for top in PACKAGES:
        for path in (root / top).rglob("*.py"):
            project |= defined_privates(ast.parse(path.read_text(), str(path)))
    modules = sorted(tests.glob("*.py"))
    helpers = helper_privates(modules, project)
    return [use for path in modules for use in private_uses(path, helpers, root)]


def test_no_test_reaches_a_private_name() -> None:
    found = scan(ROOT / "tests")
    assert not found, "\n".join(found)


def test_the_scan_sees_every_kind_of_private_use(tmp_path: Path) -> None:
    """The scanner on a small tree written for it (so that the test above cannot pass by
    seeing nothing), with what it must let through beside what it must report."""
    (tmp_path / "pmoloc").mkdir()
    (tmp_path / "pmoloc" / "plant.py").write_text(
        "_active = []\nclass Plant:\n    def _answer(self):\n        self._low = 0\n"
    )
    for top in PACKAGES[1:]:
        (tmp_path / top).mkdir()
    tests = tmp_path / "tests"
    tests.mkdir()
    (tests / "test_probe.py").write_text(
        "import pmoloc.plant as plant_module\n"  # 1
        "from pmoloc.plant import Plant, _active\n"
        "from pmoloc._hidden import thing\n"
        "import torch._dynamo\n"
        "class Rig:\n"  # 5: a helper of the tests' own
        "    def _record(self):\n"
        "        self._calls = []\n"
        "        self._low = 1\n"  # a project's name too: the helper's own on self only
        "class Flood(plant_module.Plant):\n"  # 9: a project class's subclass
        "    def _answer(self):\n"
        "        return super()._answer()\n"
        "def test(monkeypatch, p, cfg):\n"
        "    p._low, p.__dict__, Rig()._record(), Rig()._calls, Rig()._low, cfg._target_\n"  # 13
        "    getattr(p, '_low'), getattr(p, 'low'), hasattr(p, '__len__')\n"
        "    monkeypatch.setattr(plant_module, '_active', [])\n"
        "    monkeypatch.setattr('pmoloc.plant._active', [])\n"
        "    monkeypatch.setattr('hydra.compose', None)\n"
        "    mock.patch.object(Plant, '_answer')\n"
        "    plant_module.Plant()._answer()\n"
    )
    rel = "tests/test_probe.py"
    assert scan(tests, tmp_path) == [
        f"{rel}:2: from pmoloc.plant import _active",
        f"{rel}:3: from pmoloc._hidden import thing",
        f"{rel}:4: import torch._dynamo",
        f"{rel}:9: Flood._answer on a project class",
        f"{rel}:11: super()._answer",
        f"{rel}:13: Rig()._low",
        f"{rel}:13: p._low",
        f"{rel}:14: getattr(..., '_low')",
        f"{rel}:15: setattr(..., '_active')",
        f"{rel}:16: setattr('pmoloc.plant._active', ...)",
        f"{rel}:18: object(..., '_answer')",
        f"{rel}:19: plant_module.Plant()._answer",
    ]
