"""Random streams (:mod:`pmoloc.seeding`): independent sources, paired across controllers.

The null bounds: for ``n`` independent pairs the sample correlation ``r`` is approximately
``N(0, 1/n)`` (exactly mean 0, variance ``1/(n-1)``), so ``|r| < z / sqrt(n)`` holds with
probability ``2 Φ(z) - 1``. ``z = 3`` (0.27 % false alarm) for one correlation; for a family
of ``m`` correlations ``z`` is Bonferroni's ``Φ⁻¹(1 - 0.0027 / (2m))``. The old design (one
``default_rng(seed)`` for the reference and the initial actions) gives ``r = +1`` exactly,
which every bound here rejects by a factor of more than ten.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from scipy.stats import norm

from pmoloc import seeding
from pmoloc.config.build import build_experiment
from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.errors import ConfigError
from pmoloc.loop import LoopConfig, collect_initial_data, run_closed_loop
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import RandomSteps, Varying
from pmoloc.results import Dataset, Timeseries

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"
SEEDS = range(100)
# Recovering a draw: (y - clean) / σ with |y| <= 200 (deg or kPa) and σ >= 0.25 rounds to at
# most 2 ulp(200) / 0.25 ≈ 2.3e-13; 1e-11 leaves a factor 40 for the sim's few operations.
NOISE_ATOL = 1e-11
K = 10  # values per seed that are compared: the paper's 10 steps, the first 10 actions


def _r(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1])


def initial_actions(seed: int, n: int = K, high: float = 120.0) -> np.ndarray:
    """The loop's random initial actions at ``seed``, as applied (rounded to 1 kPa)."""
    plant = SoftActuatorSim(ACTUATORS["A"], seed=seed)
    data = Dataset()
    collect_initial_data(
        plant, LoopConfig(num_init_samples=n, init_high=high, seed=seed), data, Timeseries()
    )
    return data.arrays()[1][:, 0]


class NoiseRecorder:
    """The real simulator, with the sensor noise of every measurement written down.

    The noise is recovered from the simulator's own noise-free state (``state_dict``): angle
    ``(y - ((1 + g) θ + b)) / σ_θ``, pressure ``(y - p) / σ_p``, i.e. the standard-normal
    draws themselves, up to rounding of a few eps.
    """

    def __init__(self, plant: SoftActuatorSim) -> None:
        self.plant, self.noise = plant, []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.plant, name)

    def _record(self, y: np.ndarray) -> np.ndarray:
        s, ph = self.plant.state_dict(), self.plant.physics
        angle = (1.0 + ph.sensor_gain) * (s["theta_fast"] + s["theta_creep"]) + ph.sensor_bias
        self.noise.append(
            ((y[0] - angle) / ph.angle_noise, (y[1] - s["pressure"]) / ph.pressure_noise)
        )
        return y

    def reset(self) -> np.ndarray:
        return self._record(self.plant.reset())

    def step(self, u: float) -> np.ndarray:
        return self._record(self.plant.step(u))


def experiment(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    return build_experiment(OmegaConf.to_container(cfg, resolve=True))


# ---------------------------------------------------------------- independence
def test_reference_and_initial_actions_are_uncorrelated_over_100_seeds() -> None:
    """Pooled over 100 seeds, step i's reference and initial action i: |r| < 3/sqrt(n)."""
    ref = np.concatenate([RandomSteps(K, seed=s).values / 130.0 for s in SEEDS])
    act = np.concatenate([initial_actions(s) / 120.0 for s in SEEDS])
    n = ref.size
    assert abs(_r(ref, act)) < 3.0 / np.sqrt(n), _r(ref, act)
    # the test can fail: one shared stream (the old design) puts the data on the targets
    old_ref = np.concatenate([np.random.default_rng(s).uniform(0, 130, K) / 130 for s in SEEDS])
    old_act = np.concatenate(
        [np.round(np.random.default_rng(s).uniform(0, 120, K)) / 120 for s in SEEDS]
    )
    assert _r(old_ref, old_act) > 0.99


def test_first_random_candidates_are_not_the_initial_actions() -> None:
    """The first decision's random candidates: none equals the initial action of its index,
    and pooled over 100 seeds they are uncorrelated with them (|r| < 3/sqrt(n))."""
    cands, acts = [], []
    for s in SEEDS:
        cfg = PmolocConfig(
            u_min=0.0,
            u_max=120.0,
            x_min=0.0,
            x_max=130.0,
            num_candidates=120,
            candidates="random",
            seed=s,
        )
        c = PmolocController(cfg).candidates()[:K]
        a = initial_actions(s)
        # a candidate is a continuous draw, an action a rounded one: equality is the old
        # design's identity (before rounding), so compare before rounding as well
        a_raw = seeding.rng(s, "initial_data").uniform(0.0, 120.0, K)
        assert not np.any(np.isclose(c, a_raw, rtol=0, atol=1e-9)), s
        cands.append(c / 120.0)
        acts.append(a / 120.0)
    c, a = np.concatenate(cands), np.concatenate(acts)
    assert abs(_r(c, a)) < 3.0 / np.sqrt(c.size), _r(c, a)


def test_every_pair_of_sources_is_uncorrelated() -> None:
    """All sources pairwise, 10 uniforms per seed pooled over 100 seeds; Bonferroni over the
    pairs. And no two sources (or two seeds) share a stream: 4 raw 64-bit words each, all
    distinct over every (source, seed)."""
    draws = {
        src: np.concatenate([seeding.rng(s, src).random(K) for s in SEEDS]) for src in seeding.KEYS
    }
    pairs = list(itertools.combinations(draws, 2))
    z = norm.ppf(1.0 - 0.0027 / (2 * len(pairs)))
    for a, b in pairs:
        r = _r(draws[a], draws[b])
        assert abs(r) < z / np.sqrt(K * len(SEEDS)), (a, b, r)
    words = [
        tuple(seeding.rng(s, src).integers(0, 2**63, 4)) for src in seeding.KEYS for s in SEEDS
    ]
    assert len(set(words)) == len(words)
    # nor the plain generator of the seed, nor SeedSequence(seed).spawn's children
    plain = {tuple(np.random.default_rng(s).integers(0, 2**63, 4)) for s in SEEDS}
    spawned = {
        tuple(np.random.default_rng(c).integers(0, 2**63, 4))
        for s in SEEDS
        for c in np.random.SeedSequence(s).spawn(4)
    }
    assert not (set(words) & plain) and not (set(words) & spawned)


def test_changing_one_sources_use_leaves_the_others_unchanged() -> None:
    """More initial samples, more candidates, a longer reference: the other streams' draws
    are the same numbers."""
    seed = 5
    base = seeding.rng(seed, "candidates").uniform(0, 120, 60)
    noise_a = SoftActuatorSim(ACTUATORS["A"], seed=seed)
    noise_a.reset()
    # 10 vs 40 initial actions: the reference and the candidates do not move
    assert np.array_equal(initial_actions(seed, 10), initial_actions(seed, 40)[:10])
    assert np.array_equal(RandomSteps(10, seed=seed).values, RandomSteps(25, seed=seed).values[:10])
    cfg = dict(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0, candidates="random", seed=seed)
    c60 = PmolocController(PmolocConfig(num_candidates=60, **cfg)).candidates()
    assert np.array_equal(c60, base)
    # a run with 20 initial samples and 60 candidates against one with 40 and 120: same
    # reference segments; the noise of the n-th measurement is the same draw in both
    runs = []
    for n_init, m in ((20, 60), (40, 120)):
        plant = NoiseRecorder(SoftActuatorSim(ACTUATORS["A"], seed=seed))
        ctrl = PmolocController(PmolocConfig(num_candidates=m, **cfg))
        ref = RandomSteps(2, 0.5, 20.0, 110.0, seed=seed).segments(0.1)
        res = run_closed_loop(plant, ctrl, ref, LoopConfig(num_init_samples=n_init, seed=seed))
        assert res.status == "FINISHED", res.reason
        runs.append(np.array(plant.noise))
    k = min(len(r) for r in runs)
    np.testing.assert_allclose(runs[0][:k], runs[1][:k], rtol=0, atol=NOISE_ATOL)
    # Varying draws all its segments from the reference stream: a re-draw repeats them
    v = Varying(seed=seed)
    assert all(np.array_equal(a, b) for a, b in zip(v.segments(0.1), v.segments(0.1), strict=True))


# ---------------------------------------------------------------- pairing
@pytest.mark.parametrize("seed", [3])
def test_two_controllers_at_one_seed_see_the_same_reference_initial_data_and_noise(
    seed: int,
) -> None:
    """pmoloc (grid), pmoloc (random candidates) and ilmpc, built from the real Hydra
    composition at one seed: identical reference segments, identical initial actions, and the
    same sensor-noise draw at every measurement, although their commands differ."""
    base = [f"seed={seed}", "smoke=true"]
    arms = {
        "pmoloc": base,
        "pmoloc_random": [*base, "controller.candidates=random"],
        "ilmpc": [*base, "controller=ilmpc"],
    }
    out = {}
    for name, overrides in arms.items():
        exp = experiment(overrides)
        plant = NoiseRecorder(exp.plant)
        res = run_closed_loop(plant, exp.controller, exp.segments, exp.loop)
        assert res.status == "FINISHED", (name, res.reason)
        n0 = exp.loop.num_init_samples
        u = res.timeseries.as_arrays()["u"]
        out[name] = (exp.segments, u[:n0], u[n0:], np.array(plant.noise))
    ref0, init0, ctl0, noise0 = out["pmoloc"]
    for name, (ref, init, _, noise) in out.items():
        assert len(ref) == len(ref0) and all(
            np.array_equal(a, b) for a, b in zip(ref, ref0, strict=True)
        )
        assert np.array_equal(init, init0), name
        assert noise.shape == noise0.shape, name
        np.testing.assert_allclose(noise, noise0, rtol=0, atol=NOISE_ATOL, err_msg=name)
    # the draws are the plant-noise stream's standard normals, in order (the sim draws them
    # in chunks; a chunked draw is the same sequence)
    expected = seeding.rng(seed, "plant_noise").standard_normal(noise0.shape)
    np.testing.assert_allclose(noise0, expected, rtol=0, atol=NOISE_ATOL)
    assert not np.array_equal(out["ilmpc"][2], ctl0)  # the pairing is not a copy of one run
    # and another seed is another draw
    other = experiment([f"seed={seed + 1}", "smoke=true"])
    assert not np.array_equal(other.segments[0], ref0[0])


# ---------------------------------------------------------------- the module
def test_streams_are_reproducible_and_torch_seeds_fit() -> None:
    for src in seeding.KEYS:
        assert np.array_equal(seeding.rng(7, src).random(5), seeding.rng(7, src).random(5))
        t = seeding.torch_seed(7, src)
        assert 0 <= t < 2**63 and t == seeding.torch_seed(7, src)
    assert seeding.rng(7, "particles", 0).random() != seeding.rng(7, "particles", 1).random()
    assert len(set(seeding.KEYS.values())) == len(seeding.KEYS)
    assert all(0 < k < 2**32 for k in seeding.KEYS.values())


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3", None])
def test_a_bad_seed_is_one_config_error(bad: Any) -> None:
    with pytest.raises(ConfigError, match="seed"):
        seeding.rng(bad, "reference")


def test_an_unknown_source_is_named() -> None:
    with pytest.raises(ValueError, match="unknown random source 'refernce'"):
        seeding.rng(0, "refernce")
