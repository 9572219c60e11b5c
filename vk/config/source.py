"""Where configs come from: presets under ``experiments/<kind>/``, YAML and JSON files, and
:func:`load_model`, which validates one file with its folder as the base of the file
references it holds and runs the registered checks (:func:`vk.config.base.register_check`).

Presets are looked up in ``$VK_EXPERIMENTS``, ``./experiments``, then the repository's
``experiments/``.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import yaml

from vk.config.base import ConfigError, ModelT, check_problems, validate

__all__ = ["is_file_ref", "load_model", "preset_path", "presets", "read_json_list", "read_yaml"]


def _experiments_dirs() -> list[Path]:
    dirs = []
    if env := os.environ.get("VK_EXPERIMENTS"):
        dirs.append(Path(env))
    dirs.append(Path.cwd() / "experiments")
    dirs.append(Path(__file__).resolve().parents[2] / "experiments")
    return dirs


def presets(kind: str) -> list[str]:
    """Names of the presets of one kind (``platform``, ``scenario``, ...)."""
    names: set[str] = set()
    for d in _experiments_dirs():
        names.update(p.stem for p in (d / kind).glob("*.yaml"))
    return sorted(names)


def preset_path(kind: str, ref: str | os.PathLike) -> Path:
    """Resolve a preset name or a file path to an existing YAML file."""
    path = Path(ref)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ConfigError(str(path), [("", "file not found")])
        return path
    for d in _experiments_dirs():
        candidate = d / kind / f"{ref}.yaml"
        if candidate.is_file():
            return candidate
    known = ", ".join(presets(kind)) or "none"
    raise ConfigError(str(ref), [("", f"no {kind} preset or file named {ref!r} (presets: {known})")])


def is_file_ref(ref: str) -> bool:
    """Whether a reference names a file (``*.yaml``, ``*.yml`` or a path with a folder), not a preset."""
    return ref.endswith((".yaml", ".yml")) or "/" in ref


class _Loader(yaml.SafeLoader):
    """YAML 1.2 floats: ``1e-6`` is a number (PyYAML's YAML 1.1 reads it as a string)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def read_yaml(path: Path) -> Any:
    """The content of a YAML file; unreadable files and syntax errors are :class:`ConfigError`."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), [("", f"cannot read file: {exc.strerror}")]) from exc
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(str(path), [("", f"not valid YAML{where}: {getattr(exc, 'problem', exc)}")]) from exc


def read_json_list(path: str | os.PathLike, what: str) -> list:
    """The top-level list of a JSON file of ``what`` (entries are validated by the caller)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(str(path), [("", "file not found")])
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        reason = f"not valid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}"
        raise ConfigError(str(path), [("", reason)]) from None
    if not isinstance(data, list):
        raise ConfigError(str(path), [("", f"top level must be a JSON list of {what}, got {type(data).__name__}")])
    return data


def load_model(cls: type[ModelT], path: Path) -> ModelT:
    """Validate the YAML file ``path`` into ``cls``.

    File references inside are resolved relative to ``path``'s folder (the validation context
    ``{"base": folder, "seen": ...}``; ``seen`` holds the platform files on the way, to refuse
    ``extends`` cycles).  Once the config validates, the checks registered for its class and for
    every config nested in it run (:func:`vk.config.base.register_check`).
    """
    data = read_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), [("", f"top level must be a mapping, got {type(data).__name__}")])
    cfg = validate(cls, data, str(path), context={"base": path.parent, "seen": (path.resolve(),)})
    if problems := check_problems(cfg):
        raise ConfigError(str(path), problems)
    return cfg
