"""The static import closure of project modules, and each module's normalised hash.

What a run can execute is every project module reachable by ``import`` statements from its
entry and its config's ``_target_``\\ s, those inside functions too (lazy imports are how a
builder reaches its controller): the closure may be larger than what one run executes, never
smaller. A module is normalised by dumping its syntax tree without docstrings (comments are not
in the tree), so an edit of prose changes no hash. :mod:`pmoloc.tracking.runcache` builds a
run's identity from them.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from pmoloc.tracking.provenance import PROJECT_ROOT

#: the project's packages: imports of anything else are the environment's, not hashed
PACKAGES = ("pmoloc", "experiments")
#: packages that only draw figures (with their submodules); a cached record holds none
DRAWING_ONLY = frozenset({"pmoloc.analysis.plots"})


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def module_path(name: str, root: Path = PROJECT_ROOT) -> Path | None:
    """The source file of project module ``name`` (``pmoloc.controllers.pilco.controller``), or
    ``None``
    if it is not a project module."""
    if name.split(".")[0] not in PACKAGES:
        return None
    base = root.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if (
                body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)
            ):
                node.body = body[1:] or [ast.Pass()]
    return tree


@functools.lru_cache(maxsize=512)
def _parsed(path: Path, mtime_ns: int, size: int) -> tuple[str, tuple[ast.AST, ...]]:
    """(normalised hash, import nodes) of a source file; keyed by its stat, so an edited
    file is read again."""
    tree = ast.parse(path.read_bytes(), filename=str(path))
    imports = tuple(n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom))
    digest = sha256_hex(ast.dump(_strip_docstrings(tree), include_attributes=False).encode())[:16]
    return digest, imports


def _parse(path: Path) -> tuple[str, tuple[ast.AST, ...]]:
    st = path.stat()
    return _parsed(path, st.st_mtime_ns, st.st_size)


def module_hash(name: str, root: Path = PROJECT_ROOT) -> str:
    """The normalised hash of a project module: its syntax tree without docstrings."""
    path = module_path(name, root)
    if path is None:
        raise ValueError(f"{name!r} is not a project module under {root}")
    return _parse(path)[0]


def _imported(name: str, path: Path, root: Path) -> set[str]:
    """The project modules that ``import`` statements of module ``name`` name (anywhere in
    it), with the packages a dotted import executes first."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in _parse(path)[1]:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
            continue
        base = node.module or ""
        if node.level:  # relative: from .x import y
            parts = package.split(".")
            parts = parts[: len(parts) - node.level + 1]
            base = ".".join([*parts, *([base] if base else [])])
        found.add(base)
        found.update(f"{base}.{a.name}" for a in node.names)  # from pkg import submodule
    out = set()
    for mod in found:
        parts = mod.split(".")
        for i in range(1, len(parts) + 1):  # importing a.b.c runs a and a.b first
            if module_path(".".join(parts[:i]), root) is not None:
                out.add(".".join(parts[:i]))
    return out


def closure(roots: Iterable[str], root: Path = PROJECT_ROOT) -> tuple[str, ...]:
    """Every project module reachable from ``roots`` by ``import`` statements (sorted)."""
    seen: set[str] = set()
    todo = [r for r in roots if module_path(r, root) is not None]
    while todo:
        name = todo.pop()
        if name in seen or _drawing_only(name):
            continue
        seen.add(name)
        todo.extend(_imported(name, module_path(name, root), root) - seen)
    return tuple(sorted(seen))


def _drawing_only(name: str) -> bool:
    return any(name == d or name.startswith(d + ".") for d in DRAWING_ONLY)


def target_module(target: str, root: Path = PROJECT_ROOT) -> str | None:
    """The project module a ``_target_`` names (``pkg.mod:attr`` or ``pkg.mod.attr``)."""
    path = target.replace(":", ".")
    parts = path.split(".")
    for i in range(len(parts), 0, -1):
        if module_path(".".join(parts[:i]), root) is not None:
            return ".".join(parts[:i])
    return None


def defining_module(target: str, root: Path = PROJECT_ROOT) -> str | None:
    """The project module that defines what ``target`` names: :func:`target_module`, or, for
    a name an old path forwards (:mod:`pmoloc._moved`, a user's config written before a move),
    the module it forwards to (looked up by importing the old path's module)."""
    module = target_module(target, root)
    attr = target.replace(":", ".")[len(module or "") + 1 :]
    if module is None or not attr or "." in attr:
        return module
    if attr in _names_defined(module, root):
        return module
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            found = getattr(importlib.import_module(module), attr, None)
        except Exception:  # noqa: BLE001  (the run's own import reports it, naming the key)
            return module
    owner = getattr(found, "__module__", None)
    return owner if owner and module_path(owner, root) is not None else module


@functools.lru_cache(maxsize=256)
def _names_defined(name: str, root: Path) -> frozenset[str]:
    """The names a module's top level binds (definitions, assignments, imports)."""
    tree = ast.parse(module_path(name, root).read_bytes())
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            out.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                out.update(n.id for n in ast.walk(t) if isinstance(n, ast.Name))
        elif isinstance(node, ast.Import | ast.ImportFrom):
            out.update((a.asname or a.name).split(".")[0] for a in node.names)
    return frozenset(out)


def targets(cfg: Any) -> set[str]:
    """Every ``_target_`` string in a resolved config."""
    found: set[str] = set()
    if isinstance(cfg, Mapping):
        for k, v in cfg.items():
            if k == "_target_" and isinstance(v, str):
                found.add(v)
            else:
                found |= targets(v)
    elif isinstance(cfg, list | tuple):
        for v in cfg:
            found |= targets(v)
    return found


def forget_names() -> None:
    """Drop the top-level names read so far (:func:`defining_module`)."""
    _names_defined.cache_clear()
