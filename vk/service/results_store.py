"""The evaluation folder as a resumable store: finished episodes (``episodes/<id>.json`` and
``steps/<id>.parquet``, written atomically) are skipped on a re-run of the same config.

Layout of a folder: ``config.json`` (the config it holds), ``code_version.txt`` (the code that flew its
first episodes), ``layouts.json``, ``bench.json`` (when given), ``episodes/``, ``steps/`` and, at the end,
``rf_failures.parquet`` (every recursive-feasibility failure).
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from vk.config import EvalConfig
from vk.files import atomic_path, atomic_write_text, json_default
from vk.geometry.layouts import Layout, write_layouts
from vk.service.cells import config_content, stored_content

__all__ = ["check_folder", "finished_row", "open_folder", "parquet_bytes", "save_episode", "write_rf_failures"]


def check_folder(out: Path, cfg: EvalConfig, version: str, progress: Callable[[str], None]) -> None:
    """Refuse ``out`` when it is a file or holds an evaluation of another config (nothing is written); note
    when its finished episodes were flown by another code version."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file, not an evaluation folder (never overwritten); choose another --out")
    stored, marker = out / "config.json", out / "code_version.txt"
    if stored.exists():
        content = config_content(cfg)
        old = {k: v for k, v in stored_content(json.loads(stored.read_text())).items() if k in content}
        if old != content:
            raise FileExistsError(f"{out} holds an evaluation of another config ({stored}); not overwriting")
        before = marker.read_text().strip() if marker.exists() else "unknown"
        if before != version:
            progress(f"[eval {cfg.name}] note: finished episodes were run by vk {before}, this is {version}; "
                     "use another --out to re-run them with this code")  # fmt: skip


def open_folder(out: Path, cfg: EvalConfig, layouts: list[Layout], version: str, bench: dict | None) -> None:
    """Create (or reopen) the folder of :func:`check_folder`: its config and code version (when new), the
    layouts, ``bench.json`` (when given, replacing one there); half-written step tables of a killed run go."""
    stored, marker = out / "config.json", out / "code_version.txt"
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    (out / "steps").mkdir(exist_ok=True)
    if not stored.exists():
        atomic_write_text(stored, cfg.model_dump_json(indent=2) + "\n")
        atomic_write_text(marker, version + "\n")
    write_layouts(out / "layouts.json", layouts, overwrite=True)
    if bench is not None:
        atomic_write_text(out / "bench.json", json.dumps(bench, indent=2, default=json_default) + "\n")
    for stale in (out / "steps").glob(".*.tmp"):
        stale.unlink()


def finished_row(out: Path, eid: str) -> dict | None:
    """The stored row of the finished episode ``eid``, or None (not run, or half written)."""
    path, steps = out / "episodes" / f"{eid}.json", out / "steps" / f"{eid}.parquet"
    if not (path.is_file() and steps.is_file()):
        return None
    try:
        row = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return row if row.get("episode_id") == eid and "outcome" in row else None


def save_episode(out: Path, row: dict, steps: bytes) -> None:
    """Store one finished episode: its per-step table (Parquet bytes), then its row (the row marks it done)."""
    eid = row["episode_id"]
    with atomic_path(out / "steps" / f"{eid}.parquet") as tmp:
        tmp.write_bytes(steps)
    atomic_write_text(out / "episodes" / f"{eid}.json", json.dumps(row, default=json_default) + "\n")


def parquet_bytes(df: pd.DataFrame) -> bytes:
    """``df`` as Parquet file bytes (how a worker sends an episode's per-step table)."""
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    return buf.getvalue()


def write_rf_failures(out: Path, table: pd.DataFrame) -> None:
    """``rf_failures.parquet``: every recursive-feasibility failure of the evaluation, one row per failure
    (its episode, variant, layout and the accepted terminal state, box and kernel inputs,
    :data:`vk.control.abort.RF_COLUMNS`): data for training the kernel further."""
    rows = []
    if "rf_states" in table:
        for _, r in table[table["rf_states"].fillna("").astype(str) != ""].iterrows():
            for f in json.loads(r["rf_states"]):
                rows.append({"episode_id": r["episode_id"], "variant": r["variant"], "layout": r["layout"], **f})
    if rows:
        with atomic_path(out / "rf_failures.parquet") as tmp:
            pd.DataFrame(rows).to_parquet(tmp, index=False)
