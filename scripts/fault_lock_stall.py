"""How long does the control loop stall while another process holds the MLflow store locked?

    python scripts/fault_lock_stall.py                   # this checkout: no lock, then 30 s
    python scripts/fault_lock_stall.py --lock-s 30 --no-baseline
    python scripts/fault_lock_stall.py --root /tmp/old   # another checkout's run.py

Runs ``run.py plant=hardware`` on the serial emulator (``python -m pmoloc.plants.emulator``: a
pty, the simulator in real time) with a new SQLite store: PMOLOC at 10 Hz, learning in the
background as on a rig. Once tracking has started (rows of iteration 0 in ``timeseries.csv``),
this process takes the store (``BEGIN EXCLUSIVE``) and holds it for ``--lock-s`` seconds; the
reference is long enough for the run to go on well after the lock ends. First the same run
without a lock (the normal jitter), unless ``--no-baseline``.

Prints, per run: the rig's real-time figures (``summary.json``'s ``realtime``, from
:meth:`pmoloc.plants.hardware.HardwarePlant.timing_stats`: missed deadlines, the latest step,
tick jitter), the largest ``late_ms`` of ``timeseries.csv`` (where it has the column), the
retry lines and tracebacks on stderr, and whether MLflow got every iteration's metrics.
``--root`` runs another checkout's ``run.py`` and emulator with this environment, e.g. an
older commit's code: ``git archive <commit> | tar -x -C /tmp/old``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STEP_S = 3.0  #: reference step duration, s
AFTER_LOCK_S = 15.0  #: tracking time left after the lock ends, s


def hold_lock(db: Path, seconds: float, held: dict) -> None:
    """Hold ``db`` exclusively locked for ``seconds`` (the time it was held goes in ``held``)."""
    con = sqlite3.connect(db, isolation_level=None, timeout=60)
    con.execute("BEGIN EXCLUSIVE")
    tic = time.monotonic()
    time.sleep(seconds)
    con.execute("ROLLBACK")
    held["s"] = time.monotonic() - tic
    con.close()


def tracking_started(series: Path) -> bool:
    """Does ``timeseries.csv`` have rows of iteration 0 yet?"""
    if not series.exists():
        return False
    lines = series.read_text().splitlines()[1:]
    return any(line.split(",")[1:2] == ["0"] for line in lines)


def measure(root: Path, lock_s: float, work: Path) -> dict:
    """One run of ``root``'s ``run.py`` on the emulator, the store locked for ``lock_s`` s."""
    work.mkdir(parents=True)
    db, out = work / "mlflow.db", work / "out"
    emulator = subprocess.Popen(
        [sys.executable, "-m", "pmoloc.plants.emulator", "--actuator", "A"],
        cwd=root,
        stdout=subprocess.PIPE,
        text=True,
    )
    port = emulator.stdout.readline().split()[-1]
    steps = math.ceil((lock_s + AFTER_LOCK_S) / STEP_S)
    args = [
        sys.executable,
        "run.py",
        "plant=hardware",
        f"plant.port={port}",
        "reference=random_steps",
        f"reference.num_steps={steps}",
        f"reference.step_duration_s={STEP_S}",
        "loop.num_init_samples=40",
        f"mlflow.tracking_uri=sqlite:///{db}",
        f"hydra.run.dir={out}",
    ]
    run = subprocess.Popen(
        args, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    held: dict = {}
    locker = None
    try:
        if lock_s > 0:
            while run.poll() is None and not tracking_started(out / "timeseries.csv"):
                time.sleep(0.1)
            locker = threading.Thread(target=hold_lock, args=(db, lock_s, held))
            locker.start()
        stdout, stderr = run.communicate(timeout=lock_s + 600)
    finally:
        if locker is not None:
            locker.join()
        emulator.terminate()
        emulator.wait(timeout=30)
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "timeseries.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    late = [float(r["late_ms"]) for r in rows if "late_ms" in r]
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{db}")
    (mlrun,) = client.search_runs([e.experiment_id for e in client.search_experiments()])
    logged = {m.step for m in client.get_metric_history(mlrun.info.run_id, "tracking_error")}
    return {
        "exit": run.returncode,
        "status": summary["status"],
        "mlflow": mlrun.info.status,
        "lock_s": held.get("s", 0.0),
        "iterations": len(summary["iterations"]),
        "logged": len(logged),
        "late_ms": max(late) if late else math.nan,
        "retry_lines": stderr.count("locked: retrying"),
        "errors": stderr.count(" ERROR "),  # MLflow's own log records
        "tracebacks": stderr.count("Traceback"),
        "stderr": stderr,
        **summary.get("realtime", {}),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--lock-s", type=float, default=30.0, help="how long the store is locked, s")
    p.add_argument("--root", type=Path, default=ROOT, help="the checkout whose run.py runs")
    p.add_argument("--no-baseline", action="store_true", help="skip the run without a lock")
    a = p.parse_args(argv)
    locks = [a.lock_s] if a.no_baseline else [0.0, a.lock_s]
    print(
        f"{'lock (s)':>8} {'status':>8} {'MLflow':>8} {'logged':>7} {'missed':>6} "
        f"{'late steps':>10} {'max late (ms)':>13} {'p99 jitter (ms)':>15} "
        f"{'retry lines':>11} {'ERROR logs':>10} {'tracebacks':>10}"
    )
    with tempfile.TemporaryDirectory(prefix="lock_stall_") as tmp:
        for k, lock_s in enumerate(locks):
            r = measure(a.root.resolve(), lock_s, Path(tmp) / f"run{k}")
            print(
                f"{r['lock_s']:>8.1f} {r['status']:>8} {r['mlflow']:>8} "
                f"{r['logged']:>3}/{r['iterations']:<3} {r.get('rt_deadline_misses', '?'):>6} "
                f"{r.get('rt_late_steps', '?'):>10} {r.get('rt_max_late_ms', math.nan):>13.1f} "
                f"{r.get('rt_jitter_p99_ms', math.nan):>15.2f} {r['retry_lines']:>11} "
                f"{r['errors']:>10} {r['tracebacks']:>10}",
                flush=True,
            )
            if r["exit"] != 0:
                print(r["stderr"], file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
