"""A kernel on disk: ``kernel.json`` (format, architecture, features, output transform,
metadata) and ``weights.safetensors`` (the tensors below); loading never unpickles anything.

    weights.safetensors = {in_mean, in_std, layers.<l>.weight = W_l, layers.<l>.bias = c_l  (l = 0 .. depth)}
    kernel.json         = {"format": "vk-kernel/1", ..., "weights": {"file", "sha256", "dtype"}}

so that phi(x) = out(out_scale (W_depth a(... a(W_0 (f(x) - in_mean) / in_std + c_0) ...) + c_depth)
+ out_shift) (:mod:`vk.viability.network`).  :meth:`StorageMixin.load` checks the format
string, the architecture, the weights' SHA-256 and every tensor's presence, and raises
:class:`KernelFormatError` naming the file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from vk.config import KernelArchConfig, validate
from vk.files import atomic_path, atomic_write_text, json_default, sha256_file
from vk.viability.vboc import INPUT_COLUMNS

__all__ = ["FORMAT", "KernelFormatError", "StorageMixin"]

FORMAT = "vk-kernel/1"

# kernel.json fields that are the kernel itself; every other field is metadata (``Kernel.meta``)
_OWN_FIELDS = {
    "format",
    "inputs",
    "output",
    "architecture",
    "features",
    "out_shift",
    "out_scale",
    "weights",
    "n_params",
}


class KernelFormatError(ValueError):
    """A kernel folder is missing, corrupt or of an unknown format; the message names the file."""


class StorageMixin:
    """Saving and loading a kernel folder (methods of :class:`vk.viability.kernel.Kernel`)."""

    def tensors(self) -> dict[str, np.ndarray]:
        out = {"in_mean": self.in_mean, "in_std": self.in_std}
        for i, (W, c) in enumerate(self.layers):
            out[f"layers.{i}.weight"], out[f"layers.{i}.bias"] = W, c
        return out

    def save(self, directory: str | os.PathLike, *, dtype=np.float32) -> Path:
        """Write ``kernel.json`` and ``weights.safetensors`` into a new or empty folder (never overwrites)."""
        from safetensors.numpy import save_file

        out = Path(directory)
        if out.exists() and any(out.iterdir()):
            raise FileExistsError(f"{out} is not empty; choose another folder (kernels are never overwritten)")
        out.mkdir(parents=True, exist_ok=True)
        tensors = {k: np.ascontiguousarray(v, dtype=dtype) for k, v in self.tensors().items()}
        with atomic_path(out / "weights.safetensors", mode=0o644) as tmp:
            save_file(tensors, str(tmp), metadata={"format": FORMAT})
            digest = sha256_file(tmp)
        doc = {
            "format": FORMAT,
            "inputs": INPUT_COLUMNS,
            "output": "phi: largest viable twist norm ||[v; omega]|| along d",
            "architecture": self.arch.model_dump(mode="json"),
            "features": self.features,
            "out_shift": self.out_shift,
            "out_scale": self.out_scale,
            "weights": {"file": "weights.safetensors", "sha256": digest, "dtype": np.dtype(dtype).name},
            "n_params": self.n_params,
            **self.meta,
        }
        atomic_write_text(out / "kernel.json", json.dumps(doc, indent=2, default=json_default) + "\n")
        return out

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Any:
        """Read a kernel folder written by :meth:`save` (checks format and weights checksum)."""
        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        d = Path(directory)
        meta_path = d / "kernel.json"
        if not meta_path.is_file():
            raise KernelFormatError(f"{d}: no kernel.json (not a kernel folder)")
        try:
            doc = json.loads(meta_path.read_text())
        except json.JSONDecodeError as exc:
            raise KernelFormatError(f"{meta_path}: not valid JSON ({exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise KernelFormatError(f"{meta_path}: format must be {FORMAT!r}, got {doc.get('format')!r}")
        try:
            arch = validate(KernelArchConfig, doc.get("architecture"), f"{meta_path} (architecture)")
            wfile = d / doc["weights"]["file"]
            expected = doc["weights"]["sha256"]
        except (KeyError, TypeError) as exc:
            raise KernelFormatError(f"{meta_path}: missing field {exc}") from None
        if not wfile.is_file():
            raise KernelFormatError(f"{wfile}: weights file missing")
        if sha256_file(wfile) != expected:
            raise KernelFormatError(f"{wfile}: checksum mismatch (file corrupt or replaced)")
        try:
            t = load_file(str(wfile))
        except SafetensorError as exc:
            raise KernelFormatError(f"{wfile}: not a safetensors file ({exc})") from None
        try:
            layers = tuple((t[f"layers.{i}.weight"], t[f"layers.{i}.bias"]) for i in range(arch.depth + 1))
            mean, std = t["in_mean"], t["in_std"]
        except KeyError as exc:
            raise KernelFormatError(f"{wfile}: missing tensor {exc}") from None
        meta = {k: v for k, v in doc.items() if k not in _OWN_FIELDS}
        features = doc.get("features", {"kind": "raw"})
        return cls(arch, layers, mean, std, doc["out_shift"], doc["out_scale"], meta, features)
