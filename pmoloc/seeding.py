"""Random streams: one independent stream per random source, all derived from the run's seed.

A run has one integer ``seed``. Every component that draws random numbers asks this module for
*its own* stream, keyed by a fixed constant per source::

    rng(seed, source, *extra) = np.random.default_rng(
        np.random.SeedSequence(seed, spawn_key=(KEYS[source], *extra)))

Two properties follow, and the experiments rest on both:

- **Independence.** Different sources never share a stream, so nothing random is correlated
  with anything else by construction (with one shared ``default_rng(seed)`` the reference draw
  and the initial actions were the *same* uniform numbers, so the initial data sat exactly on
  the future targets). Changing how many numbers one source draws (a longer reference, more
  initial samples, more candidates) leaves every other stream unchanged.
- **Pairing.** The streams depend on the seed and the source only, never on the controller:
  at one seed every controller sees the same reference, the same initial data and the same
  plant noise (common random numbers), so paired comparisons across designs stay paired.

The sources (key: a fixed 32-bit tag, the ASCII of a short name):

==============  ==========  ============================================================
source          key         what draws from it
==============  ==========  ============================================================
reference       ``"REF"``   :class:`~pmoloc.references.RandomSteps` amplitudes and every
                            :class:`~pmoloc.references.Varying` draw (segment lengths,
                            amplitudes, periods, centres, slopes)
initial_data    ``"INIT"``  the ``N`` random initial actions of
                            :func:`~pmoloc.loop.collect_initial_data`
candidates      ``"CAND"``  PMOLOC's random candidate actions (``candidates=random``), also
                            for the MPC subclass's first action
plant_noise     ``"NOIS"``  :class:`~pmoloc.plants.sim.SoftActuatorSim` sensor noise (and
                            so the pty emulator's, which runs that simulator)
surrogate       ``"SURR"``  :class:`~pmoloc.plants.surrogate.GPSurrogatePlant` sampling
                            noise ``ε`` of ``x' = μ + σ ⊙ ε``
fabrication     ``"FAB"``   :meth:`~pmoloc.plants.sim.ActuatorPhysics.unit` parameter
                            perturbations; keyed by the *unit index*, not the run seed,
                            so unit ``k`` is the same physical unit in every run
search          ``"SRCH"``  the MPC's CEM/MPPI sampling of action sequences
particles       ``"PART"``  the MPC's particle-propagation noise; one stream per decision
                            (``extra = (decision,)``): common random numbers across the
                            candidate sequences of one decision
policy_centres  ``"PCEN"``  PILCO's scrambled-Sobol RBF centres (a torch seed)
policy_targets  ``"PTGT"``  PILCO's initial RBF targets ``0.1 · N(0, 1)`` (a torch seed)
==============  ==========  ============================================================

Each stream is re-created from its key where its owner restarts (a plant's ``reset``
re-seeds its noise; a reference is drawn afresh by each ``segments`` call), so repeating a
run repeats it bit for bit.

Not per run: :data:`pmoloc.analysis.stats.BOOT_SEED`, the fixed seed of the statistics' bootstrap
(a property of the analysis, the same for every report). ILMPC and the grid-candidate PMOLOC
draw nothing.
"""

from __future__ import annotations

import numpy as np

from pmoloc.errors import ConfigError


def _tag(name: str) -> int:
    """A short ASCII name as a big-endian integer (``"REF"`` → ``0x524546``)."""
    return int.from_bytes(name.encode("ascii"), "big")


#: source name → fixed key of its stream (never renumber one: that changes its draws).
KEYS: dict[str, int] = {
    "reference": _tag("REF"),
    "initial_data": _tag("INIT"),
    "candidates": _tag("CAND"),
    "plant_noise": _tag("NOIS"),
    "surrogate": _tag("SURR"),
    "fabrication": _tag("FAB"),
    "search": _tag("SRCH"),
    "particles": _tag("PART"),
    "policy_centres": _tag("PCEN"),
    "policy_targets": _tag("PTGT"),
}


def seed_sequence(seed: int, source: str, *extra: int) -> np.random.SeedSequence:
    """The :class:`~numpy.random.SeedSequence` of ``source``'s stream at ``seed``.

    Args:
        seed: the run's seed (for ``fabrication``: the unit index), an integer ``>= 0``.
        source: one of :data:`KEYS`.
        extra: further non-negative integers that split the stream (e.g. the decision index
            of ``particles``).

    Raises:
        ConfigError: ``seed`` for a seed that is not a non-negative integer; ValueError for
            an unknown source (a programming error, not a config value).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError("seed", f"expected an integer >= 0, got {seed!r}")
    if source not in KEYS:
        raise ValueError(f"unknown random source {source!r}; known: {', '.join(KEYS)}")
    return np.random.SeedSequence(int(seed), spawn_key=(KEYS[source], *map(int, extra)))


def rng(seed: int, source: str, *extra: int) -> np.random.Generator:
    """A fresh generator on ``source``'s stream at ``seed`` (see the module's table)."""
    return np.random.default_rng(seed_sequence(seed, source, *extra))


def torch_seed(seed: int, source: str, *extra: int) -> int:
    """An integer seed for torch (``Generator.manual_seed``, ``SobolEngine(seed=)``) on
    ``source``'s stream: 63 bits of the stream's state, so it fits a signed 64-bit int."""
    hi, lo = seed_sequence(seed, source, *extra).generate_state(2, np.uint32)
    return ((int(hi) << 32) | int(lo)) & (2**63 - 1)
