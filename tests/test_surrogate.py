"""Datasets, their recording script and the GP surrogate plant (docs/plants.md).

The surrogate tests use the committed ``data/A`` files (copied to a temporary directory with
their hyperparameter cache, so nothing under ``data/`` is written); the cache tests fit a
small dataset recorded from the simulator in the test.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pmoloc.config.build import Actuator
from pmoloc.config.builders.surrogate import build_gp_surrogate
from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.errors import ConfigError, PlantFault
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.plants import surrogate
from pmoloc.plants.datasets import (
    COLUMNS,
    HEADER,
    ActuatorDataset,
    DatasetBounds,
    DatasetError,
    DatasetWriter,
    load_dataset,
    partial_path,
    save_dataset,
)
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.plants.surrogate import GPSurrogatePlant, cache_path_for
from pmoloc.references import Steps
from pmoloc.types import ANGLE, PRESSURE, Plant

ROOT = Path(__file__).resolve().parents[1]
DATA_A = ROOT / "data" / "A"
ACT_A = Actuator("A", u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0)


def load_script():
    spec = importlib.util.spec_from_file_location(
        "record_dataset", ROOT / "scripts" / "record_dataset.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("record_dataset", module)
    spec.loader.exec_module(module)
    return module


record_dataset = load_script()


def sim_dataset(n: int, seed: int, name: str = "A") -> ActuatorDataset:
    """``n`` samples of the simulator under the recording script's excitation."""
    plant = SoftActuatorSim(ACTUATORS[name], seed=seed)
    u = record_dataset.excitation(n, 0.0, ACTUATORS[name].p_max, np.random.default_rng(seed))
    x = [plant.reset()] + [plant.step(v) for v in u[:-1]]
    x = np.array(x)
    return ActuatorDataset(0.1 * np.arange(n), u, x[:, PRESSURE], x[:, ANGLE])


# ---------------------------------------------------------------- datasets
def test_dataset_round_trip_and_transitions(tmp_path: Path) -> None:
    d = sim_dataset(50, seed=1)
    path = save_dataset(tmp_path / "D.csv", d)
    assert path.read_text().splitlines()[0] == HEADER == ",".join(COLUMNS)
    assert [p.name for p in tmp_path.iterdir()] == ["D.csv"]  # no temporary file left
    back = load_dataset(path, min_rows=50, bounds=DatasetBounds.of(ACT_A))
    assert back.path == path and len(back) == 50 and back.dt == pytest.approx(0.1)
    for a, b in zip(d.columns(), back.columns(), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)
    X, U, Y = back.transitions()
    assert X.shape == (49, 2) and U.shape == (49, 1) and Y.shape == (49, 2)
    np.testing.assert_array_equal(X[:, ANGLE], back.angle[:-1])  # x_k: state at t_k
    np.testing.assert_array_equal(U[:, 0], back.u[:-1])  # u_k: applied from t_k
    np.testing.assert_array_equal(Y[:, PRESSURE], back.pressure[1:])  # x_{k+1}


GOOD = [HEADER, "0.0,0,0.1,0.2", "0.1,50,30.5,12.25", "0.2,50,49.8,30.0"]


def replace_line(k: int, text: str) -> str:
    lines = list(GOOD)
    lines[k] = text
    return "\n".join(lines) + "\n"


MALFORMED = {
    "empty file": ("", 1, "empty file"),
    "bad header": (replace_line(0, "t,u,p,angle"), 1, "header"),
    "short row": (replace_line(2, "0.1,50,30.5"), 3, "expected 4 columns"),
    "long row": (replace_line(2, "0.1,50,30.5,1,2"), 3, "expected 4 columns"),
    "non-numeric": (replace_line(2, "0.1,fifty,30.5,12.25"), 3, "u_kPa: expected a number"),
    "empty cell": (replace_line(3, "0.2,50,,30.0"), 4, "pressure_kPa: expected a number"),
    "nan": (replace_line(3, "0.2,50,49.8,nan"), 4, "angle_deg: expected a finite number"),
    "inf": (replace_line(1, "0.0,inf,0.1,0.2"), 2, "finite"),
    "decreasing time": (replace_line(3, "0.05,50,49.8,30.0"), 4, "time must increase"),
    "repeated time": (replace_line(3, "0.1,50,49.8,30.0"), 4, "time must increase"),
    "blank line": ("\n".join([*GOOD[:2], "", *GOOD[2:]]) + "\n", 3, "blank line"),
    "too few rows": ("\n".join(GOOD) + "\n", 4, "too few rows: expected at least 5"),
    "command out of range": (replace_line(2, "0.1,130,30.5,12.25"), 3, "u_kPa: expected a value"),
    "angle out of range": (replace_line(3, "0.2,50,49.8,3000"), 4, "angle_deg: expected"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_dataset_is_refused_naming_file_and_line(tmp_path: Path, case: str) -> None:
    text, line, fragment = MALFORMED[case]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DatasetError) as info:
        load_dataset(
            path, min_rows=5 if case == "too few rows" else 2, bounds=DatasetBounds.of(ACT_A)
        )
    msg = str(info.value)
    assert str(path) in msg and f"line {line}:" in msg and fragment in msg, msg
    assert info.value.line == line and info.value.path == path


def test_well_formed_variants_are_accepted(tmp_path: Path) -> None:
    """Spaces after commas (as docs/plants.md writes the header), CRLF, a BOM, trailing blank
    lines."""
    path = tmp_path / "ok.csv"
    text = "\r\n".join(line.replace(",", ", ") for line in GOOD) + "\r\n\r\n"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    d = load_dataset(path, min_rows=3)
    np.testing.assert_allclose(d.angle, [0.2, 12.25, 30.0])
    assert load_dataset(path, min_rows=3, bounds=None).u.tolist() == [0.0, 50.0, 50.0]


def test_writer_streams_rows_and_keeps_them_on_a_crash(tmp_path: Path) -> None:
    target = tmp_path / "D1.csv"
    target.write_text("previous complete dataset\n")
    with pytest.raises(RuntimeError), DatasetWriter(target) as w:
        for k in range(7):
            w.append(0.1 * k, 10.0, 1.0, 2.0)
            assert len(partial_path(target).read_text().splitlines()) == k + 2  # flushed
        raise RuntimeError("rig unplugged")
    assert target.read_text() == "previous complete dataset\n"  # never half-overwritten
    assert len(load_dataset(partial_path(target))) == 7
    with DatasetWriter(target) as w:
        for k in range(3):
            w.append(0.1 * k, 10.0, 1.0, 2.0)
        with pytest.raises(DatasetError, match="line 5.*time must increase"):
            w.append(0.1, 10.0, 1.0, 2.0)
        w.commit()
    assert len(load_dataset(target)) == 3 and not partial_path(target).exists()


# ---------------------------------------------------------------- record_dataset.py
def run_recorder(out: Path, *extra: str) -> int:
    args = ["actuator=A", "plant=sim", "--out", str(out), "--samples-d1", "300"]
    return record_dataset.main([*args, "--samples-d2", "30", *extra])


def test_recorder_writes_the_format_covers_the_range_and_is_seeded(tmp_path: Path) -> None:
    assert run_recorder(tmp_path / "a", "--seed", "0") == 0
    d1 = load_dataset(tmp_path / "a" / "D1.csv", min_rows=300, bounds=DatasetBounds.of(ACT_A))
    d2 = load_dataset(tmp_path / "a" / "D2.csv", min_rows=30, bounds=DatasetBounds.of(ACT_A))
    assert (len(d1), len(d2)) == (300, 30)
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["D1.csv", "D2.csv"]
    np.testing.assert_allclose(np.diff(d1.t), 0.1, atol=1e-9)
    assert d1.t[0] == 0.0 and abs(d1.angle[0]) < 2.0  # row 0: at rest after the reset
    assert np.all(d1.u == np.round(d1.u)) and d1.u.min() == 0.0 and d1.u.max() == 120.0
    covered = (min(d1.angle.max(), 130.0) - max(d1.angle.min(), 0.0)) / 130.0
    assert covered >= 0.8, covered
    holds = np.diff(np.flatnonzero(np.diff(d1.u) != 0))
    assert holds.min() >= 1 and holds.max() <= 10 and (holds >= 8).any() and (holds <= 2).any()
    assert not np.array_equal(d1.u[:30], d2.u)  # D2: its own excitation

    assert run_recorder(tmp_path / "b", "--seed", "0") == 0
    assert run_recorder(tmp_path / "c", "--seed", "1") == 0
    for name in ("D1.csv", "D2.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
        assert (tmp_path / "a" / name).read_bytes() != (tmp_path / "c" / name).read_bytes()


def test_recorder_keeps_the_samples_of_an_interrupted_recording(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    class Interrupted:
        def __init__(self, plant: Plant) -> None:
            self.plant, self.name, self.dt, self.n = plant, plant.name, plant.dt, 0

        def reset(self):
            return self.plant.reset()

        def step(self, u):
            self.n += 1
            if self.n > 50:
                raise KeyboardInterrupt
            return self.plant.step(u)

        def close(self):
            self.plant.close()

    real = record_dataset.record
    monkeypatch.setattr(record_dataset, "record", lambda p, c, w: real(Interrupted(p), c, w))
    (tmp_path / "D1.csv").write_text("an older recording\n")
    assert run_recorder(tmp_path) == 130
    assert (tmp_path / "D1.csv").read_text() == "an older recording\n"
    kept = load_dataset(tmp_path / "D1.partial.csv")
    assert len(kept) == 51  # rows 0..50: every state measured before the interrupt


def test_recorder_refuses_a_bad_config(tmp_path: Path, capsys) -> None:
    assert run_recorder(tmp_path, "plant.unit=-1") == 2
    assert "plant.unit" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


# ---------------------------------------------------------------- the surrogate plant
@pytest.fixture(scope="module")
def data_a(tmp_path_factory) -> Path:
    """The committed data/A files and their cache, copied (a stale cache refits in the copy)."""
    out = tmp_path_factory.mktemp("A")
    for name in ("D1.csv", "D2.csv", "D1.gp.json"):
        if (DATA_A / name).exists():
            shutil.copy(DATA_A / name, out / name)
    return out


def surrogate_a(data: Path, **overrides) -> GPSurrogatePlant:
    section = {
        "name": "gp_surrogate",
        "dataset": str(data / "D1.csv"),
        "init_dataset": str(data / "D2.csv"),
        "seed": 0,
        "dt": 0.1,
        "sample": True,
        **overrides,
    }
    return build_gp_surrogate(section, ACT_A)


@pytest.fixture(scope="module")
def plant_a(data_a: Path) -> GPSurrogatePlant:
    return surrogate_a(data_a)


def test_surrogate_is_a_plant_with_initial_data_from_d2(plant_a, data_a) -> None:
    p = plant_a
    assert isinstance(p, Plant) and p.name == "gp_surrogate:A" and p.dt == 0.1
    assert p.u_bounds == (0.0, 120.0)
    d1, d2 = load_dataset(data_a / "D1.csv"), load_dataset(data_a / "D2.csv")
    x0 = p.reset()
    assert x0.shape == (2,) and np.array_equal(x0, d1.states[0])  # rest: D1's first row
    for u in (0.0, 60.0, 120.0, 1e9, -5.0):
        x = p.step(u)
        assert x.shape == (2,) and np.isfinite(x).all()
    with pytest.raises(PlantFault, match="finite"):
        p.step(float("nan"))
    X, U, Y = p.initial_data
    for a, b in zip((X, U, Y), d2.transitions(), strict=True):
        np.testing.assert_array_equal(a, b)
    assert X.shape == (119, 2) and U.shape == (119, 1) and not X.flags.writeable
    assert surrogate_a(data_a, init_dataset=None).initial_data is None
    p.close()
    p.close()  # idempotent


def trajectory(p: GPSurrogatePlant, u: np.ndarray) -> np.ndarray:
    p.reset()
    return np.array([p.step(v) for v in u])


def test_surrogate_is_deterministic_under_its_seed(plant_a, data_a) -> None:
    u = record_dataset.excitation(40, 0.0, 120.0, np.random.default_rng(5))
    a, b = trajectory(plant_a, u), trajectory(plant_a, u)
    np.testing.assert_array_equal(a, b)  # reset re-seeds
    other = trajectory(surrogate_a(data_a, seed=1), u)
    assert not np.array_equal(a, other)
    # clipped to the box: the actuator's range and D1's, widened by 2 % of the actuator's range
    states = load_dataset(data_a / "D1.csv").states
    low, high = np.array([plant_a.x_min, plant_a.u_min]), np.array([plant_a.x_max, plant_a.u_max])
    margin = 0.02 * (high - low)
    low, high = np.minimum(low, states.min(0)) - margin, np.maximum(high, states.max(0)) + margin
    assert np.all(other >= low) and np.all(other <= high)
    mean_plant = surrogate_a(data_a, sample=False)
    m = trajectory(mean_plant, u)
    np.testing.assert_array_equal(m, trajectory(mean_plant, u))
    x = np.vstack([mean_plant.rest_state, m[:-1]])
    np.testing.assert_allclose(m, mean_plant.predict(x, u)[0], atol=1e-9)  # steps = GP mean


def test_one_step_predictions_match_the_simulator_on_held_out_data(plant_a, data_a) -> None:
    """D2 and a fresh simulator run (other excitation, other noise) were never trained on."""
    for d in (load_dataset(data_a / "D2.csv"), sim_dataset(300, seed=11)):
        X, U, Y = d.transitions()
        mean, var = plant_a.predict(X, U)
        rmse = np.sqrt(np.mean((mean - Y) ** 2, axis=0))
        assert rmse[ANGLE] < 2.0 and rmse[PRESSURE] < 1.5, rmse
        z = (mean - Y) / np.sqrt(var)  # calibrated: most errors within 3 predicted sigmas
        assert np.mean(np.abs(z) < 3.0) > 0.9


def test_held_pressures_settle_where_the_simulator_does(data_a) -> None:
    """Free-running (mean) the surrogate for 2 s at a held pressure reaches the sim's angle."""
    mean_plant = surrogate_a(data_a, sample=False)
    sim = SoftActuatorSim(ACTUATORS["A"], seed=0)
    for p in (30.0, 60.0, 90.0, 120.0):
        hold = np.full(20, p)
        sim.reset()
        sim_angle = [sim.step(v) for v in hold][-1][ANGLE]
        gp_angle = trajectory(mean_plant, hold)[-1, ANGLE]
        assert abs(gp_angle - sim_angle) < 5.0, (p, gp_angle, sim_angle)


def test_hyperparameter_cache_is_used_and_invalidated(tmp_path: Path) -> None:
    d1 = tmp_path / "D1.csv"
    save_dataset(d1, sim_dataset(150, seed=2))
    cache = cache_path_for(d1)
    assert cache == tmp_path / "D1.gp.json"
    u = record_dataset.excitation(20, 0.0, 120.0, np.random.default_rng(0))

    surrogate.clear_memory()
    first = surrogate_a(tmp_path, init_dataset=None)
    assert first.model_source == "fit" and cache.exists()
    surrogate.clear_memory()
    second = surrogate_a(tmp_path, init_dataset=None)
    assert second.model_source == "cache" and second.fit_seconds < first.fit_seconds
    np.testing.assert_allclose(trajectory(first, u), trajectory(second, u), atol=1e-8)
    assert surrogate_a(tmp_path, init_dataset=None).model_source == "memory"

    lines = d1.read_text().splitlines()  # edit one measurement: the cache is stale
    t, cmd, p, a = lines[40].split(",")
    lines[40] = ",".join([t, cmd, p, f"{float(a) + 1.0:.4f}"])
    d1.write_text("\n".join(lines) + "\n")
    surrogate.clear_memory()
    assert surrogate_a(tmp_path, init_dataset=None).model_source == "fit"
    surrogate.clear_memory()
    assert surrogate_a(tmp_path, init_dataset=None).model_source == "cache"
    cache.write_text("{not json")
    surrogate.clear_memory()
    assert surrogate_a(tmp_path, init_dataset=None).model_source == "fit"
    surrogate.clear_memory()
    assert surrogate_a(tmp_path, init_dataset=None, cache=False).model_source == "fit"


@pytest.mark.parametrize(
    ("overrides", "key", "fragment"),
    [
        ({"dataset": "data/nowhere/D1.csv"}, "plant.dataset", "record it with"),
        ({"bogus": 1}, "plant.bogus", "unknown key"),
        ({"sample": "yes"}, "plant.sample", "true or false"),
        ({"seed": -1}, "plant.seed", ">= 0"),
        ({"dt": 0.05}, "plant.dt", "sampled every 0.1 s"),
        ({"dataset": None}, "plant.dataset", "missing value"),
    ],
)
def test_builder_errors_name_the_key(data_a, overrides, key, fragment) -> None:
    with pytest.raises(ConfigError) as info:
        surrogate_a(data_a, **overrides)
    assert info.value.key == key and fragment in str(info.value), str(info.value)


def test_builder_refuses_a_short_or_malformed_dataset(tmp_path: Path, data_a: Path) -> None:
    lines = (data_a / "D1.csv").read_text().splitlines()
    (tmp_path / "D1.csv").write_text("\n".join(lines[:80]) + "\n")
    with pytest.raises(ConfigError, match=r"plant.dataset.*D1.csv, line 80: too few rows"):
        surrogate_a(tmp_path, init_dataset=None)
    lines[500] = lines[500].replace(",", ";", 1)
    (tmp_path / "D1.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"D1.csv, line 501: expected 4 columns"):
        surrogate_a(tmp_path, init_dataset=None)


def test_config_composes_and_paths_resolve_against_the_project_root(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["plant=gp_surrogate", "seed=3"])
    c = OmegaConf.to_container(cfg, resolve=True)
    assert c["plant"] == {
        "_target_": "pmoloc.config.builders.surrogate.build_gp_surrogate",
        "name": "gp_surrogate",
        "dataset": "data/A/D1.csv",
        "init_dataset": "data/A/D2.csv",
        "seed": 3,
        "dt": 0.1,
        "sample": True,
        "cache": True,
    }
    if not (DATA_A / "D1.gp.json").exists():
        pytest.skip("data/A/D1.gp.json missing: building would fit the true model (~1 min)")
    monkeypatch.chdir(tmp_path)  # not the project root
    plant = build_gp_surrogate(c["plant"], Actuator.from_config(c["actuator"]))
    assert plant.dataset_path == DATA_A / "D1.csv" and plant.seed == 3
    assert plant.init_dataset_path == DATA_A / "D2.csv"


# ---------------------------------------------------------------- closed loop
def test_pmoloc_tracks_steps_on_the_surrogate(plant_a) -> None:
    """PMOLOC on the surrogate of A (120 random initial actions, or D2 once the loop uses
    ``plant.initial_data``): it finishes and tracks the later steps within a few degrees.
    Measured on plant seeds 0-3, both kinds of initial data: mean error 2.5-4.7°, last three
    steps 1.6-2.3°, their relative errors <= 3.5 %."""
    cfg = PmolocConfig(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0, num_candidates=120)
    segments = Steps([40.0, 90.0, 60.0, 110.0] * 2, 3.0).segments(0.1)
    res = run_closed_loop(
        plant_a, PmolocController(cfg), segments, LoopConfig(num_init_samples=120, seed=0)
    )
    assert res.status == "FINISHED", res.reason
    errors = np.array([r.tracking_error for r in res.iterations])
    relative = np.array([r.relative_error for r in res.iterations])
    assert len(errors) == 8 and res.metrics.mean_tracking_error < 7.0, errors
    assert errors[-3:].mean() < 4.0 and relative[-3:].max() < 0.06, errors
