import os

import pytest
from hypothesis import HealthCheck, settings

from vk.config import PlatformConfig
from vk.platforms.hexarotor import hexarotor_model

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")

settings.register_profile("vk", deadline=None, suppress_health_check=[HealthCheck.too_slow], print_blob=True)
settings.register_profile("ci", parent=settings.get_profile("vk"), derandomize=True, max_examples=300)
settings.load_profile("ci" if os.environ.get("CI") else "vk")


@pytest.fixture(scope="session")
def platform() -> PlatformConfig:
    return PlatformConfig()


@pytest.fixture(scope="session")
def model(platform):
    return hexarotor_model(platform)


@pytest.fixture(scope="session")
def ray_session():
    """One local Ray for the whole test session (starting Ray costs ~5 s)."""
    import ray

    if not ray.is_initialized():
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()
