"""The kernel for an uncertain model: VBOC labels that hold for a set of model parameters.

The nominal kernel phi approximates gamma*(eta, d, b), the largest viable twist norm of the *nominal*
vehicle (paper Sec. III).  A vehicle whose mass, inertia and rotor coefficients lie anywhere in the box
spanned by a plant's mismatch factors (:class:`vk.config.PlantConfig`: e.g. mass in [1, 1.1] x nominal)
brakes less well; its certificate is gamma_u(z) = min over the parameter set of gamma*(z; theta).
:func:`label_ratios` solves the VBOC problem for the nominal model and for every vertex of that box on
sampled problems, and returns kappa(z) = gamma_u(z) / gamma*(z).  The terminal constraint
(1 - alpha_u) phi(z) >= ||nu|| then certifies the uncertain set wherever
(1 - alpha_u) phi <= gamma_u, i.e. for a nominal kernel calibrated at alpha (over-estimating rarely at
(1 - alpha) phi <= gamma*), wherever (1 - alpha_u) <= (1 - alpha) kappa: :func:`uncertain_alpha`.

The vertices stand for the set: gamma* falls with mass and inertia and rises with the rotor coefficient
over these ranges, which :func:`label_ratios` reports per vertex so it can be checked (``worst``).
Input delay, noise and wind are not parameters of the VBOC model: the tube (:class:`vk.config.TubeConfig`)
covers them.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable

import numpy as np
import pandas as pd

from vk.config import PlantConfig, PlatformConfig, VbocOcpConfig, VbocSamplingConfig
from vk.config.plant import MODEL_FIELDS
from vk.viability.vboc import VbocSolver, roll_pitch_range, sample_problem

__all__ = ["MODEL_FIELDS", "label_ratios", "model_vertices", "uncertain_alpha", "vertex_name"]


def model_vertices(plant: PlantConfig) -> list[PlantConfig]:
    """The vertices of the parameter box between the nominal model and ``plant``: every combination of each
    mismatched factor at 1 or at the plant's value (2^k plants for k factors that differ from 1), the
    nominal one (all at 1) left out.  Noise, delay and wind are dropped (the VBOC model has none)."""
    axes = [(f, getattr(plant, f)) for f in MODEL_FIELDS if getattr(plant, f) != 1.0]
    out = []
    for corner in itertools.product((False, True), repeat=len(axes)):
        if not any(corner):
            continue
        update = {f: (v if on else 1.0) for (f, v), on in zip(axes, corner, strict=True)}
        out.append(PlantConfig(name=vertex_name(update), **update))
    return out


def vertex_name(update: dict) -> str:
    """``mass_scale=1.1+thrust_scale=0.95``: the factors a vertex changes (``nominal`` for none)."""
    parts = [f"{f}={update[f]:g}" for f in MODEL_FIELDS if update.get(f, 1.0) != 1.0]
    return "+".join(parts) or "nominal"


def label_ratios(
    platform: PlatformConfig,
    ocp: VbocOcpConfig,
    sampling: VbocSamplingConfig,
    plant: PlantConfig,
    problems: int,
    seed: int = 0,
    progress: Callable[[int, int, float], None] | None = None,
) -> pd.DataFrame:
    """One row per sampled VBOC problem (paper Sec. III's distribution, ``default_rng([seed, i])``): the 15
    kernel inputs, ``gamma_nominal``, ``gamma_<vertex>`` for every vertex of :func:`model_vertices`, and
    ``kappa`` = min over the vertices / nominal, ``worst`` (the vertex that gave it).  A problem that a solver
    did not label has NaN there (kappa NaN).  ``progress(done, total, seconds)`` after every problem."""
    vertices = model_vertices(plant)
    if not vertices:
        raise ValueError(f"plant {plant.name!r} has no model mismatch ({', '.join(MODEL_FIELDS)} all 1)")
    nominal = VbocSolver(platform, ocp)
    solvers = [(v.name, VbocSolver(v.true_platform(platform), ocp)) for v in vertices]
    rp = roll_pitch_range(platform, sampling)
    rows, t0 = [], time.perf_counter()
    for i in range(problems):
        pr = sample_problem(np.random.default_rng([seed, i]), sampling, platform.safety_radius, rp)
        g0 = nominal.solve(pr, key=(seed, i)).gamma
        row = {"problem": i, **{f"z_{j}": float(v) for j, v in enumerate(pr.vector)}, "gamma_nominal": g0}
        for name, solver in solvers:
            row[f"gamma_{name}"] = solver.solve(pr, key=(seed, i)).gamma
        g = np.array([row[f"gamma_{n}"] for n, _ in solvers])
        if np.all(np.isfinite(g)) and np.isfinite(g0) and g0 > 0:
            j = int(np.argmin(g))
            row["kappa"], row["worst"] = float(g[j] / g0), solvers[j][0]
        else:
            row["kappa"], row["worst"] = float("nan"), ""
        rows.append(row)
        if progress is not None:
            progress(i + 1, problems, time.perf_counter() - t0)
    return pd.DataFrame(rows)


def uncertain_alpha(kappa: np.ndarray, alpha: float, quantile: float = 0.0) -> float:
    """The margin alpha_u with (1 - alpha_u) = (1 - alpha) x the ``quantile`` of kappa (0: its minimum): the
    nominal kernel, calibrated at ``alpha``, made a certificate for the uncertain set on the measured
    problems (all of them at quantile 0).  NaNs are left out; none left raises ValueError."""
    k = np.asarray(kappa, dtype=float)
    k = k[np.isfinite(k)]
    if not k.size:
        raise ValueError("no labelled problem: kappa is NaN everywhere")
    if not 0.0 <= quantile < 1.0:
        raise ValueError(f"quantile must be in [0, 1), got {quantile}")
    q = float(np.quantile(k, quantile)) if quantile > 0 else float(k.min())
    return float(1.0 - (1.0 - alpha) * min(q, 1.0))
