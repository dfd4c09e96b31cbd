"""The documentation: the site builds strictly, the README's links resolve, and the docs speak
of the project only.

* ``mkdocs build --strict`` (the command ``make docs`` runs) into a temporary directory: no
  broken link, anchor or reference, no page left out of the navigation, every docstring of the
  API pages parsed; the API pages hold the documented names;
* every relative link of ``README.md`` names a file of the repository;
* no text a reader sees (README, ``docs/``, examples, code comments and docstrings, configs,
  help texts) points at a file outside the repository or speaks of how the project was made
  (issue numbers, sessions, one machine's history).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.process
def test_the_docs_site_builds_strictly(tmp_path: Path) -> None:
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mkdocs",
            "build",
            "--strict",
            "--site-dir",
            str(site),
            "--config-file",
            str(ROOT / "mkdocs.yml"),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "WARNING" not in proc.stderr, proc.stderr[-4000:]
    # the design pages and the API reference, rendered from the docstrings
    for page in ("method", "plants", "metrics", "command-line", "api/loop", "api/pmoloc"):
        assert (site / page / "index.html").is_file(), page
    api = (site / "api" / "loop" / "index.html").read_text()
    assert "run_closed_loop" in api and "LoopConfig" in api
    assert "PmolocController" in (site / "api" / "pmoloc" / "index.html").read_text()
    # the docstrings' Sphinx roles (:class:`~a.B`) are shown as code, not as literal text
    roles = re.compile(r":(class|func|meth|mod|attr|data):<code>")
    assert not [p for p in (site / "api").rglob("*.html") if roles.search(p.read_text())]


def test_every_relative_link_of_the_readme_names_a_file() -> None:
    readme = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)\s]+)\)", readme)
    relative = [link.split("#")[0] for link in links if not re.match(r"[a-z]+:|#", link)]
    assert len(relative) > 20  # the results table, the docs pages, the project files
    missing = [link for link in relative if not (ROOT / link).exists()]
    assert not missing, missing


# Words that point outside the repository or narrate how the project was made.
OUTSIDE = re.compile(
    r"\.\./shared|shared/(DESIGN|paper|reference)|DESIGN(\.md)?\s*§|DESIGN\.md|§\s*\d"
    r"|\bissue \d+|\bissue's\b|\bthis session\b|\bsession's\b|\bthe lead\b|\bissue owner\b"
    r"|\bmeasured here\b",
    re.IGNORECASE,
)
READER_FACING = (
    "README.md",
    "CHANGELOG.md",
    "docs",
    "examples",
    "pmoloc",
    "experiments",
    "run.py",
    "scripts",
    "conf",
    "hydra_plugins",
    "data/README.md",
    "mkdocs.yml",
)


TEXT = (".md", ".py", ".yaml", ".yml", ".txt", ".cff")


def test_no_text_points_outside_the_repository_or_narrates_its_making() -> None:
    listed = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "--", *READER_FACING],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout.split()
    texts = [p for p in listed if p.endswith(TEXT) and (ROOT / p).is_file()]
    assert len(texts) > 50
    hits = [
        f"{path}:{n}: {line.strip()}"
        for path in texts
        for n, line in enumerate((ROOT / path).read_text().splitlines(), 1)
        if OUTSIDE.search(line)
    ]
    assert not hits, "\n".join(hits)
