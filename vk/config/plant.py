"""The simulated vehicle (``experiments/plant/``): integration step and model mismatch
(mass, inertia and rotor coefficients scaled against the platform the controller knows),
input noise, input delay and a constant wind force.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from vk.config.base import Frozen, PosReal, Real
from vk.config.platform import PlatformConfig

__all__ = ["MISMATCH_FIELDS", "MODEL_FIELDS", "PlantConfig"]


class PlantConfig(Frozen):
    """The simulated vehicle: RK4 at ``dt`` with the input held over each control sample.

    Model mismatch scales the true mass, inertia and rotor coefficients (thrust and drag
    torque together) against the platform the controller knows; ``input_noise`` adds Gaussian
    noise of that standard deviation (fraction of u_max) to every applied input, clipped to the
    admissible range, drawn from ``seed``.
    ``input_delay``: samples (0, 1 or 2) between a command and its effect: the input applied during
    sample k is the one commanded at sample k - ``input_delay``; during the first ``input_delay``
    samples of an episode (nothing commanded yet that long ago) the first command is applied.
    ``wind_x``, ``wind_y``, ``wind_z``: a constant external force on the vehicle (N, world frame).
    Only the simulated vehicle sees the delay and the wind; the controller's model does not.
    Defaults: the nominal plant.
    """

    name: str = "nominal"
    dt: Annotated[float, Field(strict=True, gt=0, le=0.1)] = 1e-4
    mass_scale: PosReal = 1.0
    inertia_scale: PosReal = 1.0
    thrust_scale: PosReal = 1.0
    input_noise: Annotated[float, Field(strict=True, ge=0, le=1)] = 0.0
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    input_delay: Annotated[int, Field(strict=True, ge=0, le=2)] = 0
    wind_x: Real = 0.0
    wind_y: Real = 0.0
    wind_z: Real = 0.0

    @property
    def wind(self) -> tuple[float, float, float]:
        """The constant wind force (N, world frame)."""
        return (self.wind_x, self.wind_y, self.wind_z)

    def true_platform(self, platform: PlatformConfig) -> PlatformConfig:
        """The true vehicle's parameters: ``platform`` scaled by this plant's mass, inertia and rotor factors
        (thrust and drag torque coefficients together); ``platform`` itself when none differs from 1."""
        if all(getattr(self, f) == 1.0 for f in MODEL_FIELDS):
            return platform
        return platform.model_copy(
            update={
                "mass": platform.mass * self.mass_scale,
                "inertia": tuple(j * self.inertia_scale for j in platform.inertia),
                "thrust_coefficient": platform.thrust_coefficient * self.thrust_scale,
                "torque_coefficient": platform.torque_coefficient * self.thrust_scale,
            }
        )


#: The plant's factors on the model's own parameters (:meth:`PlantConfig.true_platform`; a VBOC model has them).
MODEL_FIELDS = ("mass_scale", "inertia_scale", "thrust_scale")

#: The fields that make a plant differ from the nominal vehicle (the axes of a mismatch sweep).
MISMATCH_FIELDS = (*MODEL_FIELDS, "input_delay", "wind_x", "wind_y", "wind_z", "input_noise")
