"""The command ``python -m pmoloc.aggregate`` (:func:`main`) and the aggregate on a sweep's
parent run (:func:`log_to_run`)."""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

from pmoloc.analysis.aggregate.groups import AggregateError, collect
from pmoloc.analysis.aggregate.result import PAIR_METRICS, AggregateResult, aggregate, figure


def _slug(label: str) -> str:
    """A group label as the first part of a metric name: ``"controller=pmoloc seed=0"`` ->
    ``"controller pmoloc seed 0"``, ``"M=12 (random)"`` -> ``"M 12 random"`` (MLflow allows
    letters, digits, ``_ - . / :`` and spaces: the rest becomes a space, runs of them one)."""
    text = re.sub(r"[^0-9A-Za-z_.\-]+", " ", label.replace("=", " ")).strip()
    return re.sub(r"\.{2,}", ".", text)[:180] or "default"


def metric_name(label: str, metric: str, field: str) -> str:
    """A parent run's metric: ``"controller pmoloc/mean_tracking_error mean"`` -- the group,
    then ``/`` (the MLflow UI sorts charts into one section per group), then what it is."""
    return f"{_slug(label)}/{metric} {field}"


def log_to_run(client: Any, run_id: str, result: AggregateResult) -> None:
    """Log the four artifacts and the metrics ``<group>/<metric> mean|ci_low|ci_high``
    (:func:`metric_name`)."""
    from mlflow.entities import Metric

    client.log_text(run_id, result.to_csv(), "aggregate.csv")
    client.log_text(run_id, result.pairs_csv(), "aggregate_pairs.csv")
    client.log_text(run_id, result.to_markdown(), "aggregate.md")
    fig = figure(result)
    client.log_figure(run_id, fig, "aggregate.png")
    fig.clf()
    now = int(time.time() * 1000)
    batch = [
        Metric(metric_name(g.label, m, f), float(v), now, 0)
        for g in result.groups
        for m in PAIR_METRICS
        if m in g.stats
        for f in ("mean", "ci_low", "ci_high")
        if math.isfinite(v := getattr(g.stats[m], f))
    ]
    for i in range(0, len(batch), 1000):
        client.log_batch(run_id, metrics=batch[i : i + 1000])


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status (2: nothing to aggregate)."""
    parser = argparse.ArgumentParser(
        prog="python -m pmoloc.aggregate",
        description="Aggregate runs over seeds: per-group 95 % CIs, paired comparisons.",
    )
    add = parser.add_argument
    add("target", help="a parent run id (its child runs) or an experiment name (its leaf runs)")
    add("--tracking-uri", help="default: $MLFLOW_TRACKING_URI, else sqlite:///<project>/mlflow.db")
    add(
        "--out",
        type=Path,
        help="write aggregate.{csv,md,png}, aggregate_pairs.csv here "
        "(default: the current directory; for a run id only with --out or --no-log)",
    )
    add("--no-log", action="store_true", help="do not log the aggregate to the parent run")
    args = parser.parse_args(argv)

    from pmoloc.errors import StoreError, one_line
    from pmoloc.tracking.tracker import default_tracking_uri

    uri = args.tracking_uri or default_tracking_uri()
    try:
        return _main(args, uri)
    except StoreError as exc:
        print(f"aggregate: {one_line(exc)}", file=sys.stderr)
    except OSError as exc:  # --out where nothing can be written
        where = exc.filename or args.out
        print(f"aggregate: cannot write {where}: {exc.strerror or exc}", file=sys.stderr)
    except Exception as exc:  # MLflow's and SQLAlchemy's errors (a corrupt store): one line
        print(f"aggregate: MLflow store {uri}: {one_line(exc)}", file=sys.stderr)
    return 1


def _main(args: argparse.Namespace, uri: str) -> int:
    from pmoloc.tracking.store import check_store_uri
    from pmoloc.tracking.store import client as store_client

    run_id = None
    check_store_uri(uri)
    try:
        if uri.startswith("sqlite:///") and not Path(uri[len("sqlite:///") :]).is_file():
            raise AggregateError(f"no MLflow store at {uri}")
        client = store_client(uri)
        if re.fullmatch(r"[0-9a-f]{32}", args.target):
            try:
                run_id = client.get_run(args.target).info.run_id
            except Exception:
                if client.get_experiment_by_name(args.target) is None:
                    raise AggregateError(f"no run or experiment {args.target!r}") from None
        records = collect(client, run_id, None if run_id else args.target)
    except AggregateError as exc:
        print(f"aggregate: {exc}", file=sys.stderr)
        return 2
    result = aggregate(records)
    if run_id is None or args.out is not None or args.no_log:
        out = args.out or Path.cwd()
        result.write(out)
        print(f"wrote {out}/aggregate.{{csv,md,png}}, aggregate_pairs.csv", file=sys.stderr)
    if run_id is not None and not args.no_log:
        log_to_run(client, run_id, result)
        print(f"logged the aggregate to run {run_id}", file=sys.stderr)
    print(result.to_markdown())
    return 0
