"""Record the datasets D1 and D2 (docs/plants.md) from any plant the config can build.

    python scripts/record_dataset.py                          # actuator A, the simulator
    python scripts/record_dataset.py actuator=B plant=sim     # Hydra overrides, as for run.py
    python scripts/record_dataset.py actuator=A plant=hardware plant.port=/dev/ttyACM0
    python scripts/record_dataset.py actuator=C --out /tmp/C --samples-d1 300 --seed 7

Writes ``<out>/D1.csv`` (default 1200 samples, the surrogate's "true model" data) and
``<out>/D2.csv`` (default 120 samples, the controller's initial data); ``--out`` defaults to
``data/<actuator.name>/`` at the project root. The format and the row convention are those of
:mod:`pmoloc.plants.datasets` (row ``k``: state measured at ``t_k`` and the command applied from
``t_k`` to ``t_{k+1}``).

Excitation (:func:`excitation`), within the actuator's safe range ``[u_min, u_max]`` and at
the valve's resolution: piecewise-constant pressure levels, each held for a uniformly random
1-10 periods (0.1-1 s: transients and near-steady states). A new level is a uniform draw over
the range (60 %), a small step of 1-15 kPa up or down from the current level (25 %, the minor
hysteresis loops), or one of the bounds (15 %, rest and full bend). D1 and D2 use different
streams of ``--seed`` and separate resets of the plant; a plant config with a ``seed`` key
(the simulator's sensor noise) is rebuilt for D2 with ``seed + 1``, so D2's noise is not D1's.

Loss-free: rows are streamed to ``D1.partial.csv`` (flushed each row) and renamed to
``D1.csv`` when complete. On an error, Ctrl-C or SIGTERM the plant is closed (a rig vents),
the partial file keeps every sample recorded, nothing complete is overwritten, and the script
exits non-zero (1 on an error, 2 on a bad config, 130 on an interrupt).
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pmoloc.errors import ConfigError, PmolocError  # noqa: E402
from pmoloc.plants.datasets import DatasetWriter, load_dataset  # noqa: E402
from pmoloc.types import ANGLE, PRESSURE, Plant  # noqa: E402

CONF_DIR = ROOT / "conf"
HOLD_RANGE = (1, 10)  #: periods a level is held, inclusive
P_UNIFORM, P_SMALL = 0.60, 0.25  #: level kinds; the rest (15 %) are the bounds
SMALL_STEP_KPA = (1.0, 15.0)


def excitation(
    n: int, u_min: float, u_max: float, rng: np.random.Generator, resolution: float = 1.0
) -> np.ndarray:
    """``n`` commands (kPa): random levels held for random periods (see the module docstring).

    Args:
        n: number of samples.
        u_min, u_max: the safe command range, kPa.
        rng: the random stream (seeded by the caller).
        resolution: the valve's resolution, kPa (levels are rounded to it, inside the range).

    Returns:
        ``(n,)`` commands within ``[u_min, u_max]``.
    """
    lo, hi = float(u_min), float(u_max)
    if resolution > 0:  # the grid points inside the range
        lo, hi = np.ceil(lo / resolution) * resolution, np.floor(hi / resolution) * resolution
    out = np.empty(n)
    k, level = 0, lo
    while k < n:
        kind = rng.uniform()
        if kind < P_UNIFORM:
            level = rng.uniform(lo, hi)
        elif kind < P_UNIFORM + P_SMALL:
            level = level + rng.choice([-1.0, 1.0]) * rng.uniform(*SMALL_STEP_KPA)
        else:
            level = lo if rng.uniform() < 0.5 else hi
        if resolution > 0:
            level = np.round(level / resolution) * resolution
        level = float(np.clip(level, lo, hi))
        hold = int(rng.integers(HOLD_RANGE[0], HOLD_RANGE[1] + 1))
        out[k : k + hold] = level
        k += hold
    return out


def record(plant: Plant, commands: np.ndarray, writer: DatasetWriter) -> None:
    """Reset ``plant`` and apply ``commands``, streaming one row per sample to ``writer``.

    Row ``k`` is ``(k·dt, u_k, pressure_k, angle_k)``: the state measured at ``t_k`` (row 0
    right after the reset) and the command then applied for one period.
    """
    x = plant.reset()
    for k, u in enumerate(commands):
        writer.append(round(k * plant.dt, 9), float(u), float(x[PRESSURE]), float(x[ANGLE]))
        x = plant.step(float(u))  # the last command is applied too, so every row is true


def compose_config(overrides: Sequence[str]) -> dict[str, Any]:
    """The resolved ``actuator`` and ``plant`` sections of ``conf/config.yaml``."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    return {key: OmegaConf.to_container(cfg[key], resolve=True) for key in ("actuator", "plant")}


def plant_factory(cfg: dict[str, Any]) -> tuple[Any, Callable[[int], Plant]]:
    """The actuator and a function ``seed_offset -> plant`` built from the plant's ``_target_``."""
    from pmoloc.config.build import Actuator, build_plant, import_target

    actuator = Actuator.from_config(cfg["actuator"])
    section = dict(cfg["plant"])
    import_target(section.get("_target_"), "plant._target_")  # a bad target fails up front

    def make(offset: int) -> Plant:
        s = dict(section)
        if offset and isinstance(s.get("seed"), int) and not isinstance(s["seed"], bool):
            s["seed"] += offset
        return build_plant(s, actuator)

    return actuator, make


def summary(path: Path, actuator: Any) -> str:
    """One line: rows, command range and the angle range covered (share of the actuator's)."""
    d = load_dataset(path)
    span = actuator.x_max - actuator.x_min
    lo, hi = float(d.angle.min()), float(d.angle.max())
    cover = (min(hi, actuator.x_max) - max(lo, actuator.x_min)) / span
    return (
        f"{path}: {len(d)} rows, {len(d) * d.dt:.1f} s | u {d.u.min():.0f}-{d.u.max():.0f} kPa | "
        f"angle {lo:.1f}-{hi:.1f} deg ({100 * max(cover, 0.0):.0f} % of "
        f"[{actuator.x_min:g}, {actuator.x_max:g}])"
    )


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description="Record datasets D1 and D2 from a plant (docs/plants.md).",
        epilog="Overrides are Hydra's, as for run.py: actuator=B plant=hardware plant.port=...",
    )
    p.add_argument("overrides", nargs="*", help="config overrides, e.g. actuator=B plant=sim")
    p.add_argument("--out", type=Path, default=None, help="directory (default data/<actuator>)")
    p.add_argument("--samples-d1", type=int, default=1200, help="rows of D1 (default 1200)")
    p.add_argument("--samples-d2", type=int, default=120, help="rows of D2 (default 120)")
    p.add_argument("--seed", type=int, default=0, help="excitation seed (default 0)")
    p.add_argument("--resolution", type=float, default=1.0, help="valve resolution, kPa")
    args = p.parse_intermixed_args(argv)
    for flag in ("samples_d1", "samples_d2"):
        if getattr(args, flag) < 2:
            p.error(f"--{flag.replace('_', '-')} must be >= 2")
    if args.seed < 0:
        p.error("--seed must be >= 0")
    return args


def _terminate(signum, frame) -> None:
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


def main(argv: Sequence[str] | None = None) -> int:
    """Record D1 and D2; returns the exit status (0 ok, 1 error, 2 bad config, 130 interrupt)."""
    args = parse_args(argv)
    try:
        cfg = compose_config(args.overrides)
        actuator, make_plant = plant_factory(cfg)
    except Exception as exc:  # Hydra's composition errors, ConfigError
        print(f"config error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out is not None else ROOT / "data" / actuator.name
    jobs = [("D1", args.samples_d1, 1), ("D2", args.samples_d2, 2)]
    previous = signal.getsignal(signal.SIGTERM)
    try:
        signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread: Ctrl-C handling only
        previous = None
    target = out / "D1.csv"
    try:
        for name, n, stream in jobs:
            rng = np.random.default_rng([args.seed, stream])
            commands = excitation(n, actuator.u_min, actuator.u_max, rng, args.resolution)
            target = out / f"{name}.csv"
            plant = make_plant(stream - 1)
            _refuse_own_source(plant, target)
            print(f"recording {target} from {plant.name}: {n} samples at {plant.dt:g} s ...")
            with DatasetWriter(target) as writer:
                try:
                    record(plant, commands, writer)
                except BaseException:
                    kept = writer.abort()
                    print(f"kept {writer.rows} recorded samples in {kept}", file=sys.stderr)
                    raise
                finally:
                    plant.close()
                writer.commit()
            print("  " + summary(target, actuator))
    except KeyboardInterrupt as exc:
        print(f"interrupted ({str(exc) or 'Ctrl-C'}); {target} not written", file=sys.stderr)
        return 130
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    except (PmolocError, OSError) as exc:
        print(f"recording failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


def _refuse_own_source(plant: Plant, target: Path) -> None:
    """A plant built from datasets (``plant=gp_surrogate``) must not be recorded over them."""
    sources = [getattr(plant, a, None) for a in ("dataset_path", "init_dataset_path")]
    if any(s is not None and Path(s).resolve() == target.resolve() for s in sources):
        plant.close()
        raise ConfigError("--out", f"{target} is a dataset the plant {plant.name} is built from")


if __name__ == "__main__":
    sys.exit(main())
