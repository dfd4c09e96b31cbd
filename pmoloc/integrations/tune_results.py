"""The results of an Optuna tuning study (:mod:`pmoloc.integrations.tune`): the trials table,
the best trial as a ``tuning:`` block for ``conf/actuator/<X>.yaml``, the warnings of a best
value on a bound of its range, the results logged to the sweep's MLflow parent run, and the
command line::

    python -m pmoloc.tune export pmoloc-B actuator=B [out=tuning.yaml] [storage=URL]
    python -m pmoloc.tune show pmoloc-B [storage=URL]

See docs/tuning.md.
"""

from __future__ import annotations

import argparse
import math
import sys
import textwrap
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from pmoloc.errors import one_line
from pmoloc.integrations.tune import TuneError, default_storage, load_study
from pmoloc.tracking.tracker import PROJECT_ROOT

#: search-space keys -> keys of an actuator's ``tuning`` block (conf/actuator/*.yaml)
TUNING_KEYS = {
    "controller.sigma_c": "sigma_c",
    "controller.error_gain": "error_gain",
    "controller.num_candidates": "num_candidates",
    "actuator.tuning.sigma_c": "sigma_c",
    "actuator.tuning.error_gain": "error_gain",
    "actuator.tuning.num_candidates": "num_candidates",
    "actuator.tuning.num_init_samples": "num_init_samples",
    "loop.num_init_samples": "num_init_samples",
}


def trials_table(study: Any):
    """The study's trials as a DataFrame (number, value, state, params, seeds, durations)."""
    attrs = (
        "number",
        "value",
        "state",
        "params",
        "user_attrs",
        "datetime_start",
        "datetime_complete",
        "duration",
    )
    df = study.trials_dataframe(attrs=attrs)
    keep = ("user_attrs_seeds", "user_attrs_pruned_at_step")  # not the plugin's fixed overrides
    df = df[[c for c in df.columns if not c.startswith("user_attrs_") or c in keep]].copy()
    if "duration" in df:
        df["duration"] = df["duration"].dt.total_seconds()
    return df


def finished_trials(study: Any) -> list:
    import optuna

    return [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]


BOUND_MARGIN = 0.02  #: "on the bound": within this fraction of the searched range of it


def best_on_bound(trial: Any, margin: float = BOUND_MARGIN) -> list[str]:
    """One warning per parameter of ``trial`` (the best, say) that lies at an end of its
    search range -- within ``margin`` of the range's width, measured in log space for a
    log-scaled parameter: the optimum may lie beyond it, and the range should be widened.

    ``lambda_reg = 0.00106`` searched in ``[0.001, 1]`` (log) sits 0.8 % of the three
    decades from the low end: ``"best lambda_reg = 0.00106 is at the low end of its search
    range [0.001, 1]: the optimum may lie below; widen the range"``. Categorical parameters
    have no ends.
    """
    out = []
    for key, value in trial.params.items():
        dist = trial.distributions.get(key)
        low, high = getattr(dist, "low", None), getattr(dist, "high", None)
        if low is None or high is None or not high > low or isinstance(value, (str, bool)):
            continue
        if getattr(dist, "log", False) and low > 0:
            where = (math.log(value) - math.log(low)) / (math.log(high) - math.log(low))
        else:
            where = (value - low) / (high - low)
        for end, near, side in (
            ("low", where <= margin, "below"),
            ("high", where >= 1 - margin, "above"),
        ):
            if near:
                out.append(
                    f"best {key} = {value:.4g} is at the {end} end of its search range "
                    f"[{low:g}, {high:g}]: the optimum may lie {side}; widen the range"
                )
    return out


def tuning_block(study: Any, actuator: str, conf_dir: Path | None = None) -> str:
    """The best trial of ``study`` as a ``tuning:`` YAML block for ``conf/actuator/<actuator>.yaml``
    (keys not searched keep the actuator's current values).

    Raises:
        TuneError: an unknown actuator, an empty study, no finished trial.
    """
    conf_dir = conf_dir or PROJECT_ROOT / "conf"
    path = conf_dir / "actuator" / f"{actuator}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (conf_dir / "actuator").glob("*.yaml"))
        raise TuneError(f"unknown actuator {actuator!r} (known: {', '.join(known)})")
    current = dict((yaml.safe_load(path.read_text()) or {}).get("tuning") or {})
    if not study.trials:
        raise TuneError(f"study {study.study_name!r} has no trials")
    done = finished_trials(study)
    if not done:
        raise TuneError(
            f"study {study.study_name!r} has no finished trial ({len(study.trials)} trials, "
            "none COMPLETE)"
        )
    best = min(done, key=lambda t: t.value)
    block = dict(current)
    for key, value in best.params.items():
        name = TUNING_KEYS.get(key)
        if name is None:
            continue
        block[name] = (
            int(value)
            if name in ("num_candidates", "num_init_samples")
            else (float(f"{float(value):.4g}"))
        )
    seeds = best.user_attrs.get("seeds")
    note = (
        f"# optuna study {study.study_name}, trial {best.number}: best of {len(done)} finished "
        f"of {len(study.trials)}, mean tracking error {best.value:.3f} deg"
        + (f" over seeds {', '.join(map(str, seeds))}" if seeds else "")
    )
    body = yaml.safe_dump({"tuning": block}, sort_keys=False, default_flow_style=False)
    head, rest = body.split("\n", 1)  # "tuning:", as in conf/actuator/*.yaml: note beside it
    return f"{head}            {note}\n{rest}"


def log_study(client: Any, run_id: str, study: Any, actuator: str | None, workdir: Path) -> None:
    """Log a study's results to the MLflow run ``run_id`` (see the module doc). Raises on a
    store error (the sweeper warns)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    from mlflow.entities import Metric, Param, RunTag

    states = [t.state for t in study.trials]
    count = {s: sum(1 for x in states if x == s) for s in optuna.trial.TrialState}
    now = int(time.time() * 1000)
    metrics = {
        "trials": len(states),
        "trials_complete": count[optuna.trial.TrialState.COMPLETE],
        "trials_pruned": count[optuna.trial.TrialState.PRUNED],
        "trials_failed": count[optuna.trial.TrialState.FAIL],
    }
    tags = {
        "optuna.study": study.study_name,
        "optuna.storage": str(study._storage_url) if hasattr(study, "_storage_url") else "",
    }
    params: dict[str, str] = {}
    done = finished_trials(study)
    if done:
        best = min(done, key=lambda t: t.value)
        metrics["best_value"] = best.value
        metrics["best_trial"] = best.number
        params = {f"best.{k}": str(v) for k, v in best.params.items()}
        tags["optuna.best_params"] = yaml.safe_dump(best.params, default_flow_style=True).strip()
        if bounds := best_on_bound(best):
            tags["optuna.best_on_bound"] = "; ".join(bounds)
            for line in bounds:
                print(f"warning: {line}", file=sys.stderr)
    client.log_batch(
        run_id,
        metrics=[Metric(k, float(v), now, 0) for k, v in metrics.items()],
        params=[Param(k, v) for k, v in params.items()],
        tags=[RunTag(k, v[:5000]) for k, v in tags.items() if v],
    )
    out = workdir / "optuna"
    out.mkdir(parents=True, exist_ok=True)
    trials_table(study).to_csv(out / "trials.csv", index=False)
    if done and actuator:
        try:
            (out / "tuning.yaml").write_text(tuning_block(study, actuator))
        except TuneError as exc:
            (out / "tuning.yaml").write_text(f"# {exc}\n")
    from optuna.visualization import matplotlib as vm

    plots = {
        "optimization_history.png": vm.plot_optimization_history,
        "param_importances.png": vm.plot_param_importances,
    }
    for name, plot in plots.items():
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                ax = plot(study)
            for w in caught:  # "too few trials to compute importances", ...: one line each
                if not issubclass(w.category, optuna.exceptions.ExperimentalWarning):
                    print(f"warning: optuna plot {name}: {w.message}", file=sys.stderr)
            fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
            fig.set_size_inches(7, 4.5)
            fig.savefig(out / name, dpi=110, bbox_inches="tight")  # the legend is outside
            plt.close(fig)
        except Exception as exc:  # e.g. importances need 2 finished trials
            print(f"warning: optuna plot {name} skipped: {one_line(exc)}", file=sys.stderr)
    client.log_artifacts(run_id, str(out), artifact_path="optuna")


# --------------------------------------------------------------------------- command line

PROG = "python -m pmoloc.tune"
SETTINGS = {
    "export": ("actuator", "out", "storage", "mlflow.tracking_uri"),
    "show": ("storage", "mlflow.tracking_uri"),
}
SETTINGS_HELP = {
    "actuator": "the actuator whose conf/actuator/<X>.yaml the block is for (A, B, C)",
    "out": "also write the block to this file",
    "storage": "the study's optuna storage URL (default: optuna.db beside the MLflow store)",
    "mlflow.tracking_uri": "the MLflow store whose optuna.db is the default storage",
}
DESCRIPTIONS = {
    "export": "Print the best finished trial of a study as a tuning: block for "
    "conf/actuator/<X>.yaml (keys not searched keep the actuator's values).",
    "show": "Print the trials table of a study.",
}


def command_parser(command: str) -> argparse.ArgumentParser:
    """The parser of ``python -m pmoloc.tune <command>``: the study, then ``key=value``
    settings (``--key=value`` as well)."""
    keys = SETTINGS[command]
    usage = " ".join(f"[{k}=...]" if k != "actuator" else "actuator=<A|B|C>" for k in keys)
    parser = argparse.ArgumentParser(
        prog=f"{PROG} {command}",
        usage=f"{PROG} {command} STUDY {usage}",
        description=textwrap.fill(DESCRIPTIONS[command], 90),
        epilog="settings (key=value):\n"
        + "\n".join(f"  {k:20} {SETTINGS_HELP[k]}" for k in keys)
        + "\n\nexit status: 0; 1 for a study that cannot be used; 2 for a usage error.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    parser.add_argument("study", help="the study's name (tune.study of the sweep)")
    parser.add_argument(
        "settings", nargs="*", metavar="key=value", type=_setting(keys), help="the settings below"
    )
    for key in keys:
        parser.add_argument(
            f"--{key}", dest=f"option_{key}", metavar="VALUE", help=argparse.SUPPRESS
        )
    return parser


def _setting(keys: Sequence[str]):
    def parse(text: str) -> tuple[str, str]:
        key, eq, value = text.partition("=")
        if not eq or key not in keys:
            known = ", ".join(f"{k}=" for k in keys)
            raise argparse.ArgumentTypeError(f"unknown setting {text!r} (known: {known})")
        return key, value

    return parse


def top_parser() -> argparse.ArgumentParser:
    """The parser that answers ``python -m pmoloc.tune --help`` and names the commands."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="The results of an Optuna tuning study (docs/tuning.md).",
        epilog=f"'{PROG} <command> --help' says more.",
    )
    sub = parser.add_subparsers(dest="command", metavar="{export,show}", required=True)
    for command, text in DESCRIPTIONS.items():
        sub.add_parser(command, help=text, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``export`` prints (and with ``out=`` writes) the best trial's ``tuning:`` block;
    ``show`` prints the trials table. Exit 0; 2 for bad usage; 1 for an unusable study."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if not argv or argv[0] not in SETTINGS:
            top_parser().parse_args(argv[:1])  # --help, or the usage error
            return 2
        command = argv[0]
        parser = command_parser(command)
        args = parser.parse_intermixed_args(argv[1:])
    except SystemExit as exc:  # --help (0), or argparse's usage error (2, already printed)
        return exc.code if isinstance(exc.code, int) else 2
    kv = dict(args.settings)
    kv.update({k: v for k in SETTINGS[command] if (v := getattr(args, f"option_{k}")) is not None})
    if command == "export" and "actuator" not in kv:
        parser.print_usage(sys.stderr)
        print(f"{parser.prog}: error: export needs actuator=<name>", file=sys.stderr)
        return 2
    try:
        return _run(command, args.study, kv)
    except TuneError as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 1


def _run(command: str, name: str, kv: dict[str, str]) -> int:
    storage = kv.get("storage") or default_storage(kv.get("mlflow.tracking_uri"))
    if storage.startswith("sqlite:///") and not Path(storage[10:]).is_file():
        raise TuneError(f"no study {name!r}: optuna storage {storage} does not exist")
    study = load_study(name, storage)
    if command == "show":
        print(trials_table(study).to_string(index=False))
        return 0
    block = tuning_block(study, kv["actuator"])
    if done := finished_trials(study):
        for line in best_on_bound(min(done, key=lambda t: t.value)):
            print(f"warning: {line}", file=sys.stderr)
    if kv.get("out"):
        try:
            Path(kv["out"]).write_text(block)
        except OSError as exc:
            raise TuneError(f"cannot write {kv['out']}: {exc.strerror or exc}") from None
    print(block, end="")
    return 0
