"""Writing files so that a reader never sees half of one: a temp file in the same folder, then a rename.

Also where vk keeps its user cache (compiled solvers).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["atomic_write_text", "cache_dir", "json_default", "sha256_file"]


def cache_dir() -> Path:
    """Where compiled CasADi functions are cached: ``$VK_CACHE/casadi``, default ``~/.cache/vk/casadi``."""
    root = os.environ.get("VK_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "vk")
    return Path(root) / "casadi"


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def json_default(o):
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as Python numbers and lists."""
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through ``.<name>.<pid>.tmp`` and ``os.replace`` (atomic on POSIX)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
