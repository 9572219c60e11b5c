import os

import pytest
from hypothesis import HealthCheck, settings

from vk.config import PlatformConfig
from vk.model.hexarotor import hexarotor_model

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


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory, ray_session):
    """A real VBOC dataset small enough to solve in seconds (short horizon, no JIT): 240 labelled problems."""
    from vk.config import VbocDatasetConfig
    from vk.service.generate import generate

    cfg = VbocDatasetConfig.model_validate(
        {
            "name": "small",
            "seed": 3,
            "problems": 240,
            "shard_size": 60,
            "root": str(tmp_path_factory.mktemp("datasets")),
            "workers": 2,
            "ocp": {"horizon": 8, "dt": 0.04, "substeps": 2, "jit": False},
        }
    )
    manifest = generate(cfg, progress=lambda _: None)
    return manifest["path"]
