"""Re-tune actuators A, B and C with Optuna, then compare hand-set vs tuned on held-out seeds.

    python scripts/tune_abc.py                       # defaults below, into outputs/tune_abc/
    python scripts/tune_abc.py --trials 30 --seeds 1000,1001,1002 --heldout 10 --out /tmp/t  # K = 3
    python scripts/tune_abc.py --actuators B --nice 10

For each actuator: one Optuna sweep (``python run.py -m +tune=pmoloc hydra/sweeper=optuna``;
the study starts with the hand-set values of ``conf/actuator/<X>.yaml`` as its first trial,
then TPE, every trial over the tuning seeds, median pruning per iteration), timed; then two
multiruns over the held-out seeds (2000, 2001, ...: never seen by the tuner, nor by the hand
tuning of seeds 0-2): the hand-set values and the best trial's. Mean tracking error per seed from
each job's ``summary.json``; per method ``pmoloc.analysis.stats.describe`` (mean, 95 % t CI), and
the
paired comparison tuned - hand-set (``pmoloc.analysis.stats.paired``: mean difference, 95 % t CI,
wins/losses, Wilcoxon p). Prints a markdown table and writes ``results.md`` and
``results.json`` to ``--out``. Every MLflow run goes to ``<out>/mlflow.db``, the studies to
``<out>/optuna.db`` (re-running continues them: ``--trials`` more each).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pmoloc.analysis import stats  # noqa: E402
from pmoloc.integrations.tune import load_study  # noqa: E402
from pmoloc.integrations.tune_results import tuning_block  # noqa: E402


def run(args: list[str], nice: int, log: Path) -> float:
    """``python run.py ARGS`` under ``nice``; returns its wall time, s. Output to ``log``."""
    cmd = ["nice", "-n", str(nice), sys.executable, str(ROOT / "run.py"), *args]
    t0 = time.perf_counter()
    with log.open("w") as f:
        rc = subprocess.run(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        raise SystemExit(f"{' '.join(args[:4])} ... failed with exit {rc}; see {log}")
    return time.perf_counter() - t0


def errors(sweep_dir: Path, n: int) -> list[float]:
    """``mean_tracking_error`` of jobs 0..n-1 of a multirun (NaN for one that failed)."""
    out = []
    for i in range(n):
        path = sweep_dir / str(i) / "summary.json"
        s = json.loads(path.read_text()) if path.exists() else {}
        ok = s.get("status") == "FINISHED" and s.get("mean_tracking_error") is not None
        out.append(float(s["mean_tracking_error"]) if ok else float("nan"))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--actuators", default="A,B,C")
    ap.add_argument("--trials", type=int, default=30, help="trials per study (this run)")
    ap.add_argument(
        "--seeds", default="1000,1001,1002,1003,1004", help="tuning seeds (K per trial)"
    )
    ap.add_argument("--heldout", type=int, default=10, help="held-out seeds 2000, 2001, ...")
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "tune_abc")
    ap.add_argument("--nice", type=int, default=10)
    ap.add_argument("--extra", default="", help="more overrides for every run, space-separated")
    a = ap.parse_args()
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    uri = f"sqlite:///{out / 'mlflow.db'}"
    storage = f"sqlite:///{out / 'optuna.db'}"
    held = [2000 + i for i in range(a.heldout)]
    extra = a.extra.split()
    common = [f"mlflow.tracking_uri={uri}", *extra]
    rows, results = [], {}
    for x in a.actuators.split(","):
        stamp = time.strftime("%H%M%S")
        tune_dir = out / "sweeps" / f"{x}-tune-{stamp}"
        wall = run(
            [
                "-m",
                "+tune=pmoloc",
                "hydra/sweeper=optuna",
                f"actuator={x}",
                f"tune.trials={a.trials}",
                f"tune.seeds=[{a.seeds}]",
                f"hydra.sweep.dir={tune_dir}",
                *common,
            ],
            a.nice,
            out / f"{x}-tune.log",
        )
        study = load_study(f"pmoloc-{x}", storage)
        block = tuning_block(study, x)
        (out / f"{x}-tuning.yaml").write_text(block)
        done = [t for t in study.trials if t.state.name == "COMPLETE"]
        best = min(done, key=lambda t: t.value)
        n_pruned = sum(t.state.name == "PRUNED" for t in study.trials)
        import yaml

        hand = yaml.safe_load((ROOT / "conf" / "actuator" / f"{x}.yaml").read_text())["tuning"]
        tuned = {k.split(".")[-1]: v for k, v in best.params.items()}
        seeds = ",".join(map(str, held))
        evals = {}
        eval_wall = 0.0
        for name, ov in (
            ("hand", []),
            ("tuned", [f"controller.{k}={v}" for k, v in tuned.items()]),
        ):
            d = out / "sweeps" / f"{x}-eval-{name}-{stamp}"
            eval_wall += run(
                [
                    "-m",
                    f"actuator={x}",
                    f"seed={seeds}",
                    *ov,
                    "mlflow.experiment=tune-eval",
                    f"hydra.sweep.dir={d}",
                    *common,
                ],
                a.nice,
                out / f"{x}-eval-{name}.log",
            )
            evals[name] = errors(d, len(held))
        dh, dt = stats.describe(evals["hand"]), stats.describe(evals["tuned"])
        cmp = stats.paired(evals["tuned"], evals["hand"])
        results[x] = {
            "hand": {k: hand[k] for k in ("sigma_c", "error_gain")},
            "tuned": tuned,
            "trials": len(study.trials),
            "complete": len(done),
            "pruned": n_pruned,
            "best_trial": best.number,
            "best_value_tuning_seeds": best.value,
            "tune_wall_s": wall,
            "eval_wall_s": eval_wall,
            "heldout_seeds": held,
            "errors": evals,
            "hand_summary": dh.to_dict(),
            "tuned_summary": dt.to_dict(),
            "paired_tuned_minus_hand": cmp.to_dict(),
        }
        ht = ", ".join(f"{v:.3g}" for v in tuned.values())
        rows.append(
            f"| {x} | {hand['sigma_c']:g}, {hand['error_gain']:g} | {ht} | "
            f"{stats.fmt_ci(dh)} | {stats.fmt_ci(dt)} | "
            f"{cmp.mean_diff:+.2f} [{cmp.ci_low:+.2f}, {cmp.ci_high:+.2f}] "
            f"({cmp.wins}/{cmp.losses}, p = {cmp.p_value:.2g}) | "
            f"{len(study.trials)} ({n_pruned} pruned) | {wall / 60:.1f} min |"
        )
        print(rows[-1], flush=True)
    head = (
        "| actuator | hand-set σc, λ | tuned σc, λ | hand-set error (deg) | tuned error (deg) | "
        "tuned − hand (deg), 95 % CI (wins/losses, Wilcoxon p) | trials | tuning wall time |\n"
        "|---|---|---|---|---|---|---|---|"
    )
    table = head + "\n" + "\n".join(rows)
    note = (
        f"\nMean tracking error over {len(held)} held-out seeds ({held[0]}–{held[-1]}): "
        "mean ± std [95 % t CI], n; the difference is paired by seed. Tuning: "
        f"{a.trials} trials × seeds [{a.seeds}], TPE (seed 0) + median pruning, "
        f"`{' '.join(extra) or 'default run length'}`; nice {a.nice}, on "
        f"{os.cpu_count()} cores shared with other work.\n"
    )
    print("\n" + table + note)
    (out / "results.md").write_text(table + "\n" + note)
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
