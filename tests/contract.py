"""Names the user's scripts rely on (docs/metrics.md, docs/conventions.md), written out here
on purpose: the tests check the code against this list, not against the code's own definitions."""

#: the per-run metric names of docs/metrics.md (summary.json keys; in MLflow all but the two
#: iteration indices when never reached, see OPTIONAL_METRICS)
SECTION8_METRICS = (
    "mean_tracking_error",
    "final_tracking_error",
    "converged_iteration",
    "sustained_iteration",
    "converged",
    "rise_time_s",
    "settling_time_s",
    "overshoot_pct",
    "compute_time_s",
    "model_time_s",
    "policy_time_s",
    "mean_steady_state_error",
)

#: absent from MLflow (``null`` in summary.json) when the run never reached ε: no sentinels
OPTIONAL_METRICS = ("converged_iteration", "sustained_iteration")
