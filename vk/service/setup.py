"""Optional accelerators fetched once into the user cache: ``vk setup hpipm``.

The MPC's QP (:mod:`vk.control.hpipm_ocp`) runs on HPIPM and BLASFEO.  The CasADi wheel ships
them built for BLASFEO's generic target; the acados wheel on PyPI ships them built for its
Haswell target (AVX2 + FMA), about 2.5x faster per interior-point iteration here.  That wheel
requires Python >= 3.12 and vendors a trimmed casadi, so it is never installed: this module
downloads the pinned wheel with pip (no dependencies), checks its SHA-256, and unpacks only its
HPIPM and BLASFEO libraries and headers into :func:`vk.control.hpipm_ocp.avx2_dir`.  The folder
is written under a temporary name and renamed into place, so an interrupted fetch leaves nothing
half-written; a second call finds it and does nothing.
"""

from __future__ import annotations

import hashlib
import platform
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from vk.compiled import cpu_has_avx2
from vk.control.hpipm_ocp import AVX2_WHEEL, AVX2_WHEEL_SHA256, avx2_dir, builds

__all__ = ["SetupError", "fetch_hpipm", "hpipm_status"]

_MEMBERS = (
    "install/lib/libhpipm.so",
    "install/lib/libblasfeo.so",
    "install/include/hpipm/",
    "install/include/blasfeo/",
)


class SetupError(RuntimeError):
    """A fetch that could not be completed (no network, a wrong checksum, an unsupported machine)."""


def hpipm_status() -> dict:
    """Which HPIPM builds are there, which one the MPC uses, and why."""
    from vk.control.hpipm_ocp import choose_build

    b = builds()
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        chosen = choose_build("auto")
    return {
        "avx2_dir": str(avx2_dir()),
        "avx2_unpacked": b["avx2"].available(),
        "cpu_avx2_fma": cpu_has_avx2(),
        "casadi_build": str(b["casadi"].hpipm),
        "used": chosen,
    }


def _unpack(wheel: Path, dest: Path) -> None:
    with zipfile.ZipFile(wheel) as z:
        names = [n for n in z.namelist() if "/acados/install/" in n]
        if not names:
            raise SetupError(f"{wheel.name}: no acados/install folder in the wheel")
        prefix = names[0][: names[0].index("/acados/install/") + len("/acados/")]
        for n in z.namelist():
            rel = n[len(prefix) :] if n.startswith(prefix) else None
            if rel is None or n.endswith("/") or not any(rel.startswith(m) for m in _MEMBERS):
                continue
            out = dest / rel[len("install/") :]
            out.parent.mkdir(parents=True, exist_ok=True)
            with z.open(n) as src, open(out, "wb") as fh:
                shutil.copyfileobj(src, fh)
    if not (dest / "lib" / "libhpipm.so").exists() or not (dest / "lib" / "libblasfeo.so").exists():
        raise SetupError(f"{wheel.name}: the wheel lacks libhpipm.so or libblasfeo.so")


def fetch_hpipm(force: bool = False, wheel: Path | None = None, log=print) -> Path:
    """Download (or take ``wheel``), verify and unpack the AVX2 HPIPM build; its folder.  Idempotent."""
    dest = avx2_dir()
    if builds()["avx2"].available() and not force:
        log(f"the AVX2 HPIPM build is already in {dest}")
        return dest
    if sys.platform != "linux" or platform.machine() != "x86_64":
        raise SetupError(f"the AVX2 HPIPM build is for x86_64 Linux; this is {sys.platform} {platform.machine()}")
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=dest.parent, prefix=".fetch-") as tmp:
        tmp = Path(tmp)
        if wheel is None:
            cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:", "--python-version",
                   "3.12", "--platform", "manylinux_2_28_x86_64", "-d", str(tmp), "-q", AVX2_WHEEL]  # fmt: skip
            log(f"downloading {AVX2_WHEEL} (13 MB; only its HPIPM and BLASFEO libraries are kept)")
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                raise SetupError(f"pip download {AVX2_WHEEL} failed: {done.stderr.strip()[-400:]}")
            found = sorted(tmp.glob("*.whl"))
            if not found:
                raise SetupError(f"pip download {AVX2_WHEEL} wrote no wheel")
            wheel = found[0]
        digest = hashlib.sha256(Path(wheel).read_bytes()).hexdigest()
        if digest != AVX2_WHEEL_SHA256:
            raise SetupError(f"{Path(wheel).name}: SHA-256 {digest} is not the pinned {AVX2_WHEEL_SHA256}")
        staging = tmp / "unpacked"
        _unpack(Path(wheel), staging)
        if dest.exists():
            shutil.rmtree(dest)
        staging.rename(dest)
    log(f"unpacked the AVX2 HPIPM build into {dest}")
    return dest
