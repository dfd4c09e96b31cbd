"""MkDocs hook (``mkdocs.yml``: ``hooks``): the docstrings' Sphinx cross-reference roles shown
as code.

The docstrings name other objects the Sphinx way, ``:class:`~pmoloc.models.gp.GPConfig```;
mkdocstrings renders the role's text literally (``:class:`` before the code span). This hook
drops the role and, as Sphinx does for a leading ``~``, keeps only the last dotted component.
"""

from __future__ import annotations

import re

ROLE = re.compile(r":(?:class|func|meth|mod|attr|data|exc|obj|const):<code>(~?)([^<]*)</code>")


def _code(match: re.Match[str]) -> str:
    tilde, target = match.groups()
    return f"<code>{target.rsplit('.', 1)[-1] if tilde else target}</code>"


def on_page_content(html: str, **_: object) -> str:
    """Rewrite every ``:role:<code>target</code>`` of a rendered page to ``<code>target</code>``."""
    return ROLE.sub(_code, html)
