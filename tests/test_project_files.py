"""The files every release carries: one version, a license, a citation, a changelog.

The version is written once, ``pmoloc.__version__``; the build reads it from there
(``[tool.setuptools.dynamic]`` in ``pyproject.toml``), and the citation and the changelog name
the same version.
"""

from __future__ import annotations

import re
from pathlib import Path

import yaml
from setuptools.config.pyprojecttoml import read_configuration

import pmoloc

ROOT = Path(__file__).resolve().parents[1]


def test_the_build_reads_the_one_version_the_package_states() -> None:
    assert re.fullmatch(r"\d+\.\d+\.\d+", pmoloc.__version__)
    config = read_configuration(ROOT / "pyproject.toml", expand=True)
    assert config["project"]["version"] == pmoloc.__version__
    assert config["project"]["dynamic"] == ["version"]
    # the version is written nowhere else in pyproject.toml
    assert not re.search(r"^version\s*=\s*\"", (ROOT / "pyproject.toml").read_text(), re.MULTILINE)


def test_the_changelog_and_the_citation_name_that_version() -> None:
    changelog = (ROOT / "CHANGELOG.md").read_text()
    versions = re.findall(r"^## \[(\d+\.\d+\.\d+)\]", changelog, re.MULTILINE)
    assert versions and versions[0] == pmoloc.__version__  # the newest first
    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert citation["cff-version"] == "1.2.0" and citation["version"] == pmoloc.__version__
    assert citation["license"] == "MIT"
    paper = citation["preferred-citation"]
    assert paper["title"].startswith("A Probabilistic Model-based Online Learning Optimal Control")
    assert [a["family-names"] for a in paper["authors"]] == ["Tang", "Heung", "Tong", "Li"]
    for entry in (citation, paper):
        assert entry["type"] and entry["title"] and entry["authors"]


def test_the_license_is_the_one_pyproject_declares() -> None:
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "The PMOLOC authors" in text
    assert 'license = "MIT"' in (ROOT / "pyproject.toml").read_text()
