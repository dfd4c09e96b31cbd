"""The library's builders: a config section and the actuator in, a controller or a plant out.

Each is a ``_target_`` of ``conf/controller/*.yaml`` or ``conf/plant/*.yaml``, called as
``builder(section, actuator)`` (:func:`pmoloc.config.targets.instantiate`); it validates its
section, naming the key of a bad value. The module a builder builds from is imported when it is
called, so importing the factory loads no torch; its ``lazy_imports`` name that module for
:func:`~pmoloc.config.targets.preload_target`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from pmoloc.config.actuator import Actuator
from pmoloc.config.checks import TARGET, check_kwargs, coerce, from_section
from pmoloc.errors import ConfigError
from pmoloc.types import Controller, Plant

if TYPE_CHECKING:
    from pmoloc.controllers.mpc import PmolocMpcController
    from pmoloc.controllers.pilco.controller import PilcoController
    from pmoloc.plants.surrogate import GPSurrogatePlant


def build_pmoloc(section: Mapping[str, Any], actuator: Actuator) -> Controller:
    """PMOLOC (``conf/controller/pmoloc.yaml``): its options, a ``model`` section, the bounds.

    Args:
        section: ``name``, the :class:`~pmoloc.controllers.pmoloc.PmolocConfig` keys and a
            ``model`` sub-section of :class:`~pmoloc.models.gp.GPConfig` keys.
        actuator: the bounds ``u_min``, ``u_max``, ``x_min``, ``x_max``.

    Raises:
        ConfigError: naming ``controller.<key>``.
    """
    from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
    from pmoloc.models.gp import GPConfig

    c = dict(section)
    c.pop(TARGET, None)
    model = from_section(GPConfig, c.pop("model", {}) or {}, "controller.model")
    name = c.pop("name", "pmoloc")
    bounds = {k: getattr(actuator, k) for k in ("u_min", "u_max", "x_min", "x_max")}
    cfg = from_section(PmolocConfig, c, "controller", **bounds)
    return PmolocController(cfg, model, name=name)


def build_pmoloc_mpc(section: Mapping[str, Any], actuator: Actuator) -> PmolocMpcController:
    """``conf/controller/pmoloc_mpc.yaml``: PMOLOC's keys, the MPC's and a ``model`` section."""
    from pmoloc.controllers.mpc import MpcConfig, PmolocMpcController
    from pmoloc.models.gp import GPConfig

    c = dict(section)
    c.pop(TARGET, None)
    model = from_section(GPConfig, c.pop("model", {}) or {}, "controller.model")
    name = c.pop("name", "pmoloc_mpc")
    bounds = {k: getattr(actuator, k) for k in ("u_min", "u_max", "x_min", "x_max")}
    if getattr(model, "history", 0):
        raise ConfigError(
            "controller.model.history",
            "the receding-horizon controller predicts from [angle, pressure] only; "
            "use controller=pmoloc for a history model",
        )
    return PmolocMpcController(from_section(MpcConfig, c, "controller", **bounds), model, name)


def build_pilco(section: Mapping[str, Any], actuator: Actuator) -> PilcoController:
    """PILCO (``conf/controller/pilco.yaml``): its options, a ``model`` section, the bounds.

    Args:
        section: the section (``name``, the ``PilcoConfig`` keys and a ``model``
            sub-dict of :class:`~pmoloc.models.gp.GPConfig` keys); not modified.
        actuator: an object with ``u_min``, ``u_max``, ``x_min``, ``x_max``.

    Raises:
        ConfigError: naming ``controller.<key>`` for an unknown key or a bad value.
    """
    from pmoloc.controllers.pilco.controller import PilcoConfig, PilcoController
    from pmoloc.models.gp import GPConfig

    c = dict(section)
    model = from_section(GPConfig, c.pop("model", None) or {}, "controller.model")
    if model.history:
        raise ConfigError(
            "controller.model.history", "PILCO's moment matching needs a model without history (0)"
        )
    name = c.pop("name", "pilco")
    if not isinstance(name, str):
        raise ConfigError("controller.name", f"expected a string, got {name!r}")
    cfg = from_section(
        PilcoConfig,
        c,
        "controller",
        u_min=float(actuator.u_min),
        u_max=float(actuator.u_max),
        x_min=float(actuator.x_min),
        x_max=float(actuator.x_max),
    )
    return PilcoController(cfg, model, name=name)


def build_sim(section: Mapping[str, Any], actuator: Actuator) -> Plant:
    """The physical simulator (``conf/plant/sim.yaml``) of the actuator's ``physics``.

    Args:
        section: ``unit`` (null or a fabrication unit), and the
            :class:`~pmoloc.plants.sim.SoftActuatorSim` keyword arguments (``dt``, ``seed``,
            ``block_angle``, ``block_stiffness``).
        actuator: its ``physics`` section is required.

    Raises:
        ConfigError: naming ``plant.<key>`` (or ``actuator.physics`` if there is none).
    """
    from pmoloc.plants.sim import SoftActuatorSim

    if actuator.physics is None:
        raise ConfigError("actuator.physics", "plant=sim needs the actuator's physics section")
    p = dict(section)
    p.pop(TARGET, None)
    p.pop("name", None)
    unit = p.pop("unit", None)
    if unit is not None:
        unit = coerce(unit, int, "plant.unit")
        if unit < 0:
            raise ConfigError("plant.unit", f"expected null or an integer >= 0, got {unit}")
    kwargs = check_kwargs(SoftActuatorSim, p, "plant", exclude=("physics", "name"))
    if kwargs.get("seed", 0) < 0:
        raise ConfigError("plant.seed", f"expected an integer >= 0, got {kwargs['seed']}")
    block = kwargs.get("block_angle")
    if block is not None and not actuator.x_min <= block <= actuator.x_max:
        raise ConfigError(
            "plant.block_angle",
            f"expected null or an angle in the actuator's range [x_min, x_max] = "
            f"[{actuator.x_min:g}, {actuator.x_max:g}] deg, got {block:g}",
        )
    physics = actuator.physics if unit is None else actuator.physics.unit(unit)
    name = f"sim:{actuator.name}" + ("" if unit is None else f"/unit{unit}")
    return SoftActuatorSim(physics, name=name, **kwargs)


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


build_pmoloc.lazy_imports = ("pmoloc.controllers.pmoloc",)  # type: ignore[attr-defined]
build_pmoloc_mpc.lazy_imports = ("pmoloc.controllers.mpc",)  # type: ignore[attr-defined]
build_pilco.lazy_imports = ("pmoloc.controllers.pilco.controller",)  # type: ignore[attr-defined]
build_sim.lazy_imports = ("pmoloc.plants.sim",)  # type: ignore[attr-defined]
build_gp_surrogate.lazy_imports = ("pmoloc.plants.surrogate",)  # type: ignore[attr-defined]
