"""Aggregate runs over seeds: per-group means with CIs inside each metric's range and paired
comparisons by seed, as tables, files, a figure and the metrics of a sweep's parent run;
``python -m pmoloc.aggregate <parent run id | experiment name>`` does it from the store
(docs/sweeps.md).

Only FINISHED runs are averaged (FAILED/KILLED are counted in ``failed``, RUNNING in ``runs``);
a metric missing or NaN on a run is not in its n; of two finished runs of one group and seed
both are averaged, the later one is paired.
"""

from pmoloc.analysis.aggregate.command import log_to_run, main, metric_name
from pmoloc.analysis.aggregate.groups import (
    JOB_TAG,
    OVERRIDES_TAG,
    PER_ITERATION,
    AggregateError,
    RunRecord,
    child_runs,
    collect,
    group_of,
    is_bookkeeping,
    is_run_level,
    override_key,
    record_of,
    split_overrides,
)
from pmoloc.analysis.aggregate.result import (
    FIELDS,
    FIGURE_METRICS,
    KEY_METRICS,
    PAIR_METRICS,
    UNITS,
    AggregateResult,
    Group,
    Pair,
    aggregate,
    figure,
)
from pmoloc.analysis.aggregate.summaries import (
    FRACTION_METRICS,
    POSITIVE_SUFFIXES,
    RATE_METRICS,
    ci_method,
    describe_metric,
)

__all__ = [
    "FIELDS",
    "FIGURE_METRICS",
    "FRACTION_METRICS",
    "JOB_TAG",
    "KEY_METRICS",
    "OVERRIDES_TAG",
    "PAIR_METRICS",
    "PER_ITERATION",
    "POSITIVE_SUFFIXES",
    "RATE_METRICS",
    "UNITS",
    "AggregateError",
    "AggregateResult",
    "Group",
    "Pair",
    "RunRecord",
    "aggregate",
    "child_runs",
    "ci_method",
    "collect",
    "describe_metric",
    "figure",
    "group_of",
    "is_bookkeeping",
    "is_run_level",
    "log_to_run",
    "main",
    "metric_name",
    "override_key",
    "record_of",
    "split_overrides",
]
