"""Numbers about runs: statistics over seeds (:mod:`~pmoloc.analysis.stats`), verdicts
(:mod:`~pmoloc.analysis.verdicts`), sweep aggregates (:mod:`~pmoloc.analysis.aggregate`), the
model's diagnostics (:mod:`~pmoloc.analysis.diagnostics`) and the figures
(:mod:`~pmoloc.analysis.plots`)."""
