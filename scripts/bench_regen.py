"""Wall time of a whole regeneration of the reports and of an incremental one.

    python scripts/bench_regen.py                      # every figure and study (long: minutes)
    python scripts/bench_regen.py --ids fig9d fig8 --smoke   # a quick check of the machinery
    python scripts/bench_regen.py --edit pmoloc/controllers/ilmpc.py --json out.json

In a copy of the project (``pmoloc/ experiments/ conf/ data/``) in a temporary directory,
with a run cache and an MLflow store of its own:

1. **whole**: ``python -m experiments <ids>`` with an empty run cache: every run computed
   once (runs shared by several figures once for all of them);
2. **incremental**: one module of the copy edited (``--edit``, default
   ``pmoloc/controllers/pilco/controller.py``: a statement appended, so its normalised code
   changes),
   then the same command again on the same cache: only the runs whose identity includes
   that module are computed;
3. **unchanged**: the same command once more: nothing computed.

Each step's wall time, the runs computed and the cache hits (parsed from the runner's console
line) are printed as a table and, with ``--json``, written as rows. Nothing in the checkout
is written.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COPY = ("pmoloc", "experiments", "conf", "data")
COUNTS = re.compile(r"(\d+) runs: (\d+) in the run cache, (\d+) to compute")


def run(copy: Path, ids: list[str], extra: list[str], env: dict[str, str], out: Path) -> dict:
    cmd = [sys.executable, "-m", "experiments", *ids, *extra, "--out", str(out)]
    tic = time.perf_counter()
    proc = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - tic
    if proc.returncode != 0:
        sys.exit(
            f"error: {' '.join(cmd)} exited {proc.returncode}: "
            f"{(proc.stderr.strip().splitlines() or [''])[-1]}"
        )
    m = COUNTS.search(proc.stderr)
    total, hits, computed = (int(g) for g in m.groups()) if m else (0, 0, 0)
    return {"wall_s": round(wall, 1), "runs": total, "cache_hits": hits, "computed": computed}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ids", nargs="+", default=["all"], help="figure/study ids (default: all)")
    ap.add_argument(
        "--edit",
        default="pmoloc/controllers/pilco/controller.py",
        help="the module edited before the incremental run",
    )
    ap.add_argument("--smoke", action="store_true", help="smoke=true (2 seeds, shrunken runs)")
    ap.add_argument("--jobs", type=int, default=None, help="worker processes")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-regen-") as tmp:
        tmp = Path(tmp)
        copy = tmp / "project"
        for d in COPY:
            shutil.copytree(ROOT / d, copy / d, ignore=shutil.ignore_patterns("__pycache__"))
        env = {
            k: v
            for k, v in os.environ.items()
            if k not in ("MLFLOW_TRACKING_URI", "PMOLOC_COMMAND")
        }
        env.update(PYTHONPATH=str(copy), PMOLOC_RUN_CACHE=str(tmp / "cache"))
        extra = [f"mlflow.tracking_uri=sqlite:///{tmp / 'mlflow.db'}"]
        extra += ["smoke=true"] if args.smoke else []
        extra += [f"jobs={args.jobs}"] if args.jobs else []
        rows = [{"step": "whole", **run(copy, args.ids, extra, env, tmp / "out1")}]
        edited = copy / args.edit
        edited.write_text(edited.read_text() + "\n_BENCH_EDIT = 1  # a change of code\n")
        rows.append(
            {
                "step": f"incremental ({args.edit} edited)",
                **run(copy, args.ids, extra, env, tmp / "out2"),
            }
        )
        rows.append({"step": "unchanged", **run(copy, args.ids, extra, env, tmp / "out3")})
    print(f"{'step':48} {'wall (s)':>9} {'runs':>6} {'hits':>6} {'computed':>9}")
    for r in rows:
        print(
            f"{r['step']:48} {r['wall_s']:9.1f} {r['runs']:6} {r['cache_hits']:6} {r['computed']:9}"
        )
    if args.json:
        args.json.write_text(
            json.dumps({"ids": args.ids, "smoke": args.smoke, "rows": rows}, indent=1) + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
