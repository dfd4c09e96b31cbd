"""Where the config files are: ``conf/`` of the source checkout the package is imported from
(where ``run.py`` and Hydra read it), else the copy installed with the package, ``pmoloc/conf/``
(package data of the wheel, ``[tool.setuptools]`` in ``pyproject.toml``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]  # pmoloc/


def conf_dir() -> Path:
    """The config directory: ``<checkout>/conf`` when ``pmoloc/`` lies in a source checkout
    (``pyproject.toml`` and ``conf/config.yaml`` beside it), else the installed
    ``pmoloc/conf`` (found with :mod:`importlib.resources`). It is returned even if it does
    not exist: whoever reads a file from it names the missing file."""
    checkout = _PACKAGE.parent
    if (checkout / "pyproject.toml").is_file() and (checkout / "conf" / "config.yaml").is_file():
        return checkout / "conf"
    return Path(str(resources.files("pmoloc").joinpath("conf")))
