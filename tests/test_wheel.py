"""The package as a user installs it: a wheel (``pip install .``, not editable) carries the
configs, so the Gymnasium environment builds the actuator ``run.py`` builds and ``python -m
experiments list`` works from any directory.

The wheel test builds the wheel from a copy of the working tree, installs it into a fresh venv
that reuses this environment's third-party packages (a ``.pth`` line naming their
site-packages; the editable install's ``.pth`` hooks there are not run, so the only ``pmoloc``
the venv can import is the wheel's) and runs it from a directory outside the checkout.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import gymnasium as gym
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pmoloc.config.build import Actuator, build_plant
from pmoloc.config.files import conf_dir
from pmoloc.integrations.envs import ENV_ID, SoftActuatorEnv

ROOT = Path(__file__).resolve().parents[1]
#: what the wheel is built from: the files pyproject.toml names, the packages, the configs
SOURCES = (
    "pyproject.toml",
    "README.md",
    "LICENSE",
    "pmoloc",
    "experiments",
    "hydra_plugins",
    "conf",
)


def run_py_plant(actuator: str) -> dict:
    """The plant parameters and bounds ``run.py actuator=<actuator>`` composes and builds."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = OmegaConf.to_container(compose("config", [f"actuator={actuator}"]), resolve=True)
    act = Actuator.from_config(cfg["actuator"])  # as build_experiment builds them
    bounds = {k: getattr(act, k) for k in ("u_min", "u_max", "x_min", "x_max")}
    return plant_parameters(build_plant(cfg["plant"], act), bounds)


def plant_parameters(plant, bounds: dict) -> dict:
    """What makes a simulated plant's trajectories: its physics, period, blocking, seed."""
    return {
        "physics": dataclasses.asdict(plant.physics),
        "name": plant.name,
        "dt": plant.dt,
        "substep": plant.substep,
        "block_angle": plant.block_angle,
        "block_stiffness": plant.block_stiffness,
        "seed": plant.seed,
        "bounds": bounds,
    }


#: the same parameters of the environment, printed as JSON by the wheel's interpreter
ENV_SCRIPT = """
import dataclasses, json, pkgutil, sys
import gymnasium as gym
import hydra_plugins, pmoloc, pmoloc.integrations.envs
from pmoloc.config.files import conf_dir
env = gym.make("pmoloc/SoftActuator-v0", actuator=sys.argv[1], seed=int(sys.argv[2])).unwrapped
p = env.plant
plugins = sorted(m.name for m in pkgutil.iter_modules(hydra_plugins.__path__))  # as Hydra looks
print(json.dumps({"pmoloc": pmoloc.__file__, "conf": str(conf_dir()), "plugins": plugins,
    "parameters": {
    "physics": dataclasses.asdict(p.physics), "name": p.name, "dt": p.dt,
    "substep": p.substep, "block_angle": p.block_angle, "block_stiffness": p.block_stiffness,
    "seed": p.seed, "bounds": env.bounds}}))
"""


def as_json(value: dict) -> dict:
    return json.loads(json.dumps(value))  # tuples as lists, floats exactly (repr round-trips)


@pytest.mark.parametrize("actuator", ["A", "B", "C"])
def test_the_env_builds_the_plant_run_py_builds(actuator: str) -> None:
    env = gym.make(ENV_ID, actuator=actuator, seed=0).unwrapped  # conf/config.yaml's seed
    assert as_json(plant_parameters(env.plant, env.bounds)) == as_json(run_py_plant(actuator))


def test_a_checkout_reads_its_own_configs() -> None:
    assert conf_dir() == ROOT / "conf"  # where run.py's Hydra reads them


def test_a_missing_actuator_file_is_an_error_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "D.yaml"
    with pytest.raises(ValueError, match=f"config error: actuator: .*no file {missing}"):
        SoftActuatorEnv(str(missing))
    with pytest.raises(ValueError, match=f"no file {conf_dir() / 'actuator' / 'D.yaml'}"):
        SoftActuatorEnv("D")


def tree_files() -> list[str]:
    """The working tree's package files the wheel must carry, as the wheel names them."""
    out = [f"pmoloc/conf/{p.relative_to(ROOT / 'conf')}" for p in (ROOT / "conf").rglob("*.yaml")]
    for top in ("pmoloc", "experiments", "hydra_plugins"):
        out += [str(p.relative_to(ROOT)) for p in (ROOT / top).rglob("*.py")]
    return sorted(out)


def pip(cmd: list[str]) -> None:
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def build_wheel(tmp_path: Path) -> Path:
    """The wheel of the working tree, built from a copy (setuptools writes ``build/`` and
    ``*.egg-info`` beside the sources, and a stale ``build/`` would leak into the wheel)."""
    src = tmp_path / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    flags = "--no-deps --no-build-isolation --no-index --quiet".split()
    pip([sys.executable, "-m", "pip", "wheel", *flags, "-w", str(tmp_path / "dist"), str(src)])
    (wheel,) = (tmp_path / "dist").glob("pmoloc-*.whl")
    return wheel


def fresh_venv(tmp_path: Path, wheel: Path) -> Path:
    """A new venv with ``wheel`` installed (not editable) and this environment's
    site-packages on its path; returns its interpreter."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    shared = sysconfig.get_paths()["purelib"]
    # a plain path line: Python appends it to sys.path without running the .pth files there
    # (the editable install's finder among them)
    Path(site, "shared-site-packages.pth").write_text(shared + "\n")
    flags = "--no-deps --no-index --quiet".split()
    pip([sys.executable, "-m", "pip", "--python", str(python), "install", *flags, str(wheel)])
    return python


@pytest.mark.slow
@pytest.mark.process
def test_an_installed_wheel_runs_the_env_and_the_experiments_from_anywhere(
    tmp_path: Path,
) -> None:
    wheel = build_wheel(tmp_path)
    assert sorted(n for n in zipfile.ZipFile(wheel).namelist() if ".dist-info/" not in n) == (
        tree_files()
    )
    python = fresh_venv(tmp_path, wheel)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}

    def run(*args: str) -> str:
        out = subprocess.run(
            [str(python), *args], cwd=elsewhere, env=env, text=True, capture_output=True
        )
        assert out.returncode == 0, out.stderr
        return out.stdout

    venv = python.parent.parent
    got = json.loads(run("-c", ENV_SCRIPT, "B", "0"))
    assert Path(got["pmoloc"]).is_relative_to(venv), got["pmoloc"]
    assert Path(got["conf"]).is_relative_to(venv), got["conf"]
    assert got["parameters"] == as_json(run_py_plant("B"))
    ours = {p.parent.name for p in (ROOT / "hydra_plugins").glob("*/__init__.py")}
    assert ours <= set(got["plugins"]), got["plugins"]

    from experiments.studies import ENTRIES

    listed = run("-m", "experiments", "list").splitlines()
    assert [line.split()[0] for line in listed] == list(ENTRIES)

    # without the installed actuator files: an error that names the missing file
    shutil.rmtree(Path(got["conf"]) / "actuator")
    out = subprocess.run(
        [str(python), "-c", ENV_SCRIPT, "B", "0"],
        cwd=elsewhere,
        env=env,
        text=True,
        capture_output=True,
    )
    expected = (
        f"config error: actuator: no actuator file {Path(got['conf']) / 'actuator' / 'B.yaml'}"
    )
    assert out.returncode != 0 and expected in out.stderr, out.stderr
