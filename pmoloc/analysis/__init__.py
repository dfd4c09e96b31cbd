"""Numbers about runs: paired statistics (:mod:`~pmoloc.analysis.stats`), verdicts
(:mod:`~pmoloc.analysis.verdicts`), sweep aggregates, the model's diagnostics and the plots."""
