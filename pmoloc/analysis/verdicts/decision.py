"""One verdict from a claim's primary tests: the words (:data:`WORDS`), Holm's step-down
adjustment (:func:`holm`), the rule for one family (:func:`decide`) and for a conjunction
(:func:`decide_all`), with their error rates (docs/verdicts.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pmoloc.analysis.stats.sample import ToDict
from pmoloc.analysis.verdicts.evidence import ALPHA, SIDE, Evidence, check_claim
from pmoloc.analysis.verdicts.power import POWER, power

#: the verdict words; "underpowered" is a flag beside them (:class:`Decision`)
WORDS = ("reproduced", "contradicted", "mixed", "equivalent", "inconclusive")


def holm(p_values: Sequence[float] | np.ndarray) -> np.ndarray:
    """Holm–Bonferroni adjusted p-values, in the input order (along the last axis).

    ``adjusted[(i)] = max_{j <= i} min(1, (m - j + 1) p_(j))`` over the ascending order; a test
    is rejected at family-wise level α iff its adjusted p < α (Holm 1979), under any
    dependence between the tests. NaN p-values (tests that decide nothing) count in ``m``, as
    p = 1, and stay NaN. A 2-D input ``(S, m)`` adjusts each row (S families of m tests).
    """
    p = np.asarray(p_values, dtype=float)
    if p.ndim not in (1, 2):
        raise ValueError(f"p_values must be 1-D (or 2-D: rows of families), got shape {p.shape}")
    q = np.where(np.isnan(p), 1.0, p)
    if np.any((q < 0) | (q > 1)):
        raise ValueError(f"p-values must be in [0, 1], got {p.tolist()}")
    m = q.shape[-1]
    order = np.argsort(q, axis=-1, kind="stable")
    ranked = np.take_along_axis(q, order, axis=-1)
    stepped = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * ranked), axis=-1)
    out = np.empty_like(q)
    np.put_along_axis(out, order, stepped, axis=-1)
    out[np.isnan(p)] = math.nan
    return out


@dataclass(frozen=True)
class Decision(ToDict):
    """A claim's verdict from its primary tests."""

    verdict: str  #: one of WORDS
    underpowered: bool  #: some test's power at its SESOI (level α / m) is below POWER
    raw_p: tuple[float, ...]  #: each test's two-sided p, in input order
    adjusted_p: tuple[float, ...]  #: Holm-adjusted
    roles: tuple[str, ...]  #: "for", "against", "negligible", "equivalent" or "open"
    power: tuple[float, ...]  #: each test's power at its SESOI at level α / m
    alpha: float
    rule: str  #: the rule, in one line


ROLES = ("open", "for", "against", "negligible", "equivalent")  #: a test's part in a verdict


def verdict_words(
    p_values: Sequence[float] | np.ndarray,
    p_equivalence: Sequence[float] | np.ndarray,
    estimates: Sequence[float] | np.ndarray,
    expect: Sequence[str],
    alpha: float = ALPHA,
) -> tuple[np.ndarray, np.ndarray]:
    """The rule of :func:`decide` on arrays: ``(words, roles)`` of S families of m tests.

    Args:
        p_values, p_equivalence, estimates: shape ``(m,)`` (one family) or ``(S, m)``.
        expect: shape ``(m,)``, each test's claimed sign ("less" / "greater").

    Returns:
        ``words`` of shape ``()`` or ``(S,)`` (of :data:`WORDS`) and ``roles`` of the input's
        shape (of :data:`ROLES`).
    """
    p = np.asarray(p_values, dtype=float)
    p_eq = np.asarray(p_equivalence, dtype=float)
    est = np.asarray(estimates, dtype=float)
    if not p.shape == p_eq.shape == est.shape or p.shape[-1:] != (len(expect),):
        raise ValueError(
            f"shapes differ: p {p.shape}, p_equivalence {p_eq.shape}, "
            f"estimates {est.shape}, expect ({len(expect)},)"
        )
    for e in expect:
        check_claim(e, 1.0)
    sides = np.array([SIDE[e] for e in expect])
    survives = holm(p) < alpha  # NaN compares False
    small = p_eq < alpha
    claimed = np.sign(est) == sides
    role = np.where(survives, np.where(small, 3, np.where(claimed, 1, 2)), np.where(small, 4, 0))
    has_for, has_against = np.any(role == 1, axis=-1), np.any(role == 2, axis=-1)
    all_small = np.all(role >= 3, axis=-1)
    word = np.select([has_for & has_against, has_for, has_against, all_small], [2, 0, 1, 3], 4)
    return np.asarray(WORDS)[word], np.asarray(ROLES)[role]


def decide(evidence: Sequence[Evidence], alpha: float = ALPHA, target: float = POWER) -> Decision:
    """The verdict of a claim made of ``m`` primary tests, controlling errors at ``alpha``.

    Each test's two-sided p against no effect is Holm-adjusted over the ``m`` tests. A test
    *survives* if its adjusted p < α, and is *negligible* if its TOST p < α (its (1 − 2α) CI
    lies inside ±SESOI). Its role: ``for`` (survives, estimate on the claimed side, not
    negligible), ``against`` (survives on the other side, not negligible), ``negligible``
    (survives but shown smaller than the SESOI), ``equivalent`` (does not survive, TOST p < α)
    or ``open``. The verdict:

    * **mixed** -- some test for and some against;
    * **reproduced** -- some for, none against; **contradicted** -- some against, none for;
    * **equivalent** -- every test negligible or equivalent: all effects within ±SESOI;
    * **inconclusive** -- otherwise (including tests that decide nothing: NaN p).

    An effect significant against 0 whose (1 − 2α) CI lies inside ±SESOI is smaller than the
    smallest effect of interest: it never reproduces or contradicts (it is ``negligible``).
    One significant with a CI reaching past the SESOI counts for (or against) the claim.

    Error rates (valid under any dependence between the tests): when no effect exists (all
    true effects 0), P(reproduced, contradicted or mixed) <= α, Holm's family-wise error rate,
    and P(reproduced) <= α (≈ α/2 for symmetric tests). When some true effect lies outside
    ±SESOI, P(equivalent) <= α: each TOST is a level-α test and "every effect is within
    ±SESOI" is an intersection-union claim (Berger 1982), so no adjustment is needed.

    The *underpowered* flag is set when some test's power at an effect of its SESOI, at level
    α / m (Holm's first, strictest step), is below ``target``: a verdict that is not
    reproduced or contradicted may then be the design's, not the data's.

    Raises:
        ValueError: for an empty set.
    """
    ev = list(evidence)
    if not ev:
        raise ValueError("decide needs at least one primary test, got none")
    raw = np.array([e.p_value for e in ev], dtype=float)
    words, roles = verdict_words(
        raw, [e.p_equivalence for e in ev], [e.estimate for e in ev], [e.expect for e in ev], alpha
    )
    adj = holm(raw)
    word, roles = str(words), tuple(str(r) for r in roles)
    powers = tuple(power(e, alpha / len(ev)) for e in ev)
    weak = any(not p >= target for p in powers)  # NaN power (no spread known) is weak
    rule = (
        f"Holm over {len(ev)} primary test(s) at family-wise α = {alpha:g}; TOST at each "
        f"SESOI; power at the SESOI at α/{len(ev)}"
    )
    return Decision(
        word,
        weak,
        tuple(float(p) for p in raw),
        tuple(float(q) for q in adj),
        tuple(roles),
        powers,
        float(alpha),
        rule,
    )


def decide_all(
    evidence: Sequence[Evidence], alpha: float = ALPHA, target: float = POWER
) -> Decision:
    """The verdict of a claim that holds only if *every* one of its ``m`` parts holds.

    "Settles in < 2 s and overshoots < 5 %", "every design converges": a conjunction. Each
    part is tested at level α itself (no Holm step for the claim's side), because the claim
    is an intersection of the parts' alternatives: an intersection-union test (Berger 1982).
    A part's role:

    * ``for`` -- its raw two-sided p < α on the claimed side and not shown negligible;
    * ``against`` -- its Holm-adjusted p < α on the other side and not shown negligible;
    * ``negligible`` (p < α but TOST p < α), ``equivalent`` (TOST p < α only), else ``open``.

    The verdict: **contradicted** if some part is against (one failed part is enough);
    **reproduced** if every part is for; **equivalent** if every part is negligible or
    equivalent; **inconclusive** otherwise. *mixed* does not arise: a part against the claim
    defeats a conjunction whatever the others show.

    Error rates (under any dependence between the parts): when some part's true effect is 0
    or on the other side, P(reproduced) <= α/2 (that part's one-sided rejection alone has
    probability <= α/2); when no true effect is on the other side, P(contradicted) <= α
    (Holm's family-wise error rate over the "against" rejections); when some true effect lies
    outside ±SESOI, P(equivalent) <= α (intersection-union over the TOSTs).

    The *underpowered* flag: some part's power at its SESOI, at level α, is below ``target``
    (the power to reproduce the conjunction is at most the smallest part's).

    Raises:
        ValueError: for an empty set.
    """
    ev = list(evidence)
    if not ev:
        raise ValueError("decide_all needs at least one part, got none")
    for e in ev:
        check_claim(e.expect, e.sesoi)
    raw = np.array([e.p_value for e in ev], dtype=float)
    adj = holm(raw)
    small = np.array([e.p_equivalence for e in ev], dtype=float) < alpha
    claimed = np.array([np.sign(e.estimate) == SIDE[e.expect] for e in ev])
    sig = raw < alpha
    role = np.where(
        sig & claimed & ~small,
        1,
        np.where((adj < alpha) & ~claimed & ~small, 2, np.where(small, np.where(sig, 3, 4), 0)),
    )
    if np.any(role == 2):
        word = "contradicted"
    elif np.all(role == 1):
        word = "reproduced"
    elif np.all(role >= 3):
        word = "equivalent"
    else:
        word = "inconclusive"
    powers = tuple(power(e, alpha) for e in ev)
    weak = any(not p >= target for p in powers)
    rule = (
        f"conjunction of {len(ev)} part(s): every part at α = {alpha:g} for the claim "
        "(intersection-union), Holm for a part against it; TOST at each SESOI; power at "
        f"the SESOI at α = {alpha:g}"
    )
    return Decision(
        word,
        weak,
        tuple(float(p) for p in raw),
        tuple(float(q) for q in adj),
        tuple(str(ROLES[r]) for r in role),
        powers,
        float(alpha),
        rule,
    )
