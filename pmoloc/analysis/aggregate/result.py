"""Runs grouped and described over seeds (:func:`aggregate`): per group and metric n, mean,
std and CI; every two groups sharing seeds compared paired by seed; as CSV and Markdown tables,
files and a figure (:class:`AggregateResult`)."""

from __future__ import annotations

import csv
import io
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pmoloc.analysis.aggregate.groups import RunRecord, split_overrides
from pmoloc.analysis.aggregate.summaries import ci_method, describe_metric

if TYPE_CHECKING:  # imported where used: scipy loads when aggregating, not on import
    from pmoloc.analysis import stats

KEY_METRICS = ("mean_tracking_error", "final_tracking_error", "converged", "compute_time_s")
PAIR_METRICS = ("mean_tracking_error", "final_tracking_error", "compute_time_s")
FIGURE_METRICS = ("mean_tracking_error", "compute_time_s")
UNITS = {"mean_tracking_error": "deg", "final_tracking_error": "deg", "compute_time_s": "s"}
FIELDS = ("n", "mean", "std", "ci_low", "ci_high")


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
        return [
            r.metrics[metric]
            for r in self.records
            if r.status == "FINISHED" and metric in r.metrics
        ]

    def by_seed(self, metric: str) -> dict[int, float]:
        """seed -> the finite metric of the latest FINISHED run of that seed."""
        return {
            r.seed: v
            for r in self.records
            if r.status == "FINISHED"
            and r.seed is not None
            and math.isfinite(v := r.metrics.get(metric, math.nan))
        }


@dataclass
class Pair:
    """A paired comparison ``a − b`` (a :class:`~pmoloc.analysis.stats.Comparison`) on one
    metric."""

    metric: str
    a: str
    b: str
    comparison: stats.Comparison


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
            row = {
                "group": g.key,
                "label": g.label,
                "runs": g.runs,
                "failed": g.failed,
                "seeds": " ".join(map(str, g.seeds)),
            }
            for m in self.metrics():
                d = g.stats[m].to_dict() if m in g.stats else {"n": 0}  # NaN -> None -> ""
                row.update({f"{m}.{f}": d.get(f) for f in FIELDS})
            rows.append(row)
        return rows

    def to_csv(self) -> str:
        return _csv(self.rows(), ["group"])

    def pairs_csv(self) -> str:
        rows = [
            {"metric": p.metric, "a": p.a, "b": p.b, **p.comparison.to_dict()} for p in self.pairs
        ]
        return _csv(rows, ["metric", "a", "b"])

    def to_markdown(self) -> str:
        """The group table (key metrics), every metric per group, the paired comparisons."""
        from pmoloc.analysis import stats

        key = [m for m in KEY_METRICS if m in self.metrics()]
        out = [
            f"## Aggregate over seeds: {len(self.groups)} groups, "
            f"{sum(g.runs for g in self.groups)} runs",
            "",
        ]
        if self.common:
            out += [f"Common to all groups: `{' '.join(self.common)}`.", ""]
        out += [
            "Cells: mean ± std [95 % CI of the mean], n = runs with the metric (FINISHED runs "
            "only; FAILED/KILLED runs are counted in *failed*, not averaged). The CI keeps to "
            "the metric's range: a rate (converged) has the exact Clopper-Pearson CI, a "
            "positive quantity (errors, times, overshoot) the log-normal (modified Cox) CI, "
            "a fraction (model coverage) the bootstrap CI, the rest a Student-t CI.",
            "",
            "| group | runs | failed | seeds | " + " | ".join(key) + " |",
            "|---" * (4 + len(key)) + "|",
        ]
        for g in self.groups:
            cells = [_ci(g.stats[m]) if m in g.stats else "–" for m in key]
            out.append(
                f"| {_cell(g.label)} | {g.runs} | {g.failed} | "
                f"{', '.join(map(str, g.seeds))} | " + " | ".join(cells) + " |"
            )
        out += [
            "",
            "### Every metric",
            "",
            "| metric | group | n | mean | std | 95 % CI | CI |",
            "|---|---|---|---|---|---|---|",
        ]
        out += [
            f"| {m} | {_cell(g.label)} | {s.n} | {_num(s.mean)} | {_num(s.std)} | "
            f"[{_num(s.ci_low)}, {_num(s.ci_high)}] | {ci_method(m, g.values(m))} |"
            for m in self.metrics()
            for g in self.groups
            if (s := g.stats.get(m)) is not None
        ]
        out += ["", "### Paired comparisons (a − b on shared seeds)", ""]
        if not self.pairs:
            return "\n".join([*out, "No two groups share two or more seeds.", ""])
        out += [
            "a − b: mean ± std [95 % paired t CI], n = shared seeds; bootstrap 95 % CI; Wilcoxon "
            "signed-rank p; wins/losses = seeds where a is lower/higher; verdict: *less* / "
            "*greater* if the t CI excludes 0, else *inconclusive*.",
            "",
            "| metric | a | b | a − b | bootstrap | p | wins/losses | verdict |",
            "|---|---|---|---|---|---|---|---|",
        ]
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
            least = "; ".join(
                f"n = {n}: smallest possible p is {stats.wilcoxon_min_p(n):.3g}"
                for n in sorted(floors)
            )
            out += [
                "",
                f"† The smallest p the Wilcoxon test can give ({least}): every "
                "seed agrees in sign, which at so few seeds is no significance.",
            ]
        return "\n".join([*out, ""])

    def write(self, out: str | Path) -> list[Path]:
        """Write ``aggregate.csv``, ``aggregate_pairs.csv``, ``aggregate.md`` and ``.png``."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        texts = {
            "aggregate.csv": self.to_csv(),
            "aggregate_pairs.csv": self.pairs_csv(),
            "aggregate.md": self.to_markdown(),
        }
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
