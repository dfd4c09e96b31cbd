"""The locked environment, checked without the network: ``requirements.lock`` (``make lock``)
is a resolution of ``pyproject.toml`` and ``constraints.txt`` -- every requirement met by a
pin, every pin's own requirements met by pins (the lock is closed and consistent) -- and the
running environment is that lock (each pin installed at its version, ``pip check`` clean but
for the Optuna sweeper's known pin). ``make lock-check`` (CI) re-resolves it exactly.
"""

from __future__ import annotations

import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest
import tomllib
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
SWEEPER = "hydra-optuna-sweeper"  # installed with --no-deps, outside the resolution (Makefile)


def _lines(path: Path) -> list[str]:
    out = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            out.append(line)
    return out


def lock_pins() -> dict[str, Version]:
    pins = {}
    for line in _lines(ROOT / "requirements.lock"):
        name, sep, version = line.partition("==")
        assert sep and version, f"requirements.lock: {line!r} is not an exact pin"
        pins[canonicalize_name(name)] = Version(version)
    return pins


def project_requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    texts = project["dependencies"] + project["optional-dependencies"]["dev"]
    texts += [t for t in _lines(ROOT / "constraints.txt") if not t.startswith(SWEEPER)]
    return [Requirement(t) for t in texts]


def _unmet(req: Requirement, pins: dict[str, Version], extras=("",)) -> str | None:
    if req.marker is not None and not any(req.marker.evaluate({"extra": e}) for e in extras):
        return None
    name = canonicalize_name(req.name)
    if name not in pins:
        return f"{req}: no pin"
    if not req.specifier.contains(pins[name], prereleases=True):
        return f"{req}: pinned {pins[name]}"
    return None


def test_every_project_requirement_is_met_by_a_pin() -> None:
    pins = lock_pins()
    unmet = [m for r in project_requirements() if (m := _unmet(r, pins))]
    assert not unmet, f"requirements.lock is stale (run `make lock`): {unmet}"


def test_the_lock_is_closed_and_consistent() -> None:
    """Each pinned package's own requirements (its installed metadata, with the extras the
    project asks of it) are met by the lock's pins: nothing missing, no conflict."""
    pins = lock_pins()
    asked: dict[str, set[str]] = {}
    for r in project_requirements():
        asked.setdefault(canonicalize_name(r.name), set()).update(r.extras)
    unmet = []
    for name in pins:
        try:
            requires = metadata.distribution(name).requires or []
        except metadata.PackageNotFoundError:
            pytest.fail(f"{name} is pinned but not installed (make venv)")
        extras = ("", *sorted(asked.get(name, ())))
        unmet += [f"{name}: {m}" for t in requires if (m := _unmet(Requirement(t), pins, extras))]
    assert not unmet, unmet


def test_the_environment_is_the_lock() -> None:
    wrong = []
    for name, version in lock_pins().items():
        try:
            have = Version(metadata.version(name))
        except metadata.PackageNotFoundError:
            have = None
        if have != version:
            wrong.append(f"{name}: locked {version}, installed {have}")
    assert not wrong, f"the environment is not requirements.lock (make venv): {wrong}"


@pytest.mark.process
def test_pip_check_finds_only_the_sweepers_optuna_pin() -> None:
    out = subprocess.run([sys.executable, "-m", "pip", "check"], capture_output=True, text=True)
    problems = [
        line
        for line in out.stdout.splitlines()
        if line.strip() and not line.startswith(SWEEPER) and "No broken requirements" not in line
    ]
    assert not problems, problems
    sweeper = next(t for t in _lines(ROOT / "constraints.txt") if t.startswith(SWEEPER))
    assert metadata.version(SWEEPER) == sweeper.partition("==")[2]
