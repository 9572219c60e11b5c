"""The Ray actor of an evaluation: one per worker process, its :class:`~vk.service.episodes.EpisodeRunner`
built once (the kernel from its files, the controllers on first use), flying the episodes it is sent."""

from __future__ import annotations

import tempfile
from pathlib import Path

from vk.config import EvalConfig
from vk.geometry.layouts import Layout
from vk.service.episodes import EpisodeRunner
from vk.service.results_store import parquet_bytes

__all__ = ["episode_worker"]


def episode_worker():
    """The actor class (Ray imported only here, on first use)."""
    import ray

    @ray.remote(num_cpus=1)
    class EpisodeWorker:
        def __init__(self, cfg_json: str, kernel_files: dict[str, bytes] | None, faults: tuple[str, ...] = ()):
            from vk.viability.kernel import Kernel

            cfg = EvalConfig.model_validate_json(cfg_json)
            kernel = None
            if kernel_files:
                folder = Path(tempfile.mkdtemp(prefix="vk-kernel-"))
                for name, data in kernel_files.items():
                    (folder / name).write_bytes(data)
                kernel = Kernel.load(folder)
            self.runner = EpisodeRunner(cfg, kernel, faults)

        def describe(self) -> dict:
            return {"node": ray.get_runtime_context().get_node_id()}

        def run(self, layout_json: str, variant_name: str, seed: int) -> tuple[dict, bytes]:
            layout = Layout.model_validate_json(layout_json)
            variant = self.runner.cell(variant_name)
            row, df = self.runner.run(layout, variant, seed)
            return row, parquet_bytes(df)

    return EpisodeWorker
