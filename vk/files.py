"""Writing files so that a reader never sees half of one: a temp file in the same folder, then a rename.

Also where vk keeps its user cache (compiled solvers).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_text", "cache_dir", "json_default", "sha256_file"]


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


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, mode: int | None = None) -> Iterator[Path]:
    """A temp path ``.<name>.<pid>.<random>.tmp`` beside ``path`` to write, then ``os.replace``-d onto ``path``.

    The rename happens when the ``with`` block ends normally (after ``os.chmod(tmp, mode)`` when
    ``mode`` is given); on an exception the temp file is removed and ``path`` is left as it was.
    The rename is atomic on POSIX; the random part keeps threads writing one path apart::

        with atomic_path(out / "table.parquet") as tmp:
            df.to_parquet(tmp)
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        yield tmp
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through :func:`atomic_path`."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path
