"""The plant's mismatch axes: input delay, a constant wind force, inline plant specs, and a nominal
plant that flies bit for bit as the plant without mismatch axes."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from vk.config import ConfigError, PlantConfig, PlatformConfig, load, load_plant
from vk.model.dynamics import RigidBodyModel
from vk.model.equilibria import hover_input
from vk.model.hexarotor import hexarotor_model
from vk.simulation.plant import Plant, WindyModel

TS = 0.02
X0 = np.r_[0.1, -0.2, 1.0, 0.05, -0.03, 0.2, np.zeros(6)]

# The plant's pinned trajectories for one short input sequence without input delay or wind (same platform, X0,
# TS and inputs), which the mismatch axes must leave bit for bit: sha256 of the states after each step (5, 12)
# and of the substep paths (5, 201, 3), and the last state as float hex.
REFERENCE = {
    "U": "22eade59376cab1677070d4ca3c36d6d042d9cfddf8d2e3a73f9b9bc2b3b17be",
    "nominal_x": "eff5e78229d30452dd393adbeff774f63fbc47430158fd5494bbad730a410064",
    "nominal_path": "7f967043f65e65720b25a3838a9be802e5720d0e603e27914da77a8620f26b2b",
    "mismatch_x": "afba3bd6b316373548648e9445732980f2af56d0ed63f988b5b6022381376a7b",
    "mismatch_path": "032097f230b69b9dbef65320f1a80162ad724992e111eb400271f4b73d9d7264",
}
NOMINAL_LAST = [
    "0x1.950d39b43a41cp-4", "-0x1.a631dd1e3e7b6p-3", "0x1.05f816f08f1afp+0", "0x1.3354f488dc5f1p-4",
    "-0x1.2d1a85817615fp-5", "0x1.8d9f9ea4ee892p-3", "-0x1.903d403dfc374p-7", "-0x1.e5ee28222acc9p-4",
    "0x1.ca5b1f28e93f3p-2", "0x1.308ad9b134ad3p-2", "0x1.515ea6064d9a0p-3", "-0x1.ef87e04b163f9p-4",
]  # fmt: skip
#: the mismatch preset's values (written out: the test does not depend on the preset file)
MISMATCH = PlantConfig(name="mismatch", mass_scale=1.10, inertia_scale=1.15, thrust_scale=0.95, input_noise=0.01)


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _inputs(platform: PlatformConfig) -> np.ndarray:
    return np.random.default_rng(7).uniform(0.3, 0.7, (5, 6)) * hexarotor_model(platform).u_max


def _fly(plant: Plant, inputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xs, paths, applied = [], [], []
    for u in inputs:
        xs.append(plant.step(u))
        paths.append(plant.path.copy())
        applied.append(plant.u_applied.copy())
    return np.array(xs), np.array(paths), np.array(applied)


@pytest.mark.parametrize("name", ["nominal", "mismatch"])
def test_a_plant_without_delay_or_wind_flies_bit_for_bit_as_recorded(platform, name):
    U = _inputs(platform)
    assert _digest(U) == REFERENCE["U"]
    cfg = PlantConfig() if name == "nominal" else MISMATCH
    xs, paths, _ = _fly(Plant(platform, cfg, TS, X0), U)
    assert _digest(xs) == REFERENCE[f"{name}_x"]
    assert _digest(paths) == REFERENCE[f"{name}_path"]
    if name == "nominal":
        assert [float(v).hex() for v in xs[-1]] == NOMINAL_LAST
    # explicit zeros are the nominal plant too (same integrator)
    again, _, _ = _fly(Plant(platform, cfg.model_copy(update={"input_delay": 0, "wind_x": 0.0}), TS, X0), U)
    np.testing.assert_array_equal(again, xs)


def test_the_yaml_presets_load_with_the_nominal_delay_and_wind():
    for name in ("nominal", "mismatch"):
        cfg = load_plant(name)
        assert cfg.input_delay == 0 and cfg.wind == (0.0, 0.0, 0.0)
    assert PlantConfig() == load_plant("nominal").model_copy(update={"name": "nominal"})


@pytest.mark.parametrize("k", [1, 2])
def test_an_input_delay_shifts_the_inputs_by_exactly_k_samples(platform, k):
    rng = np.random.default_rng(3)
    U = rng.uniform(0.3, 0.7, (8, 6)) * platform.u_max
    delayed = Plant(platform, PlantConfig(input_delay=k), TS, X0)
    xs, paths, applied = _fly(delayed, U)
    # the same as the undelayed plant flying the first command k times, then the commands k samples late
    shifted = np.vstack([np.repeat(U[:1], k, axis=0), U[:-k]])
    ref_xs, ref_paths, ref_applied = _fly(Plant(platform, PlantConfig(), TS, X0), shifted)
    np.testing.assert_array_equal(applied, shifted)
    np.testing.assert_array_equal(applied, ref_applied)
    np.testing.assert_array_equal(xs, ref_xs)
    np.testing.assert_array_equal(paths, ref_paths)
    # a reset empties the delay line: the episode starts again with its own first command
    delayed.reset(X0)
    _, _, again_applied = _fly(delayed, U[::-1])
    np.testing.assert_array_equal(again_applied[:k], np.repeat(U[-1:], k, axis=0))
    np.testing.assert_array_equal(again_applied[k:], U[::-1][:-k])


def test_noise_falls_on_the_delayed_input_and_keeps_its_stream(platform):
    U = _inputs(platform)
    noisy = _fly(Plant(platform, PlantConfig(input_noise=0.02, seed=5, input_delay=1), TS, X0), U)[2]
    clean = _fly(Plant(platform, PlantConfig(input_delay=1), TS, X0), U)[2]
    rng = np.random.default_rng(5)
    expected = np.clip(clean + rng.normal(0.0, 0.02 * platform.u_max, clean.shape), 0.0, platform.u_max)
    np.testing.assert_array_equal(noisy, expected)


@pytest.mark.parametrize("wind", [(2.0, 0.0, 0.0), (0.0, -1.5, 0.0), (1.0, 0.5, -3.0)])
def test_wind_accelerates_a_hovering_vehicle_by_f_over_m(platform, wind):
    cfg = PlantConfig(wind_x=wind[0], wind_y=wind[1], wind_z=wind[2])
    plant = Plant(platform, cfg, TS, np.zeros(12))
    u = hover_input(hexarotor_model(platform))
    steps = 10
    for _ in range(steps):
        plant.step(u)
    t = steps * TS
    a = np.asarray(wind) / platform.mass
    np.testing.assert_allclose(plant.x[6:9], a * t, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(plant.x[:3], 0.5 * a * t**2, rtol=1e-9, atol=1e-12)
    assert np.abs(plant.x[3:6]).max() < 1e-12 and np.abs(plant.x[9:12]).max() < 1e-12  # no torque: level


def test_wind_scales_with_the_true_mass_and_stays_out_of_the_controllers_model(platform):
    plant = Plant(platform, PlantConfig(wind_x=2.0, mass_scale=1.25), TS, np.zeros(12))
    assert isinstance(plant.model, WindyModel) and plant.model.mass == pytest.approx(platform.mass * 1.25)
    x, u = np.zeros(12), hover_input(hexarotor_model(platform))
    windless = Plant(platform, PlantConfig(mass_scale=1.25), TS, np.zeros(12)).model
    assert type(windless) is RigidBodyModel
    np.testing.assert_allclose(plant.model.f(x, u) - windless.f(x, u), np.r_[0, 0, 0, 0, 0, 0, 2.0 / plant.model.mass,
                                                                             0, 0, 0, 0, 0])  # fmt: skip
    casadi_f = np.asarray(plant.model.casadi_function()(x, u)).ravel()
    np.testing.assert_allclose(casadi_f, plant.model.f(x, u), atol=1e-12)
    # the controller's model of the platform has no wind term
    model = hexarotor_model(platform)
    assert type(model) is RigidBodyModel and not hasattr(model, "wind")


@pytest.mark.parametrize(
    ("spec", "fields"),
    [
        ("mismatch+input_delay=1", {"mass_scale": 1.1, "input_noise": 0.01, "input_delay": 1}),
        ("nominal+wind_x=2", {"wind_x": 2.0, "mass_scale": 1.0}),
        ("wind_x=2", {"wind_x": 2.0, "input_delay": 0}),
        ("mass_scale=1.2+input_noise=0.05+wind_z=-1e-1", {"mass_scale": 1.2, "input_noise": 0.05, "wind_z": -0.1}),
        ("input_delay=2", {"input_delay": 2}),
    ],
)
def test_inline_plant_specs_parse_and_are_named_by_the_spec(spec, fields):
    cfg = load_plant(spec)
    assert cfg.name == spec
    for field, value in fields.items():
        assert getattr(cfg, field) == value, field
    assert load("plant", spec) == cfg
    assert isinstance(cfg.input_delay, int) and isinstance(cfg.wind_x, float)


def test_an_inline_spec_can_start_from_a_yaml_file(tmp_path):
    path = tmp_path / "heavy.yaml"
    path.write_text("name: heavy\nmass_scale: 1.3\n")
    cfg = load_plant(f"{path}+input_delay=1")
    assert cfg.mass_scale == 1.3 and cfg.input_delay == 1 and cfg.name == f"{path}+input_delay=1"
    assert load_plant(str(path)).name == "heavy"  # the file itself still loads as a file


@pytest.mark.parametrize(
    ("spec", "field", "reason"),
    [
        ("nominal+mass=1.2", "mass", "unknown field"),
        ("wind_q=1", "wind_q", "unknown field"),
        ("wind_x=strong", "wind_x", "not a number"),
        ("input_delay=1.5", "input_delay", "not an integer"),
        ("input_delay=3", "input_delay", "less than or equal to 2"),
        ("input_delay=-1", "input_delay", "greater than or equal to 0"),
        ("mass_scale=0", "mass_scale", "greater than 0"),
        ("input_noise=2", "input_noise", "less than or equal to 1"),
        ("wind_x=inf", "wind_x", "not a finite number"),
        ("wind_x=nan", "wind_x", "not a finite number"),
        ("wind_x=1+wind_x=2", "wind_x", "given twice"),
        ("nominal+wind_x", "wind_x", "expected <field>=<value>"),
        ("name=x", "name", "named by its spec"),
        ("nosuch+wind_x=1", "base", "no plant preset or file named 'nosuch'"),
    ],
)
def test_a_bad_inline_spec_names_the_field_and_the_reason(spec, field, reason):
    with pytest.raises(ConfigError) as err:
        load_plant(spec)
    assert err.value.source == spec
    paths = [p for p, _ in err.value.errors]
    assert field in paths, err.value
    assert reason in dict(err.value.errors)[field], err.value


def test_bad_delay_and_wind_values_are_refused_in_yaml(tmp_path):
    for text, field in [("input_delay: 3\n", "input_delay"), ("input_delay: 1.0\n", "input_delay"),
                        ("wind_y: .nan\n", "wind_y"), ("wind_z: x\n", "wind_z")]:  # fmt: skip
        path = tmp_path / "p.yaml"
        path.write_text(text)
        with pytest.raises(ConfigError) as err:
            load_plant(str(path))
        assert [p for p, _ in err.value.errors] == [field]
