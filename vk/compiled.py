"""Generated C compiled once into the user cache (:func:`vk.files.cache_dir`), keyed by source, compiler, flags."""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

from vk.files import atomic_path, cache_dir

__all__ = ["DEFAULT_FLAGS", "compile_library", "cpu_has_avx2"]

DEFAULT_FLAGS = ["-O1", "-fPIC", "-shared"]


def cpu_has_avx2() -> bool:
    """Whether this CPU has AVX2 and FMA (BLASFEO's Haswell kernels, ``-mavx2 -mfma`` code)."""
    try:
        words = set(Path("/proc/cpuinfo").read_text().split())
    except OSError:
        return False
    return {"avx2", "fma"} <= words


def compile_library(
    src: str,
    name: str,
    cache: Path | None = None,
    force: bool = False,
    flags: Sequence[str] = DEFAULT_FLAGS,
    libs: Sequence[str] = (),
) -> tuple[Path, bool]:
    """``src`` compiled to ``<cache>/<name>-<hash>.so`` (hash of source, compiler and flags); (path, cache hit).

    ``$CC`` (default gcc) with ``flags`` before the source and ``libs`` (libraries to link) after
    it; the cache defaults to :func:`vk.files.cache_dir`.  The
    library is written to a temp file in the cache and renamed into place, so that two
    processes compiling at once never leave a partial file.  Raises OSError or CalledProcessError.
    vk's one C compile step: the VBOC NLP (:mod:`vk.viability.vboc`) and the MPC's stages
    (:func:`vk.control.stages.compile_function`).
    """
    cc = os.environ.get("CC", "gcc")
    digest = hashlib.sha256((src + cc + " ".join([*flags, *libs])).encode()).hexdigest()[:16]
    cache = cache or cache_dir()
    so = cache / f"{name}-{digest}.so"
    if so.exists() and not force:
        return so, True
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache, prefix=f".{name}-") as tmp:
        c_file = Path(tmp) / f"{name}.c"
        c_file.write_text(src)
        with atomic_path(so) as out:
            subprocess.run([cc, *flags, "-o", str(out), str(c_file), *libs], check=True, capture_output=True)
    return so, False
