"""One verdict from several tests: multiplicity, equivalence, power, robust and censored tests.

A claim is judged on its primary tests, each an :class:`Evidence`; :func:`decide` (one Holm
family) and :func:`decide_all` (a conjunction) turn them into one word of :data:`WORDS` and an
*underpowered* flag. The words, the rules and their error rates: docs/verdicts.md.
"""

from pmoloc.analysis.verdicts.decision import (
    ROLES,
    WORDS,
    Decision,
    decide,
    decide_all,
    holm,
    verdict_words,
)
from pmoloc.analysis.verdicts.evidence import ALPHA, Evidence, rate_evidence, t_evidence
from pmoloc.analysis.verdicts.power import (
    MIN_SEEDS,
    POWER,
    power,
    rate_power,
    seeds_needed,
    signflip_power,
    t_power,
)
from pmoloc.analysis.verdicts.resampling import (
    EXACT_MAX_N,
    FLIP_SEED,
    N_FLIPS,
    N_RESAMPLES,
    bca_ci,
    signflip_evidence,
    signflip_p,
)
from pmoloc.analysis.verdicts.survival import (
    LogRank,
    Median,
    censored,
    km_median,
    logrank,
    logrank_evidence,
    restricted_mean,
)

__all__ = [
    "ALPHA",
    "EXACT_MAX_N",
    "FLIP_SEED",
    "MIN_SEEDS",
    "N_FLIPS",
    "N_RESAMPLES",
    "POWER",
    "ROLES",
    "WORDS",
    "Decision",
    "Evidence",
    "LogRank",
    "Median",
    "bca_ci",
    "censored",
    "decide",
    "decide_all",
    "holm",
    "km_median",
    "logrank",
    "logrank_evidence",
    "power",
    "rate_evidence",
    "rate_power",
    "restricted_mean",
    "seeds_needed",
    "signflip_evidence",
    "signflip_p",
    "signflip_power",
    "t_evidence",
    "t_power",
    "verdict_words",
]
