"""Provenance: which code produced a dataset, a training run or an evaluation."""

from __future__ import annotations

import subprocess
from pathlib import Path

import vk

__all__ = ["code_version"]


def code_version() -> str:
    """vk's version and, in a git checkout, the commit (``-dirty`` with local changes)."""
    root = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
        )
        if sha.returncode == 0:
            return f"{vk.__version__}+g{sha.stdout.strip()}{'-dirty' if dirty.stdout.strip() else ''}"
    except (OSError, subprocess.SubprocessError):
        pass
    return vk.__version__
