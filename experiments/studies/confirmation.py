"""A study's held-out confirmation: the conditions that survived Holm in the exploratory
stage (seeds ``0..K-1``), judged again at fresh seeds (:data:`CONFIRM_START` on), one Holm
family over them. The set to confirm is chosen by the exploratory data and tested on
independent seeds, so the confirmatory test keeps its error rate (docs/verdicts.md)."""

from __future__ import annotations

from dataclasses import dataclass

from experiments.studies.finding import Finding

MIN_SEEDS = 10  #: the fewest seeds a study should run at (the power floor, docs/verdicts.md)
CONFIRM_START = 1000  #: the held-out confirmation's first seed (the exploration: 0..K-1)


@dataclass(frozen=True)
class Confirmation:
    """A study's held-out confirmation: its surviving conditions judged again at fresh seeds.

    Attributes:
        conditions: the confirmed conditions ``(row, column)``, in the grid's order.
        explored: each one's role in the exploratory stage (``for`` / ``against``).
        seeds: the fresh seeds.
        finding: the confirmatory finding (Holm over ``conditions``); ``None``: nothing to
            confirm.
    """

    conditions: tuple[tuple[str, str], ...]
    explored: tuple[str, ...]
    seeds: tuple[int, ...]
    finding: Finding | None

    @property
    def replicated(self) -> tuple[bool, ...]:
        """Per condition: its test survives Holm again, on the same side."""
        if self.finding is None:
            return ()
        now = self.finding.decision.roles
        return tuple(a == b for a, b in zip(self.explored, now, strict=True))

    @property
    def word(self) -> str:
        """``replicates`` (every confirmed condition), ``partly replicates``, ``does not
        replicate``, or ``nothing to confirm``."""
        if self.finding is None:
            return "nothing to confirm"
        k = sum(self.replicated)
        if k == len(self.conditions):
            return "replicates"
        return "partly replicates" if k else "does not replicate"

    def sentence(self) -> str:
        """What the held-out stage found, in one line."""
        if self.finding is None:
            return (
                "No condition survived Holm in the exploratory stage, so there is nothing "
                "to confirm (no held-out runs)."
            )
        d = self.finding.decision
        n = len(self.conditions)
        parts = []
        for (r, c), was, now, q, p in zip(
            self.conditions, self.explored, d.roles, d.adjusted_p, self.finding.cells, strict=True
        ):
            e = p[1].evidence
            ok = "replicates" if was == now else "does not replicate"
            parts.append(
                f"{r}, {c} ({was} → {now}: {e.estimate:+.2f} [{e.ci_low:+.2f}, "
                f"{e.ci_high:+.2f}], Holm p = {q:.3g}; {ok})"
            )
        return (
            f"{sum(self.replicated)} of the {n} surviving condition(s) replicate at seeds "
            f"{self.seeds[0]}-{self.seeds[-1]} (n = {len(self.seeds)}; the same test, Holm "
            f"over the {n} confirmed condition(s), α = 0.05; confirmatory verdict: "
            f"{d.verdict}): " + "; ".join(parts) + "."
        )
