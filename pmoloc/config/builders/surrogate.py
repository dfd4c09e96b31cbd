"""The GP surrogate plant's builder (``conf/plant/gp_surrogate.yaml``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from pmoloc.config.actuator import Actuator
from pmoloc.config.checks import check_kwargs
from pmoloc.errors import ConfigError

if TYPE_CHECKING:
    from pmoloc.plants.surrogate import GPSurrogatePlant


def _surrogate_keys(
    dataset: str,
    init_dataset: str | None = None,
    seed: int = 0,
    dt: float = 0.1,
    sample: bool = True,
    cache: bool = True,
) -> None:
    """The keys of ``conf/plant/gp_surrogate.yaml`` (besides ``name``), for key/type checks."""


def build_gp_surrogate(section: Mapping[str, Any], actuator: Actuator) -> GPSurrogatePlant:
    """Build ``plant=gp_surrogate`` from its config section (``conf/plant/gp_surrogate.yaml``).

    Args:
        section: the ``plant`` section: ``name``, ``dataset`` (D1), ``init_dataset`` (D2 or
            null), ``seed``, ``dt``, ``sample``, ``cache``.
        actuator: has ``name``, ``u_min``, ``u_max``, ``x_min``, ``x_max``.

    Raises:
        ConfigError: naming the key: an unknown key or a bad value, a missing dataset file, a
            malformed one (the message names the file and the line), a sampling period other
            than ``dt``.
    """
    from pmoloc.plants.datasets import (
        ActuatorDataset,
        DatasetBounds,
        DatasetError,
        load_dataset,
    )
    from pmoloc.plants.surrogate import (
        MIN_D1_ROWS,
        MIN_D2_ROWS,
        GPSurrogatePlant,
        cache_path_for,
        resolve_path,
    )

    s = dict(section)
    s.pop("name", None)
    kw = check_kwargs(_surrogate_keys, s, "plant")
    if kw.get("dataset") is None:
        raise ConfigError("plant.dataset", "missing value: the path of D1 (e.g. data/A/D1.csv)")
    seed = kw.get("seed", 0)
    if seed < 0:
        raise ConfigError("plant.seed", f"expected an integer >= 0, got {seed}")
    bounds = DatasetBounds.of(actuator)

    def load(key: str, min_rows: int) -> ActuatorDataset:
        path = resolve_path(kw[key])
        try:
            return load_dataset(path, min_rows=min_rows, bounds=bounds)
        except DatasetError as exc:
            hint = ""
            if not path.exists():
                hint = (
                    f"; record it with: python scripts/record_dataset.py "
                    f"actuator={actuator.name} plant=sim (or your rig's plant)"
                )
            raise ConfigError(f"plant.{key}", f"{exc}{hint}") from None

    d1 = load("dataset", MIN_D1_ROWS)
    d2 = load("init_dataset", MIN_D2_ROWS) if kw.get("init_dataset") is not None else None
    return GPSurrogatePlant(
        d1,
        init_data=d2,
        name=f"gp_surrogate:{actuator.name}",
        dt=kw.get("dt", 0.1),
        seed=seed,
        sample=kw.get("sample", True),
        cache_path=cache_path_for(d1.path) if kw.get("cache", True) else None,
        **{k: getattr(actuator, k) for k in ("u_min", "u_max", "x_min", "x_max")},
    )


build_gp_surrogate.lazy_imports = ("pmoloc.plants.surrogate",)  # type: ignore[attr-defined]
