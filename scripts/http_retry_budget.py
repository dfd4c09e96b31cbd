"""How long MLflow's HTTP client keeps retrying a tracking server that is down.

Times one read (``get_experiment_by_name``: GET) and one write that is not idempotent
(``create_run``: POST) against a loopback port where nothing listens (connection refused),
with the current ``MLFLOW_HTTP_REQUEST_*`` settings, and prints the delays the urllib3 retry
policy would sleep. A measurement, not a test (about 4 minutes with MLflow's defaults)::

    .venv/bin/python scripts/http_retry_budget.py
    MLFLOW_HTTP_REQUEST_MAX_RETRIES=10 MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR=4 \
        .venv/bin/python scripts/http_retry_budget.py --expected-only
"""

from __future__ import annotations

import argparse
import socket
import time

from mlflow.environment_variables import (
    MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR,
    MLFLOW_HTTP_REQUEST_BACKOFF_JITTER,
    MLFLOW_HTTP_REQUEST_MAX_RETRIES,
    MLFLOW_HTTP_REQUEST_TIMEOUT,
)


def expected_sleeps(retries: int, factor: float, backoff_max: float = 120.0) -> list[float]:
    """urllib3's ``Retry.get_backoff_time`` before each retry, without the jitter: no sleep
    before the first retry, then ``factor * 2**(n-1)`` for the n-th consecutive error, at most
    ``backoff_max`` (urllib3's ``DEFAULT_BACKOFF_MAX``)."""
    return [
        0.0 if n <= 1 else min(backoff_max, factor * 2 ** (n - 1)) for n in range(1, retries + 1)
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--expected-only", action="store_true", help="print the policy, time nothing")
    args = ap.parse_args()
    retries, factor = (
        MLFLOW_HTTP_REQUEST_MAX_RETRIES.get(),
        MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR.get(),
    )
    jitter, timeout = MLFLOW_HTTP_REQUEST_BACKOFF_JITTER.get(), MLFLOW_HTTP_REQUEST_TIMEOUT.get()
    sleeps = expected_sleeps(retries, factor)
    print(
        f"MLFLOW_HTTP_REQUEST_MAX_RETRIES={retries} BACKOFF_FACTOR={factor} "
        f"BACKOFF_JITTER={jitter} TIMEOUT={timeout} s"
    )
    print(
        f"sleeps before the retries: {sleeps} s: {sum(sleeps):.0f} s "
        f"(+ up to {jitter * max(0, retries - 1):.0f} s jitter)"
    )
    if args.expected_only:
        return
    import mlflow

    with socket.socket() as s:  # a free loopback port, closed again: connection refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    client = mlflow.MlflowClient(f"http://127.0.0.1:{port}")
    for name, call in [
        ("get_experiment_by_name (GET)", lambda: client.get_experiment_by_name("x")),
        ("create_run (POST)", lambda: client.create_run("0")),
    ]:
        tic = time.monotonic()
        try:
            call()
            outcome = "succeeded?"
        except Exception as exc:
            outcome = f"{type(exc).__name__}: {str(exc).splitlines()[0][:120]}"
        print(f"{name}: gave up after {time.monotonic() - tic:.1f} s: {outcome}", flush=True)


if __name__ == "__main__":
    main()
