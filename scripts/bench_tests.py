"""Benchmark of the test suite: wall and CPU time in one process and on pytest-xdist workers
(``make test``'s way: ``-n 2 --dist loadgroup``), and what a run starts (Python processes,
MLflow stores initialised).

    python scripts/bench_tests.py                      # the suite in one process, then -n 2
    python scripts/bench_tests.py --fast               # make test-fast's selection
    python scripts/bench_tests.py --root ../old-clone  # another checkout, measured alike
    python scripts/bench_tests.py --no-xdist -- tests/test_gp.py   # a subset, pytest's args

Each variant runs pytest once in a subprocess of its own; the CPU time is that process's and
its children's (user + sys, ``resource.getrusage(RUSAGE_CHILDREN)``), so it counts the runs'
own subprocesses and joblib or pool workers once they are waited for. The counts come from
``scripts/pytest_counting.py`` (a plugin that changes nothing the tests see), in the run
without xdist (an xdist worker's starts stay in that worker). Without pytest-xdist installed
(it is in the lock), that variant is skipped, said so. The table goes to stdout, everything to
``--json`` (default ``bench_tests.json``), pytest's output beside it (``.serial.log``,
``.xdist.log``). A benchmark, not a test: nothing here asserts a
duration.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def cpu_of_children() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_pytest(root: Path, args: list[str], counting: Path | None, log: Path | None) -> dict:
    """One pytest run in ``root``: its exit status, wall and CPU seconds, and the counts;
    pytest's output to ``log``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), str(HERE), env.get("PYTHONPATH", "")])
    env.pop("MLFLOW_TRACKING_URI", None)
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-rfE", *args]
    if counting is not None:
        cmd[3:3] = ["-p", "pytest_counting"]
        env["PYTEST_COUNTING_OUT"] = str(counting)
    cpu0, tic = cpu_of_children(), time.perf_counter()
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - tic, cpu_of_children() - cpu0
    if log is not None:
        log.write_text(proc.stdout + proc.stderr)
    lines = proc.stdout.strip().splitlines() or [""]
    outcome = [ln for ln in lines if re.search(r"\d+ (passed|failed|errors?)\b", ln)]
    tail = outcome[-1:] or [f"{sum(ln.count('.') for ln in lines if set(ln) <= set('.sx '))} dots"]
    result = {
        "command": " ".join(cmd[1:]),
        "exit": proc.returncode,
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "summary": tail[0],
    }
    if counting is not None and counting.exists():
        counts = json.loads(counting.read_text())
        result.update(
            {
                k: counts[k]
                for k in ("python_processes", "mlflow_store_files", "mlflow_stores_initialised")
            }
        )
        result["processes_per_test"] = counts["processes_per_test"]
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=ROOT, help="the checkout to measure")
    parser.add_argument("--fast", action="store_true", help="make test-fast's selection")
    parser.add_argument("--no-xdist", action="store_true", help="skip the -n 2 variant")
    parser.add_argument("--workers", type=int, default=2, help="xdist workers (default 2)")
    parser.add_argument("--json", type=Path, default=Path("bench_tests.json"))
    parser.add_argument("pytest_args", nargs="*", help="after --: pytest's own arguments")
    args = parser.parse_args(argv)
    root = args.root.resolve()
    selection = list(args.pytest_args)
    if args.fast:
        selection = ["-m", "not slow and not process", *selection]
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench-tests-") as tmp:
        base = ["--basetemp", str(Path(tmp) / "serial"), *selection]
        results["serial"] = run_pytest(
            root, base, Path(tmp) / "counting.json", args.json.with_suffix(".serial.log")
        )
        if args.no_xdist:
            pass
        elif importlib.util.find_spec("xdist") is None:
            results["xdist"] = {"skipped": "pytest-xdist is not installed"}
        else:
            par = ["-n", str(args.workers), "--dist", "loadgroup"]  # as make test runs it
            par += ["--basetemp", str(Path(tmp) / "xdist"), *selection]
            results["xdist"] = run_pytest(root, par, None, args.json.with_suffix(".xdist.log"))
    print(
        f"{'variant':<8} {'exit':>4} {'wall s':>8} {'cpu s':>8} {'procs':>6} {'stores':>6}  result"
    )
    for name, r in results.items():
        if "skipped" in r:
            print(f"{name:<8} skipped: {r['skipped']}")
            continue
        procs, stores = r.get("python_processes", "-"), r.get("mlflow_stores_initialised", "-")
        print(
            f"{name:<8} {r['exit']:>4} {r['wall_s']:>8} {r['cpu_s']:>8} {procs:>6} "
            f"{stores:>6}  {r['summary']}"
        )
    args.json.write_text(
        json.dumps({"root": str(root), "selection": selection, **results}, indent=1)
    )
    return 0 if all(r.get("exit", 0) == 0 for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
