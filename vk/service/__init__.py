"""The service layer: orchestrates the domain on Ray and tracks it in MLflow.

- Ray: :mod:`.pool` (the actor pool that survives lost workers), :mod:`.generate` (VBOC datasets),
  :mod:`.sweeps` (training sweeps), :mod:`.falsesafe` and :mod:`.uncertain` (kernel checks).
- One flight: :mod:`.controller` (the controller every caller builds), :mod:`.flight` (fly, write the
  results), :mod:`.flight_plots`, :mod:`.scene`, :mod:`.slice`.
- Evaluations: :mod:`.evaluate` (the entry point), :mod:`.cells` (cells and what identifies their
  results), :mod:`.episodes` and :mod:`.eval_worker` (flying episodes, the Ray actor),
  :mod:`.results_store` (the resumable folder), :mod:`.eval_oracle`, :mod:`.eval_tracking` (MLflow),
  :mod:`.eval_tables`, :mod:`.eval_plots`, :mod:`.eval_report` and :mod:`.report_render` (the report),
  :mod:`.claims` and :mod:`.robustness` (study sections), :mod:`.pipeline` (dataset -> sweep -> evaluation).
- Kernels and files: :mod:`.models` (kernel references, the registry), :mod:`.datasets` (shards,
  manifests), :mod:`.predict`, :mod:`.kernel_plots`, :mod:`.plotting`, :mod:`.provenance`,
  :mod:`.docs_results` (the docs site's results pages).
- Before any work: :mod:`.outputs` (outputs never clobbered, address forms), :mod:`.reach` (services answer).
- Speed: :mod:`.bench` (``vk bench``), :mod:`.peer` (the acados peer), :mod:`.setup` (optional accelerators).
"""
