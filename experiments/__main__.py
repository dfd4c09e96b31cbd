"""Reproduce the paper's figures.

    python -m experiments fig9a                  # one figure
    python -m experiments fig3b fig3c smoke=true # several, shrunken
    python -m experiments all                    # every figure, then reports/summary.md
    python -m experiments list                   # the ids

Extra arguments with ``=`` are Hydra overrides applied to every run of the figure.
"""

from __future__ import annotations

import sys

from experiments.figures import FIGURES


def main(argv: list[str]) -> int:
    ids = [a for a in argv if "=" not in a]
    overrides = [a for a in argv if "=" in a]
    if not ids or ids == ["list"]:
        for fid, fig in FIGURES.items():
            print(f"{fid:6}  {fig.title}")
        return 0 if ids else 2
    if ids == ["all"]:
        ids = list(FIGURES)
    unknown = [i for i in ids if i not in FIGURES]
    if unknown:
        print(f"unknown figure id {unknown[0]!r}; expected one of: all {' '.join(FIGURES)}",
              file=sys.stderr)  # fmt: skip
        return 2
    from experiments.runner import run_all  # heavy imports only when running

    run_all(ids, overrides)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
