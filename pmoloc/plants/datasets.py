"""Recorded actuator datasets (docs/plants.md): CSV reading, writing and validation.

A dataset is a CSV file with a header and one row per sample period ``dt``::

    t_s,u_kPa,pressure_kPa,angle_deg
    0.0000,0,0.1213,-0.0841
    0.1000,57,0.2207,-0.1650
    0.2000,57,55.8473,31.3724

========================  =====  ===================================================
column                    unit   meaning
========================  =====  ===================================================
``t_s``                   s      time of the measurement, from the plant's reset
``u_kPa``                 kPa    command applied *from* ``t_k`` to ``t_{k+1}``
``pressure_kPa``          kPa    valve pressure measured at ``t_k``
``angle_deg``             deg    bending angle measured at ``t_k``
========================  =====  ===================================================

Row convention: row ``k`` holds the state ``x_k = [angle_k, pressure_k]`` measured at ``t_k``
and the command ``u_k`` chosen after that measurement and held (zero-order hold) until the
next one. Row 0 is the state at rest right after ``reset()``. A dataset of ``n`` rows thus
holds ``n − 1`` transitions ``(x_k, u_k, x_{k+1})``, ``k = 0 .. n−2``
(:meth:`ActuatorDataset.transitions`); the last row's command has no recorded consequence.
This is the closed loop's own order: measure, decide, apply (``pmoloc.loop``).

Reading is strict -- only a regular file of at most :data:`MAX_BYTES` is read (not a device
such as ``/dev/zero``, a FIFO or a directory), and a dataset trains the "true model" of a
simulated plant, so a bad row is an error, never skipped: :func:`load_dataset` raises
:class:`DatasetError` naming the file and the line (1-based, the header is line 1) for a wrong
header, a wrong column count, a blank line inside the file, a non-numeric cell, NaN or inf, a
time that does not increase, a gap in time longer than :data:`MAX_GAP_PERIODS` sampling
periods, too few rows, or a value outside the actuator's range (when
:class:`DatasetBounds` are given).

Writing is loss-free: :func:`save_dataset` writes a temporary file beside the target and
renames it over the target (atomic on POSIX and Windows), and :class:`DatasetWriter` streams
rows as they are recorded to ``<name>.partial.csv`` (flushed each row) and renames it to the
target on :meth:`~DatasetWriter.commit` -- a crash leaves either the old file or the new one,
plus whatever was recorded in the partial file.
"""

from __future__ import annotations

import math
import os
import stat
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pmoloc.errors import PmolocError

COLUMNS = ("t_s", "u_kPa", "pressure_kPa", "angle_deg")
HEADER = ",".join(COLUMNS)
#: The largest dataset file read, bytes: 64 MiB. A row is ~30 bytes (:func:`format_row`), so
#: this is ~2 million samples, 62 hours at 10 Hz -- a thousand times the paper's D1 (1200 rows,
#: ~40 kB) -- and reading it holds ~0.4 GB at most (the bytes, the text, its lines, the array).
MAX_BYTES = 64 * 2**20
#: the longest interval between two rows, in sampling periods (the median interval): a row is
#: one period after the last, give or take a late sample (a missed deadline makes two); a gap
#: longer than this (a pause, two recordings concatenated) is no transition of one period
MAX_GAP_PERIODS = 2.5
_UMASK = os.umask(0)  # read the process umask (the only portable way) and restore it
os.umask(_UMASK)


class DatasetError(PmolocError, ValueError):
    """A dataset file is missing, malformed, too short or out of range.

    Attributes:
        path: the file.
        line: the 1-based line at fault (``None`` for the whole file).
        message: what was expected and what was found.
    """

    def __init__(self, path: str | os.PathLike, line: int | None, message: str) -> None:
        self.path, self.line, self.message = Path(path), line, message
        where = f"{self.path}" if line is None else f"{self.path}, line {line}"
        super().__init__(f"dataset {where}: {message}")


@dataclass(frozen=True)
class DatasetBounds:
    """The actuator's ranges a dataset must respect (a check against unit and column mix-ups).

    Commands must lie within ``[u_min, u_max]``. Measurements may leave their range by
    ``margin`` times its width: an actuator bends past the controller's ``x_max`` at full
    pressure (C: 175° at 100 kPa, ``x_max`` 160°), and sensor noise makes a vented pressure
    slightly negative. The angle range is ``[x_min, x_max]``, the pressure's ``[u_min, u_max]``.
    """

    u_min: float
    u_max: float
    x_min: float
    x_max: float
    margin: float = 0.25

    @classmethod
    def of(cls, actuator, margin: float = 0.25) -> DatasetBounds:
        """Bounds of an actuator (anything with ``u_min, u_max, x_min, x_max``)."""
        keys = ("u_min", "u_max", "x_min", "x_max")
        return cls(**{k: float(getattr(actuator, k)) for k in keys}, margin=margin)

    def ranges(self) -> dict[int, tuple[float, float]]:
        """Allowed ``(low, high)`` per column index (time excluded)."""
        mu, mx = self.margin * (self.u_max - self.u_min), self.margin * (self.x_max - self.x_min)
        return {
            1: (self.u_min, self.u_max),
            2: (self.u_min - mu, self.u_max + mu),
            3: (self.x_min - mx, self.x_max + mx),
        }


@dataclass(frozen=True, eq=False)
class ActuatorDataset:
    """A recorded dataset: ``n`` samples, see the module docstring for the row convention.

    Attributes:
        t: ``(n,)`` measurement times, s (strictly increasing).
        u: ``(n,)`` commands, kPa (``u[k]`` held from ``t[k]`` to ``t[k+1]``).
        pressure: ``(n,)`` measured pressures at ``t[k]``, kPa.
        angle: ``(n,)`` measured angles at ``t[k]``, deg.
        path: the file it was read from, if any.
    """

    t: np.ndarray
    u: np.ndarray
    pressure: np.ndarray
    angle: np.ndarray
    path: Path | None = None

    def __post_init__(self) -> None:
        arrays = [np.array(a, dtype=float).reshape(-1) for a in self.columns()]
        if len({len(a) for a in arrays}) != 1:
            raise ValueError(f"columns differ in length: {[len(a) for a in arrays]}")
        for name, a in zip(("t", "u", "pressure", "angle"), arrays, strict=True):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(t, u, pressure, angle)``, the file's column order."""
        return self.t, self.u, self.pressure, self.angle

    def __len__(self) -> int:
        return len(self.t)

    @property
    def states(self) -> np.ndarray:
        """``n x nx`` measured states ``[angle_deg, pressure_kPa]`` (the package's order)."""
        return np.column_stack([self.angle, self.pressure])

    @property
    def dt(self) -> float:
        """The median sampling period, s (NaN for fewer than two rows)."""
        return float(np.median(np.diff(self.t))) if len(self) > 1 else math.nan

    def transitions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``n − 1`` transitions: states ``X`` (``N x nx``), commands ``U`` (``N x nu``)
        and next states ``Y`` (``N x nx``), ``Y[k]`` measured one period after ``X[k]``."""
        x = self.states
        return x[:-1].copy(), self.u[:-1, None].copy(), x[1:].copy()

    def validate(self, min_rows: int = 2, bounds: DatasetBounds | None = None) -> None:
        """The checks of :func:`load_dataset` on the arrays (line ``k + 2`` is row ``k``).

        Raises:
            DatasetError: naming the file (``<memory>`` if none) and the line of the first bad
                value.
        """
        path = self.path or Path("<memory>")
        data = np.column_stack(self.columns())
        for k, row in enumerate(data):
            _check_row(path, k + 2, row, data[k - 1, 0] if k else None, bounds)
        _check_length(path, len(data), min_rows)
        _check_gaps(path, data[:, 0])


def load_dataset(
    path: str | os.PathLike, *, min_rows: int = 2, bounds: DatasetBounds | None = None
) -> ActuatorDataset:
    """Read and validate a dataset CSV.

    Args:
        path: the file.
        min_rows: the fewest samples the caller can use (e.g. 100 for a "true model" D1,
            2 for one transition).
        bounds: the actuator's ranges; ``None`` skips the range checks.

    Returns:
        The dataset, with ``path`` set.

    Raises:
        DatasetError: naming the file and the line (see the module docstring).
    """
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise DatasetError(path, None, "no such file") from None
    except OSError as exc:
        raise DatasetError(path, None, f"cannot be read: {exc}") from None
    if not stat.S_ISREG(info.st_mode):
        raise DatasetError(path, None, f"expected a regular file, got {_file_kind(info.st_mode)}")
    if info.st_size > MAX_BYTES:
        raise DatasetError(
            path, None, f"expected at most {MAX_BYTES // 2**20} MiB "
            "(pmoloc.plants.datasets.MAX_BYTES), "
            f"got {info.st_size / 2**20:.0f} MiB",
        )  # fmt: skip
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_BYTES + 1)  # no more than the limit, should the file grow
        if len(data) > MAX_BYTES:
            raise DatasetError(path, None, f"expected at most {MAX_BYTES // 2**20} MiB, it grew")
        text = data.decode("utf-8-sig")  # tolerate a spreadsheet's BOM
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(path, None, f"cannot be read as UTF-8 text: {exc}") from None
    lines = text.splitlines()
    while lines and not lines[-1].strip():  # trailing blank lines are harmless
        lines.pop()
    if not lines:
        raise DatasetError(path, 1, f"empty file; expected the header {HEADER!r}")
    header = tuple(c.strip() for c in lines[0].split(","))
    if header != COLUMNS:
        raise DatasetError(path, 1, f"expected the header {HEADER!r}, got {lines[0]!r}")
    rows = np.empty((len(lines) - 1, len(COLUMNS)))
    for k, line in enumerate(lines[1:]):
        lineno = k + 2
        cells = line.split(",")
        if not line.strip():
            raise DatasetError(path, lineno, "blank line inside the data")
        if len(cells) != len(COLUMNS):
            raise DatasetError(
                path, lineno, f"expected {len(COLUMNS)} columns ({HEADER}), got {len(cells)}"
            )
        for j, cell in enumerate(cells):
            try:
                rows[k, j] = float(cell)
            except ValueError:
                raise DatasetError(
                    path, lineno, f"column {COLUMNS[j]}: expected a number, got {cell.strip()!r}"
                ) from None
        _check_row(path, lineno, rows[k], rows[k - 1, 0] if k else None, bounds)
    _check_length(path, len(rows), min_rows)
    _check_gaps(path, rows[:, 0])
    return ActuatorDataset(*rows.T, path=path)


def _check_gaps(path: Path, t: np.ndarray) -> None:
    """Refuse an interval between rows of more than :data:`MAX_GAP_PERIODS` sampling periods
    (the median interval), naming the line after the gap."""
    if t.size < 3:
        return
    dt = np.diff(t)
    period = float(np.median(dt))
    late = np.flatnonzero(dt > MAX_GAP_PERIODS * period)
    if late.size:
        k = int(late[0])
        raise DatasetError(
            path, k + 3, f"column t_s: a gap of {dt[k]:g} s after {t[k]:g} s; the sampling "
            f"period is {period:g} s (at most {MAX_GAP_PERIODS:g} periods between rows)",
        )  # fmt: skip


def _file_kind(mode: int) -> str:
    kinds = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"),
             (stat.S_ISSOCK, "a socket"))  # fmt: skip
    return next((name for test, name in kinds if test(mode)), "not a regular file")


def _check_row(
    path: Path, lineno: int, row: np.ndarray, t_prev: float | None, bounds: DatasetBounds | None
) -> None:
    for j, value in enumerate(row):
        if not math.isfinite(value):
            raise DatasetError(
                path, lineno, f"column {COLUMNS[j]}: expected a finite number, got {value}"
            )
    if t_prev is not None and not row[0] > t_prev:
        raise DatasetError(
            path, lineno, f"column t_s: time must increase, got {row[0]:g} after {t_prev:g}"
        )
    if bounds is not None:
        for j, (low, high) in bounds.ranges().items():
            if not low <= row[j] <= high:
                raise DatasetError(
                    path,
                    lineno,
                    f"column {COLUMNS[j]}: expected a value in [{low:g}, {high:g}] (the "
                    f"actuator's range), got {row[j]:g}",
                )


def _check_length(path: Path, n: int, min_rows: int) -> None:
    if n < min_rows:
        raise DatasetError(
            path,
            n + 1,
            f"too few rows: expected at least {min_rows} samples, the file ends after {n}",
        )


# ---------------------------------------------------------------- writing
def format_row(t: float, u: float, pressure: float, angle: float) -> str:
    """One CSV line (with its newline), in the column order of :data:`COLUMNS`."""
    return f"{t:.4f},{u:.6g},{pressure:.4f},{angle:.4f}\n"


def save_dataset(path: str | os.PathLike, dataset: ActuatorDataset) -> Path:
    """Validate ``dataset`` and write it to ``path`` atomically (temporary file + rename).

    Returns:
        The path written.

    Raises:
        DatasetError: if the data would not load back (non-finite value, time not increasing).
    """
    path = Path(path)
    dataset.validate(min_rows=0)
    rows = np.column_stack(dataset.columns())
    atomic_write(path, [HEADER + "\n", *(format_row(*r) for r in rows)])
    return path


def atomic_write(path: str | os.PathLike, chunks: Iterable[str]) -> None:
    """Write text ``chunks`` to ``path`` through a temporary file in the same directory and a
    rename: readers (and a crash) see the old file or the complete new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:  # keep the target's permissions; a new file gets the usual ones (mkstemp's are 0600)
        mode = stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        mode = 0o666 & ~_UMASK
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.writelines(chunks)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(directory: Path) -> None:
    """Make a rename durable (POSIX); a no-op where directories cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def partial_path(path: str | os.PathLike) -> Path:
    """Where :class:`DatasetWriter` streams ``path`` while recording: ``D1.csv`` ->
    ``D1.partial.csv``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.partial{path.suffix or '.csv'}")


class DatasetWriter:
    """Stream a dataset to disk as it is recorded, without ever losing a sample.

    Rows go to :func:`partial_path` (``D1.partial.csv``) and are flushed one by one, so a
    crash, Ctrl-C or a killed process keeps every row written so far; :meth:`commit` renames
    the complete file over ``path`` atomically, so ``path`` is never a half-written file.
    Each row is checked as it is appended (finite values, increasing time).

    Args:
        path: the final file, e.g. ``data/A/D1.csv``.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.partial = partial_path(self.path)
        self.partial.parent.mkdir(parents=True, exist_ok=True)
        self.rows = 0
        self._t_prev: float | None = None
        self._file = open(self.partial, "w", encoding="utf-8", newline="\n")  # noqa: SIM115
        self._file.write(HEADER + "\n")
        self._file.flush()

    def append(self, t: float, u: float, pressure: float, angle: float) -> None:
        """Write one sample (see the module docstring for what ``u`` means) and flush it.

        Raises:
            DatasetError: a non-finite value or a time that does not increase.
        """
        row = np.array([t, u, pressure, angle], dtype=float)
        _check_row(self.partial, self.rows + 2, row, self._t_prev, None)
        self._file.write(format_row(*row))
        self._file.flush()
        self._t_prev, self.rows = float(row[0]), self.rows + 1

    def commit(self) -> Path:
        """Close the partial file and rename it to ``path`` (atomic); returns ``path``."""
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.partial, self.path)
        _fsync_dir(self.path.parent)
        return self.path

    def abort(self) -> Path:
        """Close the partial file and keep it (``path`` is left untouched); returns it."""
        if not self._file.closed:
            self._file.flush()
            self._file.close()
        return self.partial

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, *exc: object) -> None:
        if not self._file.closed:  # not committed: an exception, or the caller forgot
            self.abort()
