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
_to_sweep = forward(__name__, "pmoloc.integrations.hydra_callbacks")
_to_job = forward(__name__, "pmoloc.integrations.sweep_job")


def __getattr__(name: str):  # noqa: N807  (the module hook Python looks up)
    return (_to_job if name in _JOB else _to_sweep)(name)
