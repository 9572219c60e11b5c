"""The kernel for an uncertain model: VBOC labels at the vertices of the plant's parameter box."""

from __future__ import annotations

import numpy as np
import pytest

from vk.config import PlantConfig, load_plant, load_vboc
from vk.viability.uncertain import label_ratios, model_vertices, uncertain_alpha, vertex_name


def test_vertices_span_the_mismatched_factors_only():
    v = model_vertices(load_plant("mismatch"))  # mass, inertia and thrust differ; noise is not a model parameter
    assert len(v) == 7
    names = {p.name for p in v}
    assert "mass_scale=1.1+inertia_scale=1.15+thrust_scale=0.95" in names and "mass_scale=1.1" in names
    assert all(p.input_noise == 0 for p in v)
    assert [p.name for p in model_vertices(PlantConfig(mass_scale=1.2))] == ["mass_scale=1.2"]
    assert model_vertices(PlantConfig()) == []
    assert vertex_name({}) == "nominal"


def test_uncertain_alpha_makes_the_scaled_kernel_a_certificate_on_the_samples():
    kappa = np.array([0.9, 0.85, np.nan, 0.95])
    a = uncertain_alpha(kappa, 0.05)
    assert a == pytest.approx(1 - 0.95 * 0.85)
    assert uncertain_alpha(kappa, 0.05, 0.5) == pytest.approx(1 - 0.95 * 0.9)
    assert uncertain_alpha(np.array([1.2]), 0.05) == pytest.approx(0.05)  # never below the nominal margin
    with pytest.raises(ValueError, match="NaN everywhere"):
        uncertain_alpha(np.array([np.nan]), 0.05)


def test_a_heavier_weaker_vehicle_has_smaller_labels():
    cfg = load_vboc("quick")
    ocp = cfg.ocp.model_copy(update={"jit": False})  # one compile per vertex model is minutes on a fresh machine
    df = label_ratios(cfg.platform, ocp, cfg.sampling, PlantConfig(mass_scale=1.1, thrust_scale=0.95), 3, seed=3)
    assert len(df) == 3 and {"gamma_nominal", "gamma_mass_scale=1.1+thrust_scale=0.95", "kappa", "worst"} <= set(df)
    k = df["kappa"].dropna()
    assert len(k) >= 2 and np.all(k < 1.0) and np.all(k > 0.5)
    # kappa is the smallest vertex label over the nominal one, and names that vertex: not always the one with
    # both changes (a heavier vehicle can have the larger label where the twist is mostly angular)
    g = df[[c for c in df if c.startswith("gamma_") and c != "gamma_nominal"]]
    np.testing.assert_allclose(df["kappa"], g.min(axis=1) / df["gamma_nominal"])
    assert list(df["worst"]) == [c.removeprefix("gamma_") for c in g.idxmin(axis=1)]
    with pytest.raises(ValueError, match="no model mismatch"):
        label_ratios(cfg.platform, ocp, cfg.sampling, PlantConfig(input_noise=0.01), 1)
