"""A kernel's phi for every row of a Parquet file (``vk kernel predict``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["InputFileError", "predict_file"]


class InputFileError(ValueError):
    """An input file that cannot be used as it is (unreadable, missing columns, bad values); the message
    names the file and says why.  The CLI maps it to exit code 2, like a bad option."""


def predict_file(
    model: str | None, input: str | os.PathLike, out: str | os.PathLike, tracking_uri: str | None = None
) -> dict:
    """Write ``out``: the Parquet file ``input`` (columns eta_0..2, d_0..5, b_0..5; d normalised, d = 0
    refused) with a ``phi`` column of kernel ``model`` added; returns ``{output, rows, d_normalised_rows, model}``.

    Every check runs before anything is written; ``out`` is never overwritten (FileExistsError)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from vk.files import atomic_path
    from vk.service.models import load_kernel
    from vk.viability.vboc import INPUT_COLUMNS

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"--out {out}: exists (never overwritten); choose another path")
    try:
        table = pq.read_table(input)
    except (OSError, pa.ArrowInvalid) as exc:
        raise InputFileError(f"--input {input}: cannot read as Parquet ({exc})") from None
    missing = [c for c in INPUT_COLUMNS if c not in table.column_names]
    if missing:
        raise InputFileError(f"--input {input}: missing input columns {missing} (needs {', '.join(INPUT_COLUMNS)})")
    if "phi" in table.column_names:
        raise InputFileError(f"--input {input}: already has a 'phi' column")
    for name in INPUT_COLUMNS:
        kind = table.schema.field(name).type
        if not (pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_null(kind)):
            what = f"text ({kind})" if pa.types.is_string(kind) or pa.types.is_large_string(kind) else f"{kind} values"
            raise InputFileError(f"--input {input}: column {name!r} holds {what}, not numbers (the 15 input "
                                 "columns eta_0..2, d_0..5, b_0..5 are numbers: rad, 1, m)")  # fmt: skip
    X = np.column_stack([table[c].to_numpy(zero_copy_only=False).astype(float) for c in INPUT_COLUMNS])
    bad = ~np.all(np.isfinite(X), axis=1)
    if bad.any():
        raise InputFileError(
            f"--input {input}: {int(bad.sum())} rows have missing or non-finite inputs "
            f"(first: row {int(np.argmax(bad))})"
        )
    norm = np.linalg.norm(X[:, 3:9], axis=1)
    if (norm == 0).any():
        raise InputFileError(
            f"--input {input}: {int((norm == 0).sum())} rows have d = 0 (first: row {int(np.argmax(norm == 0))}); "
            "d is a twist direction"
        )
    X[:, 3:9] /= norm[:, None]  # every tool that takes d normalises it
    kernel = load_kernel(model, tracking_uri)
    phi = kernel(X) if len(X) else np.zeros(0)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        pq.write_table(table.append_column("phi", pa.array(phi, pa.float64())), tmp)
    normalised = int((np.abs(norm - 1) > 1e-9).sum())
    return {"output": str(out), "rows": len(phi), "d_normalised_rows": normalised, "model": model or "shipped"}
