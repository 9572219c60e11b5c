"""The service layer: orchestrates the domain on Ray and tracks it in MLflow.

Ray: :mod:`.pool` (the actor pool that survives lost workers, connecting to Ray), :mod:`.generate`
(VBOC datasets), :mod:`.sweeps` (training sweeps), :mod:`.evaluate` (closed-loop evaluations).
MLflow and files: :mod:`.models` (kernel references, the registry), :mod:`.datasets` (shards,
manifests), :mod:`.flight` (one flight and its results), reports and plots (:mod:`.eval_report`,
:mod:`.flight_plots`, :mod:`.kernel_plots`, :mod:`.plotting`), :mod:`.reach` (fail-fast checks).
"""
