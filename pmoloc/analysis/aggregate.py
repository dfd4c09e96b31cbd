"""Aggregate runs over seeds: per-group means with 95 % CIs, paired comparisons by seed.

A run's group is its non-seed overrides: the ``pmoloc.overrides`` tag that ``run.py`` sets,
without ``seed=``, ``mlflow.*`` and ``hydra.*`` (else the ``label`` tag of figure runs, else
the run name minus its seed part); its seed is the ``seed`` param. Per group and run-level
metric (all but :data:`PER_ITERATION` and ``iteration_*``, the ones logged at ``step = i``):
n, mean, std, 95 % t CI (:func:`pmoloc.analysis.stats.describe`). Two groups sharing ≥ 2 seeds are
compared on :data:`PAIR_METRICS` by :func:`pmoloc.analysis.stats.paired` (a − b, paired by seed).
Only FINISHED runs are averaged (FAILED/KILLED are counted in ``failed``, RUNNING in ``runs``);
a metric missing (``converged_iteration`` never reached) or NaN on a run is not in its n; of
two finished runs of one group and seed both are averaged, the later one is paired.

The Hydra sweep callback logs the result to a multirun's parent run; after the fact::

    python -m pmoloc.aggregate <parent run id | experiment name> [--tracking-uri URI]
                               [--out DIR] [--no-log]
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import math
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pmoloc.analysis import diagnostics

if TYPE_CHECKING:  # imported where used: scipy loads when aggregating, not on import
    from pmoloc.analysis import stats

OVERRIDES_TAG = "pmoloc.overrides"
JOB_TAG = "pmoloc.job"  #: a sweep child's Hydra job number
#: metrics logged per iteration (their latest value is no run-level number)
PER_ITERATION = ("tracking_error", "relative_error", "num_data", *diagnostics.METRICS)
KEY_METRICS = ("mean_tracking_error", "final_tracking_error", "converged", "compute_time_s")
PAIR_METRICS = ("mean_tracking_error", "final_tracking_error", "compute_time_s")
FIGURE_METRICS = ("mean_tracking_error", "compute_time_s")
UNITS = {"mean_tracking_error": "deg", "final_tracking_error": "deg", "compute_time_s": "s"}
FIELDS = ("n", "mean", "std", "ci_low", "ci_high")
#: 0/1 per run: a Clopper-Pearson CI of the rate (:func:`pmoloc.analysis.stats.describe_rate`)
RATE_METRICS = ("converged",)
#: positive per run (a t CI could reach below 0): :func:`pmoloc.analysis.stats.describe_positive`
POSITIVE_SUFFIXES = ("tracking_error", "_time_s", "_time_ms", "overshoot_pct", "_rmse_deg_mean")
#: in [0, 1] per run, not 0/1 (a run's mean coverage):
# :func:`pmoloc.analysis.stats.describe_fraction`
FRACTION_METRICS = ("model_coverage95_mean",)


def _kind(name: str) -> str:
    if name in RATE_METRICS:
        return "rate"
    if name in FRACTION_METRICS:
        return "fraction"
    return "positive" if name.endswith(POSITIVE_SUFFIXES) else "real"


def describe_metric(name: str, values: list[float]) -> stats.Summary:
    """The :class:`~pmoloc.analysis.stats.Summary` of metric ``name`` with a CI inside its range: a
    rate's Clopper-Pearson CI, a positive quantity's log-normal (Cox) CI, a fraction's
    bootstrap CI, else a t CI. Values outside the range the name implies get the t CI."""
    from pmoloc.analysis import stats

    finite = [v for v in values if math.isfinite(v)]
    kind = _kind(name)
    if kind == "rate" and all(v in (0.0, 1.0) for v in finite):
        return stats.describe_rate(values)
    if kind == "fraction" and all(0 <= v <= 1 for v in finite):
        return stats.describe_fraction(values)
    if kind == "positive" and all(v >= 0 for v in finite):
        return stats.describe_positive(values)
    return stats.describe(values)


def ci_method(name: str, values: list[float] | None = None) -> str:
    """How :func:`describe_metric` makes the CI of metric ``name`` (for the tables); with
    ``values``, of those: a positive quantity with a 0 among them has the bootstrap CI."""
    kind = _kind(name)
    if kind == "positive" and values is not None and any(v <= 0 for v in values):
        return "bootstrap"
    return {"rate": "Clopper-Pearson", "fraction": "bootstrap", "positive": "log-normal",
            "real": "t"}[kind]  # fmt: skip


class AggregateError(Exception):
    """Nothing to aggregate: an unknown run or experiment, or no runs."""


@dataclass
class RunRecord:
    """What aggregation needs of one run."""

    run_id: str
    group: str
    seed: int | None
    status: str
    metrics: dict[str, float]
    start_time: int = 0
    job: int | None = None  #: a sweep child's Hydra job number (the sweep's order)


@dataclass
class Group:
    """The runs of one group (oldest first) and a :class:`~pmoloc.analysis.stats.Summary` per
    metric."""

    key: str
    label: str
    records: list[RunRecord] = field(repr=False)
    stats: dict[str, stats.Summary] = field(default_factory=dict)
    runs: int = field(init=False)  #: runs in the group, whatever their status
    failed: int = field(init=False)  #: FAILED or KILLED runs
    seeds: list[int] = field(init=False)

    def __post_init__(self) -> None:
        self.runs = len(self.records)
        self.failed = sum(r.status in ("FAILED", "KILLED") for r in self.records)
        self.seeds = sorted({r.seed for r in self.records if r.seed is not None})

    def values(self, metric: str) -> list[float]:
        """The metric of the FINISHED runs that have it."""
        return [r.metrics[metric] for r in self.records if r.status == "FINISHED"
                and metric in r.metrics]  # fmt: skip

    def by_seed(self, metric: str) -> dict[int, float]:
        """seed -> the finite metric of the latest FINISHED run of that seed."""
        return {r.seed: v for r in self.records if r.status == "FINISHED" and r.seed is not None
                and math.isfinite(v := r.metrics.get(metric, math.nan))}  # fmt: skip


@dataclass
class Pair:
    """A paired comparison ``a − b`` (a :class:`~pmoloc.analysis.stats.Comparison`) on one
    metric."""

    metric: str
    a: str
    b: str
    comparison: stats.Comparison


def is_run_level(name: str) -> bool:
    """Whether metric ``name`` is a per-run metric (not a per-iteration one)."""
    return name not in PER_ITERATION and not name.startswith("iteration_")


def _int(text: Any, default: int | None = None) -> int | None:
    try:
        return int(float(text))
    except (TypeError, ValueError):
        return default


def split_overrides(overrides: str, sep: str | None = None) -> list[str]:
    """Joined overrides as a list: split at ``sep`` (default: whitespace), and a piece without
    ``=`` (nor a leading ``~``, a deletion) continues the one before -- the rest of a value
    that holds ``sep`` itself: ``"reference.values=[50, 70]"`` (space-joined, the
    ``pmoloc.overrides`` tag) and ``"reference.values=[50,70],seed=1"`` (comma-joined, Hydra's
    ``override_dirname``) each give their two overrides."""
    glue = " " if sep is None else sep
    out: list[str] = []
    for piece in overrides.split(sep):
        if not piece:
            continue
        if out and "=" not in piece and not piece.startswith("~"):
            out[-1] += glue + piece
        else:
            out.append(piece)
    return out


def override_key(override: str) -> str:
    """The key of an override: ``"+controller.sigma_c=0.2"`` -> ``"controller.sigma_c"``."""
    return override.lstrip("~+").split("=", 1)[0]


def is_bookkeeping(override: str) -> bool:
    """Whether an override says where or how a run is logged (``mlflow.*``, ``hydra.*``,
    ``hydra/launcher=...``), not what runs: left out of ``pmoloc.overrides`` and of groups."""
    return override_key(override).replace("/", ".").split(".")[0] in ("mlflow", "hydra")


def group_of(overrides: str) -> tuple[str, int | None]:
    """The group key (sorted overrides without seed, mlflow, hydra) and the seed override."""
    keep, seed = [], None
    for item in split_overrides(overrides):
        if override_key(item) == "seed":
            seed = _int(item.split("=", 1)[-1])
        elif not is_bookkeeping(item):
            keep.append(item)
    return " ".join(sorted(keep)), seed


_NAME_SEED = re.compile(r"[-_ ]?seed[-_=]?(\d+)")


def _name_group(name: str) -> tuple[str, int | None]:
    """Group and seed of a run name: ``a=1, seed=0 | b=2`` (a sweep job) or ``pmoloc-A-seed0``
    (a `` (smoke)`` mark is dropped)."""
    name = name.removesuffix(" (smoke)").replace(" | ", ",").replace(", ", ",")
    if "=" in name:
        return group_of(" ".join(split_overrides(name, ",")))
    match = _NAME_SEED.search(name)
    return _NAME_SEED.sub("", name).strip(), _int(match.group(1)) if match else None


def record_of(run: Any) -> RunRecord:
    """The :class:`RunRecord` of an :class:`mlflow.entities.Run`."""
    tags = run.data.tags
    if OVERRIDES_TAG in tags:
        group, seed = group_of(tags[OVERRIDES_TAG])
    elif tags.get("label"):
        group, seed = tags["label"], None
    else:
        group, seed = _name_group(run.info.run_name or "")
    metrics = {k: float(v) for k, v in run.data.metrics.items() if is_run_level(k)}
    seed = _int(run.data.params.get("seed"), seed)
    job = _int(tags.get(JOB_TAG))
    return RunRecord(
        run.info.run_id, group, seed, run.info.status, metrics, run.info.start_time, job
    )


def _search(client: Any, experiment_ids: list[str], filter_string: str = "") -> list:
    out, token = [], None
    while True:
        page = client.search_runs(experiment_ids, filter_string, max_results=1000, page_token=token)
        out.extend(page)
        if not (token := page.token):
            return out


def child_runs(client: Any, parent_run_id: str) -> list:
    """The runs nested under ``parent_run_id`` (``mlflow.entities.Run``): in the parent's
    experiment, else in any (jobs may log to other experiments).

    Raises:
        AggregateError: no such run.
    """
    try:
        parent = client.get_run(parent_run_id)
    except Exception as exc:
        raise AggregateError(f"no run with id {parent_run_id!r}") from exc
    where = f"tags.mlflow.parentRunId = '{parent_run_id}'"
    runs = _search(client, [parent.info.experiment_id], where)
    if not runs:
        runs = _search(client, [e.experiment_id for e in client.search_experiments()], where)
    return runs


def collect(
    client: Any, parent_run_id: str | None = None, experiment: str | None = None
) -> list[RunRecord]:
    """The runs to aggregate: a parent run's children, or an experiment's leaf runs.

    Args:
        client: an :class:`mlflow.MlflowClient`.
        parent_run_id: take the runs tagged ``mlflow.parentRunId = parent_run_id``.
        experiment: else the experiment's runs that are nobody's parent (and no sweep parent).

    Raises:
        AggregateError: an unknown run or experiment, or no runs.
    """
    if (parent_run_id is None) == (experiment is None):
        raise ValueError("give exactly one of parent_run_id and experiment")
    if parent_run_id is not None:
        runs = child_runs(client, parent_run_id)
        empty = f"run {parent_run_id} has no child runs to aggregate"
    else:
        exp = client.get_experiment_by_name(experiment)
        if exp is None:
            raise AggregateError(f"no experiment named {experiment!r}")
        every = _search(client, [exp.experiment_id])
        parents = {r.data.tags.get("mlflow.parentRunId") for r in every}
        runs = [r for r in every if r.info.run_id not in parents
                and r.data.tags.get("sweep") != "true"]  # fmt: skip
        empty = f"experiment {experiment!r} has no runs to aggregate"
    if not runs:
        raise AggregateError(empty)
    return sorted((record_of(r) for r in runs), key=lambda r: (r.start_time or 0, r.run_id))


def _ordered(names: set[str]) -> list[str]:
    return [m for m in KEY_METRICS if m in names] + sorted(names - set(KEY_METRICS))


def aggregate(records: list[RunRecord], min_pairs: int = 2) -> AggregateResult:
    """Group ``records``, describe every metric per group, compare groups paired by seed.

    Args:
        records: the runs, e.g. from :func:`collect`.
        min_pairs: the fewest shared seeds of a paired comparison.

    Returns:
        The :class:`AggregateResult`. Groups come in the sweep's order when every run has a
        job number (a multirun's children: ``controller=pmoloc,ilmpc`` puts pmoloc first, so
        its pairs read pmoloc − ilmpc), else sorted by key; ``a`` of a pair comes first.
    """
    from pmoloc.analysis import stats

    by_group: dict[str, list[RunRecord]] = {}
    for r in sorted(records, key=lambda r: r.start_time or 0):
        by_group.setdefault(r.group, []).append(r)
    keys = sorted(by_group)
    if records and all(r.job is not None for r in records):
        keys.sort(key=lambda k: min(r.job for r in by_group[k]))  # type: ignore[type-var]
    parts = {k: split_overrides(k) for k in keys}
    common = set.intersection(*map(set, parts.values())) if len(keys) > 1 else set()
    groups = []
    for k in keys:
        label = " ".join(p for p in parts[k] if p not in common) or k or "default"
        g = Group(k, label, by_group[k])
        names = {m for r in g.records if r.status == "FINISHED" for m in r.metrics}
        g.stats = {m: describe_metric(m, g.values(m)) for m in _ordered(names)}
        groups.append(g)
    pairs = []
    for ga, gb in itertools.combinations(groups, 2):
        for m in PAIR_METRICS:
            va, vb = ga.by_seed(m), gb.by_seed(m)
            if len(seeds := sorted(va.keys() & vb.keys())) >= min_pairs:
                comparison = stats.paired([va[s] for s in seeds], [vb[s] for s in seeds])
                pairs.append(Pair(m, ga.key, gb.key, comparison))
    return AggregateResult(groups, pairs, sorted(common))


def _csv(rows: list[dict[str, Any]], empty: list[str]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else empty, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _num(value: float, digits: int = 4) -> str:
    return f"{value:.{digits}g}" if math.isfinite(value) else "–"


def _ci(result: stats.Summary | stats.Comparison) -> str:
    """:func:`pmoloc.analysis.stats.fmt_ci` with about three significant digits."""
    from pmoloc.analysis import stats

    scale = abs(getattr(result, "mean", getattr(result, "mean_diff", 0.0)))
    ok = math.isfinite(scale) and scale > 0
    return stats.fmt_ci(result, min(6, max(2, 2 - math.floor(math.log10(scale)))) if ok else 2)


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|")


@dataclass
class AggregateResult:
    """The groups, the pairs, and the overrides every group shares (``common``)."""

    groups: list[Group]
    pairs: list[Pair]
    common: list[str] = field(default_factory=list)

    def metrics(self) -> list[str]:
        """Every metric of any group, the key metrics first."""
        return _ordered({m for g in self.groups for m in g.stats})

    def rows(self) -> list[dict[str, Any]]:
        """One row per group: counts, then ``<metric>.n/.mean/.std/.ci_low/.ci_high``."""
        rows = []
        for g in self.groups:
            row = {"group": g.key, "label": g.label, "runs": g.runs, "failed": g.failed,
                   "seeds": " ".join(map(str, g.seeds))}  # fmt: skip
            for m in self.metrics():
                d = g.stats[m].to_dict() if m in g.stats else {"n": 0}  # NaN -> None -> ""
                row.update({f"{m}.{f}": d.get(f) for f in FIELDS})
            rows.append(row)
        return rows

    def to_csv(self) -> str:
        return _csv(self.rows(), ["group"])

    def pairs_csv(self) -> str:
        rows = [{"metric": p.metric, "a": p.a, "b": p.b, **p.comparison.to_dict()}
                for p in self.pairs]  # fmt: skip
        return _csv(rows, ["metric", "a", "b"])

    def to_markdown(self) -> str:
        """The group table (key metrics), every metric per group, the paired comparisons."""
        from pmoloc.analysis import stats

        key = [m for m in KEY_METRICS if m in self.metrics()]
        out = [f"## Aggregate over seeds: {len(self.groups)} groups, "
               f"{sum(g.runs for g in self.groups)} runs", ""]  # fmt: skip
        if self.common:
            out += [f"Common to all groups: `{' '.join(self.common)}`.", ""]
        out += [
            "Cells: mean ± std [95 % CI of the mean], n = runs with the metric (FINISHED runs "
            "only; FAILED/KILLED runs are counted in *failed*, not averaged). The CI keeps to "
            "the metric's range: a rate (converged) has the exact Clopper-Pearson CI, a "
            "positive quantity (errors, times, overshoot) the log-normal (modified Cox) CI, "
            "a fraction (model coverage) the bootstrap CI, the rest a Student-t CI.", "",
            "| group | runs | failed | seeds | " + " | ".join(key) + " |",
            "|---" * (4 + len(key)) + "|",
        ]  # fmt: skip
        for g in self.groups:
            cells = [_ci(g.stats[m]) if m in g.stats else "–" for m in key]
            out.append(f"| {_cell(g.label)} | {g.runs} | {g.failed} | "
                       f"{', '.join(map(str, g.seeds))} | " + " | ".join(cells) + " |")  # fmt: skip
        out += ["", "### Every metric", "",
                "| metric | group | n | mean | std | 95 % CI | CI |",
                "|---|---|---|---|---|---|---|"]  # fmt: skip
        out += [f"| {m} | {_cell(g.label)} | {s.n} | {_num(s.mean)} | {_num(s.std)} | "
                f"[{_num(s.ci_low)}, {_num(s.ci_high)}] | {ci_method(m, g.values(m))} |"
                for m in self.metrics()
                for g in self.groups if (s := g.stats.get(m)) is not None]  # fmt: skip
        out += ["", "### Paired comparisons (a − b on shared seeds)", ""]
        if not self.pairs:
            return "\n".join([*out, "No two groups share two or more seeds.", ""])
        out += [
            "a − b: mean ± std [95 % paired t CI], n = shared seeds; bootstrap 95 % CI; Wilcoxon "
            "signed-rank p; wins/losses = seeds where a is lower/higher; verdict: *less* / "
            "*greater* if the t CI excludes 0, else *inconclusive*.", "",
            "| metric | a | b | a − b | bootstrap | p | wins/losses | verdict |",
            "|---|---|---|---|---|---|---|---|",
        ]  # fmt: skip
        label = {g.key: g.label for g in self.groups}
        floors: set[int] = set()
        for p in self.pairs:
            c = p.comparison
            p_text = _num(c.p_value, 3)
            if stats.at_min_p(c.p_value, nonzero := c.wins + c.losses):
                floors.add(nonzero)
                p_text += " †"
            out.append(
                f"| {p.metric} | {_cell(label[p.a])} | {_cell(label[p.b])} | {_ci(c)} | "
                f"[{_num(c.boot_low, 3)}, {_num(c.boot_high, 3)}] | {p_text} | "
                f"{c.wins}/{c.losses} | {c.verdict} |"
            )
        if floors:
            least = "; ".join(f"n = {n}: smallest possible p is {stats.wilcoxon_min_p(n):.3g}"
                              for n in sorted(floors))  # fmt: skip
            out += ["", f"† The smallest p the Wilcoxon test can give ({least}): every "
                    "seed agrees in sign, which at so few seeds is no significance."]  # fmt: skip
        return "\n".join([*out, ""])

    def write(self, out: str | Path) -> list[Path]:
        """Write ``aggregate.csv``, ``aggregate_pairs.csv``, ``aggregate.md`` and ``.png``."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        texts = {"aggregate.csv": self.to_csv(), "aggregate_pairs.csv": self.pairs_csv(),
                 "aggregate.md": self.to_markdown()}  # fmt: skip
        for name, text in texts.items():
            (out / name).write_text(text)
        figure(self).savefig(out / "aggregate.png", dpi=120)
        return [out / n for n in (*texts, "aggregate.png")]


def figure(result: AggregateResult, metrics: tuple[str, ...] = FIGURE_METRICS) -> Any:
    """Mean and 95 % CI bar per group (single runs as grey dots), one panel per metric."""
    from matplotlib.figure import Figure

    from pmoloc.analysis.plots import colour

    names = [m for m in metrics if any(m in g.stats for g in result.groups)] or [metrics[0]]
    fig = Figure(figsize=(4.5 * len(names), 1.4 + 0.5 * len(result.groups)), layout="constrained")
    axes = fig.subplots(1, len(names), sharey=True, squeeze=False)[0]
    for ax, m in zip(axes, names, strict=True):
        for i, g in enumerate(result.groups):
            ax.plot(values := g.values(m), [i] * len(values), "o", color="0.65", ms=3)
            s = g.stats.get(m)
            if s is None or not math.isfinite(s.mean):
                continue
            ok = math.isfinite(s.ci_low) and math.isfinite(s.ci_high)
            err = [[s.mean - s.ci_low], [s.ci_high - s.mean]] if ok else None
            ax.errorbar(s.mean, i, xerr=err, fmt="o", color=colour(0), capsize=4)
        ax.set_xlabel(f"{m} ({UNITS[m]})" if m in UNITS else m)
        ax.grid(True, axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(result.groups)), [g.label for g in result.groups])
    axes[0].set_ylim(len(result.groups) - 0.5, -0.5)
    fig.suptitle("mean and 95 % CI over seeds (grey: single runs)")
    return fig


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
    batch = [Metric(metric_name(g.label, m, f), float(v), now, 0)
             for g in result.groups for m in PAIR_METRICS if m in g.stats
             for f in ("mean", "ci_low", "ci_high")
             if math.isfinite(v := getattr(g.stats[m], f))]  # fmt: skip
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
    add("--out", type=Path, help="write aggregate.{csv,md,png}, aggregate_pairs.csv here "
        "(default: the current directory; for a run id only with --out or --no-log)")  # fmt: skip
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


if __name__ == "__main__":
    sys.exit(main())
