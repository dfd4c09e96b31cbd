"""What a run depends on, as one hash, and a directory of finished runs keyed by it.

A run's **identity** is the SHA-256 of four parts:

- its resolved config (the seed included; the ``mlflow`` section, which only says where the
  run is logged, left out), as canonical JSON;
- the normalised content of every project module it can execute: the static import closure
  (:func:`closure`) of :data:`ENTRY` (build, loop, tracking, ...) and of the modules the
  config's ``_target_``\\ s name. A module is normalised by parsing it and dumping its syntax
  tree without docstrings (comments are not in the tree), so an edit of prose changes nothing;
- the content of the project files the config names (``plant.dataset: data/A/D1.csv``) and
  their siblings of the same stem (``D1.gp.json``, the surrogate's fitted hyperparameters);
- the versions of Python and of the numeric libraries (:data:`LIBRARIES`): an upgrade of
  torch may move the last digits of a run.

The closure is computed from the source, not from ``sys.modules``: a warm worker has imported
the modules of every run it did before, so its ``sys.modules`` would tie a PMOLOC run to PILCO.
Every ``import`` statement counts, those inside functions too (lazy imports are how a builder
reaches its controller), so the closure may be larger than what one run executes, never
smaller. Modules whose only effect is a drawing (:data:`DRAWING_ONLY`) are left out: a cached
record holds no drawing.

The cache (:class:`RunCache`) is a directory of ``<id[:2]>/<id>/record.json`` (the summary,
status, identity parts) and ``series.npz`` (the trajectory). An entry is written under a
temporary name and renamed into place, so concurrent workers never see half an entry and the
first of two racing writers wins.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pmoloc.tracking.closure import (
    DRAWING_ONLY,
    PACKAGES,
    closure,
    defining_module,
    forget_names,
    module_hash,
    module_path,
    sha256_hex,
    target_module,
    targets,
)
from pmoloc.tracking.provenance import PROJECT_ROOT

__all__ = [
    "DRAWING_ONLY",
    "PACKAGES",
    "closure",
    "defining_module",
    "module_hash",
    "module_path",
    "target_module",
    "targets",
]

#: what every run executes, whatever its config: the run entry (it reaches build, loop, ...)
ENTRY = ("pmoloc.runner",)
#: bump when what a cached record holds, or how a run is wrapped around the entry, changes
FORMAT = "1"
DEFAULT_DIR = PROJECT_ROOT / ".cache" / "runs"
CACHE_ENV = "PMOLOC_RUN_CACHE"  #: overrides :data:`DEFAULT_DIR`


# ---------------------------------------------------------------- data files
def _strings(cfg: Any) -> Iterable[str]:
    if isinstance(cfg, Mapping):
        for v in cfg.values():
            yield from _strings(v)
    elif isinstance(cfg, list | tuple):
        for v in cfg:
            yield from _strings(v)
    elif isinstance(cfg, str):
        yield cfg


def data_files(cfg: Mapping[str, Any], root: Path = PROJECT_ROOT) -> tuple[str, ...]:
    """Project files a config names (relative to ``root``), with their same-stem siblings."""
    found: set[str] = set()
    for s in _strings(cfg):
        if "/" not in s or "\n" in s or len(s) > 4096:
            continue
        path = Path(s) if Path(s).is_absolute() else root / s
        try:
            if not path.is_file():
                continue
            rel = path.resolve().relative_to(root.resolve())
        except (OSError, ValueError):  # outside the project: not the project's data
            continue
        stem = path.name.split(".")[0]
        found.add(rel.as_posix())
        found.update(
            (rel.parent / p.name).as_posix()
            for p in path.parent.iterdir()
            if p.is_file() and p.name.split(".")[0] == stem
        )
    return tuple(sorted(found))


@functools.lru_cache(maxsize=256)
def _file_hash(path: Path, mtime_ns: int, size: int) -> str:
    return sha256_hex(path.read_bytes())[:16]


def file_hash(rel: str, root: Path = PROJECT_ROOT) -> str:
    """The content hash of a project file (``"missing"`` if it is gone)."""
    path = root / rel
    try:
        st = path.stat()
    except OSError:
        return "missing"
    return _file_hash(path, st.st_mtime_ns, st.st_size)


# ---------------------------------------------------------------- config files
def conf_files(choices: Mapping[str, str], conf_dir: Path | None = None) -> tuple[str, ...]:
    """The config files a composition read (project-relative): ``config.yaml``, the file of
    each chosen group option (``{"controller": "pilco_fast"}``) and those their ``defaults``
    lists pull in (``pilco_fast.yaml`` starts from ``pilco.yaml``)."""
    import yaml

    conf_dir = conf_dir or PROJECT_ROOT / "conf"
    todo = [conf_dir / "config.yaml"]
    todo += [conf_dir / group / f"{choice}.yaml" for group, choice in choices.items()]
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in seen or not path.is_file():
            continue
        seen.add(path)
        try:
            defaults = (yaml.safe_load(path.read_text()) or {}).get("defaults") or []
        except (OSError, yaml.YAMLError, AttributeError):
            continue
        for entry in defaults if isinstance(defaults, list) else ():
            if isinstance(entry, str) and entry != "_self_":
                todo.append(path.parent / f"{entry}.yaml")
            elif isinstance(entry, dict):
                for group, choice in entry.items():
                    group = str(group).removeprefix("override ").lstrip("/")
                    if isinstance(choice, str) and not group.startswith("hydra"):
                        todo.append(conf_dir / group / f"{choice}.yaml")
    root = conf_dir.parent
    return tuple(sorted(p.relative_to(root).as_posix() for p in seen))


def conf_hash(rel: str, root: Path = PROJECT_ROOT) -> str:
    """The hash of a config file's content as YAML data (comments and layout do not count);
    ``"missing"`` if it is gone."""
    import yaml

    try:
        data = yaml.safe_load((root / rel).read_text())
    except OSError:
        return "missing"
    except yaml.YAMLError:
        return file_hash(rel, root)
    return sha256_hex(json.dumps(data, sort_keys=True, default=str).encode())[:16]


# ---------------------------------------------------------------- environment
#: the libraries whose arithmetic is in a run's numbers (their versions join its identity)
LIBRARIES = ("numpy", "scipy", "torch", "gpytorch")


@functools.lru_cache(maxsize=1)
def environment() -> dict[str, str]:
    """The Python and numeric-library versions a run computes with."""
    import importlib.metadata as md
    import platform

    out = {"python": platform.python_version()}
    for lib in LIBRARIES:
        try:
            out[lib] = md.version(lib)
        except md.PackageNotFoundError:
            out[lib] = "absent"
    return out


# ---------------------------------------------------------------- identity
def config_part(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The part of a resolved config that decides a run's numbers (not ``mlflow``)."""
    return {k: v for k, v in cfg.items() if k != "mlflow"}


def config_hash(cfg: Mapping[str, Any]) -> str:
    text = json.dumps(config_part(cfg), sort_keys=True, separators=(",", ":"), default=repr)
    return sha256_hex(text.encode())[:16]


@dataclass(frozen=True)
class Identity:
    """A run's identity and the parts it is the hash of."""

    key: str
    config: str  #: :func:`config_hash`
    modules: dict[str, str] = field(default_factory=dict)  #: module -> normalised hash
    data: dict[str, str] = field(default_factory=dict)  #: project-relative path -> hash
    environment: dict[str, str] = field(default_factory=dict)  #: :func:`environment`

    def as_dict(self) -> dict[str, Any]:
        return {
            "key": self.key,
            "config": self.config,
            "modules": dict(self.modules),
            "data": dict(self.data),
            "environment": dict(self.environment),
            "format": FORMAT,
        }


@functools.lru_cache(maxsize=256)
def _closure_of(roots: tuple[str, ...], root: Path) -> tuple[str, ...]:
    return closure(roots, root)


def forget() -> None:
    """Drop the import closures computed so far (a caller that edits modules between runs
    of one process calls it; file hashes are keyed by the files' stat and need no reset)."""
    _closure_of.cache_clear()
    forget_names()


def dependencies(cfg: Mapping[str, Any], root: Path = PROJECT_ROOT) -> tuple[tuple, tuple]:
    """(modules, data files) a resolved config's run depends on. The closure of a set of
    targets is computed once per process (:func:`forget` drops it)."""
    mods = {m for t in targets(cfg) if (m := defining_module(t, root)) is not None}
    return _closure_of((*ENTRY, *sorted(mods)), root), data_files(cfg, root)


def combine(
    config: str,
    modules: Mapping[str, str],
    data: Mapping[str, str],
    env: Mapping[str, str] | None = None,
) -> str:
    """The identity key of its parts (``env``: default :func:`environment`)."""
    env = environment() if env is None else env
    text = json.dumps(
        [FORMAT, config, sorted(modules.items()), sorted(data.items()), sorted(env.items())]
    )
    return sha256_hex(text.encode())


def identity(cfg: Mapping[str, Any], root: Path = PROJECT_ROOT) -> Identity:
    """The identity of the run of resolved config ``cfg`` with the code under ``root``."""
    mods, files = dependencies(cfg, root)
    modules = {m: module_hash(m, root) for m in mods}
    data = {f: file_hash(f, root) for f in files}
    conf = config_hash(cfg)
    env = environment()
    return Identity(combine(conf, modules, data, env), conf, modules, data, env)


# ---------------------------------------------------------------- the cache
class RunCache:
    """Finished runs by identity in ``directory`` (see the module docstring)."""

    def __init__(self, directory: str | Path | None = None) -> None:
        self.directory = Path(directory or os.environ.get(CACHE_ENV) or DEFAULT_DIR)

    def _entry(self, key: str) -> Path:
        return self.directory / key[:2] / key

    def get(self, key: str) -> dict[str, Any] | None:
        """The record stored for ``key`` (``series`` read back as arrays), or ``None``."""
        entry = self._entry(key)
        try:
            record = json.loads((entry / "record.json").read_text())
            if record.get("identity", {}).get("key") != key:
                return None
            series = entry / "series.npz"
            if series.is_file():
                with np.load(series) as z:
                    record["series"] = {k: z[k] for k in z.files}
            else:
                record["series"] = None
        except (OSError, ValueError, KeyError, EOFError):  # absent, or a damaged entry: recompute
            return None
        return record

    def put(
        self, key: str, record: Mapping[str, Any], series: Mapping[str, np.ndarray] | None = None
    ) -> bool:
        """Store ``record`` (JSON-able) and ``series`` under ``key``; ``False`` if an entry was
        there already (another worker stored the same run first) or the cache is unwritable."""
        entry = self._entry(key)
        if entry.is_dir():
            return False
        tmp = self.directory / f".tmp-{uuid.uuid4().hex}"
        try:
            tmp.mkdir(parents=True)
            (tmp / "record.json").write_text(json.dumps(record, allow_nan=True))
            if series is not None:
                np.savez_compressed(tmp / "series.npz", **series)
            entry.parent.mkdir(parents=True, exist_ok=True)
            os.rename(tmp, entry)  # atomic; fails if entry appeared meanwhile
            return True
        except OSError:
            return False
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
