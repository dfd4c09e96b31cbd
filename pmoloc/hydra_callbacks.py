"""Moved to :mod:`pmoloc.integrations.hydra_callbacks` (the sweep's parent run) and
:mod:`pmoloc.integrations.sweep_job` (inside a job); its names forward from here, with a
``DeprecationWarning``, for one release."""

from pmoloc._moved import forward

_JOB = frozenset(
    {
        "PARENT_FILE",
        "URI_FILE",
        "SWEPT_FILE",
        "JOB_TAG",
        "INVALID_JOB_KEY",
        "swept_keys",
        "child_run_name",
        "in_multirun",
        "job_number",
        "task_overrides",
        "sweep_child_name",
        "parent_run_id",
        "record_failed_job",
        "encode_invalid_job",
        "decode_invalid_job",
    }
)
__getattr__ = forward(
    __name__,
    "pmoloc.integrations.hydra_callbacks",
    moved=dict.fromkeys(_JOB, "pmoloc.integrations.sweep_job"),
)
