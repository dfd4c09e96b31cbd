"""A study's conclusion over its conditions: :func:`finding` decides the conditions' deciding
tests as one Holm family (:func:`pmoloc.analysis.verdicts.decide`) and writes the one sentence
a reader can trust: where the claim holds, where it is reversed, what is shown negligible and
what decides nothing (docs/verdicts.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from experiments.figures.types import Primary
from pmoloc.analysis import verdicts

#: a condition's role (:data:`pmoloc.analysis.verdicts.ROLES`) as the heatmap's word for it
CELL_WORDS = {
    "for": "reproduced",
    "against": "contradicted",
    "negligible": "equivalent",
    "equivalent": "equivalent",
    "open": "inconclusive",
}


@dataclass(frozen=True)
class Finding:
    """A study's conclusion over its conditions (``R x C`` grids, row-major)."""

    verdict: str  #: a word of :data:`pmoloc.analysis.verdicts.WORDS`
    sentence: str  #: the one sentence a reader can trust, generated from the tests
    verdicts: tuple[tuple[str, ...], ...]  #: per condition: its part (CELL_WORDS)
    estimate: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    decision: verdicts.Decision | None = None
    cells: tuple[tuple[str, Primary], ...] = ()  #: (condition, deciding test), row-major


def _where(cells: Sequence[tuple[str, Primary]], unit: str, adjusted: dict[str, float]) -> str:
    def one(label: str, p: Primary) -> str:
        e = p.evidence
        ci = f" [{e.ci_low:+.2f}, {e.ci_high:+.2f}]" if math.isfinite(e.ci_low) else ""
        return f"{label} ({e.estimate:+.2f}{unit}{ci}, Holm p = {adjusted[label]:.3g})"

    return "; ".join(one(label, p) for label, p in cells)


def finding(
    claim: str,
    test: str,
    cells: Sequence[Sequence[tuple[str, Primary]]],
    unit: str = "",
    source: str = "The paper's claim",
) -> Finding:
    """Conclude a study from its conditions' deciding tests, one Holm family.

    Args:
        claim: the paper's claim, as a clause ("the saturating cost tracks better than the
            quadratic one").
        test: what each condition's test estimates, with its claimed side ("saturating −
            quadratic, mean tracking error, < 0").
        cells: ``R x C`` of ``(condition label, Primary)``.
        unit: appended to the estimates in the sentence.
        source: whose claim it is, the sentence's subject ("The hypothesis" for the studies
            that go beyond the paper).
    """
    flat = [c for row in cells for c in row]
    decision = verdicts.decide([p.evidence for _, p in flat])
    role = {label: r for (label, _), r in zip(flat, decision.roles, strict=True)}
    adjusted = {label: q for (label, _), q in zip(flat, decision.adjusted_p, strict=True)}
    holds = [c for c in flat if role[c[0]] == "for"]
    against = [c for c in flat if role[c[0]] == "against"]
    small = [c for c in flat if role[c[0]] in ("negligible", "equivalent")]
    n = len(flat)
    head = f"{source} that {claim}"
    how = f"{test}; Holm over the {n} conditions, SESOI ±{flat[0][1].evidence.sesoi:g}{unit}"
    parts = []
    if holds:
        parts.append(
            f"holds under {len(holds)} of the {n} tried conditions ({how}): "
            f"{_where(holds, unit, adjusted)}"
        )
    else:
        parts.append(f"holds under none of the {n} tried conditions ({how})")
    if against:
        parts.append(f"it is reversed under {_where(against, unit, adjusted)}")
    if small:
        parts.append(f"{len(small)} show an effect within ±SESOI (equivalent)")
    rest = n - len(holds) - len(against) - len(small)
    if rest:
        parts.append(f"{'the other ' if rest < n else ''}{rest} decide nothing at this many seeds")
    text = f"{head} " + "; ".join(parts)
    if decision.underpowered:
        text += " (underpowered: see the power analysis)"
    est = np.array([[p.evidence.estimate for _, p in row] for row in cells], dtype=float)
    return Finding(
        decision.verdict,
        text + ".",
        tuple(tuple(CELL_WORDS[role[label]] for label, _ in row) for row in cells),
        est,
        np.array([[p.evidence.ci_low for _, p in row] for row in cells], dtype=float),
        np.array([[p.evidence.ci_high for _, p in row] for row in cells], dtype=float),
        decision,
        tuple(flat),
    )
