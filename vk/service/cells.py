"""An evaluation's cells and what identifies its results: cell expansion, each cell's MPC config, the config
content and its hash (the evaluation folder's name).

A cell is a variant at one point of the study axes (``horizons``, ``sensing_ranges``, ``speeds``,
``obstacle_speeds``, ``plants``), named ``<variant>@N<N>@R<R>@v<v>@o<speed>@P<plant>`` (each suffix only with its
axis).
"""

from __future__ import annotations

from pathlib import Path

from vk.config import EvalConfig, MpcConfig, VariantSpec, load_mpc
from vk.config.eval import plant_label
from vk.config.override import override
from vk.geometry.layouts import Layout

__all__ = ["cell_mpc_config", "config_content", "episode_id", "eval_cells", "eval_dir", "eval_hash", "stored_content"]


def episode_id(layout: Layout, variant_name: str) -> str:
    return f"{layout.name}__{variant_name}"


def eval_cells(cfg: EvalConfig) -> list[tuple[VariantSpec, int | None]]:
    """The evaluation's cells: (variant, horizon N or None), horizon-major, then sensing range, speed, obstacle
    speed, plant, variant.

    Without ``horizons`` and ``sensing_ranges``: the variants as given, N None (each at its MPC config's N).
    With ``horizons``: every variant at every N, as a copy of the variant named ``<variant>@N<N>``; with
    ``sensing_ranges``: every variant (at every N) at every range R, as a copy with ``sensing: {range: R}``
    named ``...@R<R>``; with ``speeds``: at every cruise speed v, as a copy with ``speed: v`` named ``...@v<v>``;
    with ``obstacle_speeds``: at every obstacle speed o, as a copy with ``obstacle_speed: o`` named ``...@o<o>``;
    with ``plants``: at every plant P, as a copy with ``plant: P`` named ``...@P<P>`` (the last suffix;
    :func:`vk.config.eval.plant_label`: a YAML path's ``/`` as ``_``)
    (e.g. ``kernel@N25@R1.5@v4@Pmismatch``: the name of its episodes' ``variant`` column, episode ids and
    summary entries).
    """
    cells = []
    for n in cfg.horizons or (None,):
        for r in cfg.sensing_ranges or (None,):
            for s in cfg.speeds or (None,):
                for o in cfg.obstacle_speeds or (None,):
                    for plant in cfg.plants or (None,):
                        for v in cfg.variants:
                            cells.append((_cell(v, n, r, s, plant, o), n))
    return cells


def _cell(
    v: VariantSpec, n: int | None, r: float | None, s: float | None, plant: str | None, o: float | None = None
) -> VariantSpec:
    """The variant ``v`` at horizon ``n``, sensing range ``r``, speed ``s``, plant ``plant`` and obstacle speed ``o``
    (None: its own)."""
    if n is None and r is None and s is None and plant is None and o is None:
        return v
    changes: dict = {}
    if r is not None:
        changes["sensing"] = {"range": r}
    if s is not None:
        changes["speed"] = float(s)
    if o is not None:
        changes["obstacle_speed"] = float(o)
    if plant is not None:
        changes["plant"] = plant
    name = v.name + (f"@N{n}" if n is not None else "") + (f"@R{r:g}" if r else "")
    name += (f"@v{s:g}" if s is not None else "") + (f"@o{o:g}" if o is not None else "")
    name += f"@P{plant_label(plant)}" if plant else ""
    # a cell's name joins the axes with "@", which a variant's own name may not hold: set, not validated
    return override(v, changes).model_copy(update={"name": name})


def cell_mpc_config(cfg: EvalConfig, variant: VariantSpec, horizon: int | None) -> MpcConfig:
    """The MPC config of a cell: the variant's preset (or the evaluation's) with its terminal kind, guidance,
    the cell's horizon N (None: the preset's), cruise speed, position weight, input delay and abort settings."""
    from vk.service.flight import with_guidance, with_terminal

    mpc = with_guidance(with_terminal(load_mpc(variant.mpc or cfg.mpc), variant.terminal), variant.guidance)
    changes: dict = {}
    if horizon is not None:
        changes["horizon"] = horizon
    if variant.speed is not None:
        changes["guidance"] = mpc.guidance.at_speed(variant.speed).model_dump()
    if variant.position_weight != 1.0:  # aggressiveness: the position weights of the cost scaled
        changes["q"] = [w * variant.position_weight if i < 3 else w for i, w in enumerate(mpc.q)]
    if variant.input_delay is not None:
        changes["input_delay"] = variant.input_delay
    changes["abort.enabled"] = variant.abort
    if variant.resume is not None:
        changes["abort.resume"] = variant.resume
    return override(mpc, changes)


def _hash_exclude(cfg: EvalConfig) -> set[str]:
    """Fields that do not determine the results, and the study fields when unset (so that an evaluation without
    them keeps the hash of a config that has no such field)."""
    exclude = {"root", "workers", "inflight_per_worker", "mlflow"}
    exclude |= {"horizons"} if cfg.horizons is None else set()
    exclude |= {"plants"} if cfg.plants is None else set()
    exclude |= {"speeds"} if cfg.speeds is None else set()
    exclude |= {"obstacle_speeds"} if cfg.obstacle_speeds is None else set()
    exclude |= set() if cfg.oracle else {"oracle"}
    exclude |= {"stop_settled"} if cfg.stop_settled is None else set()
    return exclude | ({"sensing_ranges"} if cfg.sensing_ranges is None else set())


#: Optional variant fields at their defaults: left out of the config's content (hash, stored-config check), so a
#: variant that does not set them has the content of a variant without such fields.
_OPTIONAL_DEFAULTS = {
    "sensing": None,
    "position_weight": 1.0,
    "speed": None,
    "resume": None,
    "input_delay": None,
    "obstacle_speed": None,
}


def stored_content(content: dict) -> dict:
    """A dumped config with each variant's optional fields at their defaults left out
    (:data:`_OPTIONAL_DEFAULTS`)."""
    if isinstance(content.get("variants"), list):
        content["variants"] = [
            {k: x for k, x in v.items() if not (k in _OPTIONAL_DEFAULTS and x == _OPTIONAL_DEFAULTS[k])}
            if isinstance(v, dict)
            else v
            for v in content["variants"]
        ]
    return content


def config_content(cfg: EvalConfig, exclude: set[str] = frozenset()) -> dict:
    """What of ``cfg`` determines the results (see :func:`_hash_exclude`), as JSON data."""
    return stored_content(cfg.model_dump(mode="json", exclude=_hash_exclude(cfg) | set(exclude)))


def eval_hash(cfg: EvalConfig, layouts: list[Layout]) -> str:
    """Hash of what determines the results (config content and the layouts, not where or how fast)."""
    from vk.service.datasets import json_digest

    content = config_content(cfg, {"layout_file"})
    return json_digest({"config": content, "layouts": [lay.model_dump(mode="json") for lay in layouts]})


def eval_dir(cfg: EvalConfig, layouts: list[Layout]) -> Path:
    return Path(cfg.root) / f"{cfg.name}-{eval_hash(cfg, layouts)}"
