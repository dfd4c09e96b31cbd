"""Start-up benchmarks: import time, a smoke run's wall time, a multirun job's overhead.

    python scripts/bench_startup.py                 # 5 repeats, a table and the medians
    python scripts/bench_startup.py --repeats 9 --json reports/bench_startup.json

``scripts/bench.py`` can take the suite as ``"startup": suite_startup`` (same row format:
``suite``, ``case``, then values). Every case runs in fresh interpreters, so imports and
one-time initialisation are what is measured (goals on an unloaded 2-core machine:
``import pmoloc.runner`` <= 1.5 s, ``python run.py smoke=true`` <= 4 s wall, a multirun job
<= 0.5 s beyond its compute):

* ``import pmoloc.runner``: the import alone, timed inside the interpreter;
* ``run.py smoke=true``: the whole command's wall time (interpreter, Hydra, imports, the
  run, MLflow logging into an existing SQLite store) and the run's compute time as printed;
  the first run, which creates the store (MLflow's schema migrations, ~3-5 s), separately;
* ``multirun job overhead``: ``run.py -m smoke=true seed=...`` with 1 and with K jobs (the
  basic launcher, one process): ``(wall_K - wall_1) / (K - 1)`` minus a job's mean compute.

Each row gives the median over ``--repeats`` and the spread (min-max).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COMPUTE = re.compile(r"^(?:\[job \d+\] )?compute ([0-9.]+) s", re.MULTILINE)  # [job N]: multirun
IMPORT_CODE = (
    "import time; t = time.perf_counter(); import pmoloc.runner; print(time.perf_counter() - t)"
)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("MLFLOW_TRACKING_URI", None)
    return env


def _run(args: Sequence[str]) -> tuple[float, str]:
    """Run ``python args...`` in the project root; its wall time and stdout."""
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, *args], cwd=ROOT, env=_env(), capture_output=True, text=True, check=False
    )
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    return wall, proc.stdout


def _run_py(tmp: Path, *overrides: str, multirun: bool = False) -> tuple[float, list[float]]:
    """``run.py`` logging to the store ``tmp/m.db``: wall time and every job's compute time."""
    tag = f"{time.monotonic_ns()}"
    out = f"hydra.sweep.dir={tmp}/sweep{tag}" if multirun else f"hydra.run.dir={tmp}/run{tag}"
    args = ["run.py", *(["-m"] if multirun else []), *overrides]
    wall, stdout = _run([*args, f"mlflow.tracking_uri=sqlite:///{tmp}/m.db", out])
    return wall, [float(c) for c in COMPUTE.findall(stdout)]


def _row(case: str, values: Sequence[float], unit: str = "s", **extra: float) -> dict:
    return {
        "suite": "startup",
        "case": case,
        f"median_{unit}": round(statistics.median(values), 3),
        f"min_{unit}": round(min(values), 3),
        f"max_{unit}": round(max(values), 3),
        "repeats": len(values),
        **{k: round(v, 3) for k, v in extra.items()},
    }


def suite_startup(repeats: int, jobs: int = 4) -> list[dict]:
    """The start-up rows (see the module docstring); ``jobs`` = K of the multirun case."""
    imports = [float(_run(["-c", IMPORT_CODE])[1].strip()) for _ in range(repeats)]
    rows = [_row("import pmoloc.runner", imports)]
    with tempfile.TemporaryDirectory(prefix="pmoloc-bench-") as name:
        tmp = Path(name)
        first, _ = _run_py(tmp, "smoke=true")  # creates the store (MLflow's migrations)
        rows.append(_row("run.py smoke=true, new MLflow store (wall)", [first]))
        walls, computes = [], []
        for _ in range(repeats):
            wall, compute = _run_py(tmp, "smoke=true")
            walls.append(wall)
            computes += compute
        rows.append(_row("run.py smoke=true (wall)", walls, compute_s=statistics.median(computes)))
        overheads = []
        seeds = ",".join(str(s) for s in range(jobs))
        for _ in range(repeats):
            one, c1 = _run_py(tmp, "smoke=true", "seed=0", multirun=True)
            many, ck = _run_py(tmp, "smoke=true", f"seed={seeds}", multirun=True)
            overheads.append((many - one) / (jobs - 1) - statistics.mean(ck))
        rows.append(_row(f"multirun job overhead (K={jobs}, beyond compute)", overheads))
    return rows


def main(argv: Sequence[str] | None = None) -> None:
    """Run the suite, print a table and optionally write JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--jobs", type=int, default=4, help="jobs of the multirun case (>= 2)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    rows = suite_startup(args.repeats, max(2, args.jobs))
    cols = [c for c in rows[0] if c != "suite"]
    extra = sorted({c for r in rows for c in r} - set(cols) - {"suite"})
    cols += extra
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(str(r.get(c, "")) for c in cols))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
