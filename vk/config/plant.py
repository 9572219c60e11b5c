"""The simulated vehicle (``experiments/plant/``): integration step and model mismatch
(mass, inertia and rotor coefficients scaled against the platform the controller knows),
input noise.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from vk.config.base import Frozen, PosReal

__all__ = ["PlantConfig"]


class PlantConfig(Frozen):
    """The simulated vehicle: RK4 at ``dt`` with the input held over each control sample.

    Model mismatch scales the true mass, inertia and rotor coefficients (thrust and drag
    torque together) against the platform the controller knows; ``input_noise`` adds Gaussian
    noise of that standard deviation (fraction of u_max) to every applied input, clipped to the
    admissible range, drawn from ``seed``.  Defaults: the nominal plant.
    """

    name: str = "nominal"
    dt: Annotated[float, Field(strict=True, gt=0, le=0.1)] = 1e-4
    mass_scale: PosReal = 1.0
    inertia_scale: PosReal = 1.0
    thrust_scale: PosReal = 1.0
    input_noise: Annotated[float, Field(strict=True, ge=0, le=1)] = 0.0
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
