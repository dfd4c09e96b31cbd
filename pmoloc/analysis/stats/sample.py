"""A metric's values over seeds as a sample: a 1-D float64 vector (:func:`vector`), the test
of data that decide nothing (:func:`degenerate`), the fixed-seed percentile bootstrap
(:func:`bootstrap_ci`) and the strict-JSON form of every result (:class:`ToDict`)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import numpy as np

N_BOOT = 10_000  #: bootstrap resamples of :func:`bootstrap_ci`
BOOT_SEED = 20240611  #: fixed bootstrap seed
MIN_N = 3  #: fewer values than this decide nothing (the spread itself is not estimated)
#: A spread below ``ROUNDING * eps * magnitude`` is rounding, not variation: two float64
#: metrics of magnitude m computed along different paths differ by a few eps * m per
#: operation, and numpy's pairwise sums over thousands of samples add ~log2(T) eps * m; 128
#: covers that with margin while any spread a measurement can resolve stays far above it.
ROUNDING = 128


def _plain(value: object) -> object:
    """One field as strict-JSON-friendly Python: non-finite float -> None, tuple -> list."""
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class ToDict:
    """A result dataclass whose :meth:`to_dict` is strict JSON (``None`` for NaN)."""

    def to_dict(self) -> dict:
        """The fields as plain ints, floats, strings, lists and ``None`` (for NaN)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}


def vector(name: str, values: Iterable[float | None]) -> np.ndarray:
    """``values`` as a 1-D float64 array (``None`` -> NaN), or ``ValueError`` naming it."""
    arr = np.asarray(values if isinstance(values, np.ndarray) else list(values), dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D (one value per seed), got shape {arr.shape}")
    return arr


def check_choice(name: str, value: object, allowed: Iterable[object]) -> None:
    """``ValueError`` naming ``name`` unless ``value`` is one of ``allowed``."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def pct(confidence: float) -> str:
    """A confidence level as text: ``0.95`` -> ``"95 %"``."""
    return f"{100 * confidence:g} %"


def degenerate(d: np.ndarray, magnitude: float) -> str:
    """Why ``d`` (finite, shape ``(n,)``) cannot decide a claim, or ``""`` if it can.

    ``n < MIN_N``, or a sample std at or below ``ROUNDING * eps * magnitude`` (``magnitude``:
    the largest absolute value the differences were computed from). A t interval of such data
    has width ~0 and would turn rounding into certainty.
    """
    if d.size < MIN_N:
        return f"n = {d.size} < {MIN_N}"
    floor = ROUNDING * np.finfo(float).eps * max(float(magnitude), float(np.max(np.abs(d))))
    if float(np.std(d, ddof=1)) <= floor:
        return f"spread at rounding level (std ≤ {floor:.2g})"
    return ""


def bootstrap_ci(d: np.ndarray, confidence: float) -> tuple[float, float]:
    """Percentile bootstrap CI of ``mean(d)``, ``d`` of shape ``(n,)``, ``n >= 2``."""
    if np.all(d == d[0]):
        return float(d[0]), float(d[0])
    rng = np.random.default_rng(BOOT_SEED)
    means = d[rng.integers(0, d.size, size=(N_BOOT, d.size))].mean(axis=1)
    lo, hi = np.percentile(means, [50 * (1 - confidence), 50 * (1 + confidence)])
    return float(lo), float(hi)
