"""Changing fields of a validated config: :func:`override` and the values of ``--set``.

A config is frozen; a changed one is a new config, validated again as a whole, so a change that breaks
a rule of the config (a field's range, a check between fields) is refused the way a YAML file would be.
The command line's ``--set``, the evaluation's horizons and speeds and the benchmarks all go through
:func:`override`, so a change is checked and named the same way wherever it comes from.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

__all__ = ["OverrideError", "override", "override_labelled", "parse_value"]

C = TypeVar("C", bound=BaseModel)


class OverrideError(ValueError):
    """A change a config refuses: a path it lacks, or a value it does not accept. The message starts with
    the change's label (the ``--set`` option the user typed, or the dotted path)."""


def override(cfg: C, changes: Mapping[str, Any]) -> C:
    """``cfg`` with ``{dotted field path: value}`` applied in order, validated again.

    Paths reach into nested configs and lists (``"terminal.alpha"``, ``"obstacles.0.size"``). A path the
    config lacks, or a value it refuses, is an :class:`OverrideError` naming the path and the reason.
    """
    return override_labelled(cfg, [(path, path, value) for path, value in changes.items()])


def override_labelled(cfg: C, changes: Iterable[tuple[str, str, Any]]) -> C:
    """:func:`override` for ``(label, dotted path, value)``: errors name the label (e.g. ``--set mpc.ts``)."""
    changes = list(changes)
    if not changes:
        return cfg
    data = cfg.model_dump()
    for label, path, value in changes:
        _assign(data, label, path, value)
    try:
        return type(cfg).model_validate(data)
    except ValidationError as exc:
        reasons = []
        for err in exc.errors():
            loc = ".".join(str(p) for p in err["loc"])
            label = next((lab for lab, path, _ in reversed(changes) if loc == path or loc.startswith(path + ".")), loc)
            reasons.append(f"{label}: {err['msg'].removeprefix('Value error, ')} (got {err.get('input')!r})")
        raise OverrideError("; ".join(reasons)) from None


def _assign(data: dict, label: str, path: str, value: Any) -> None:
    keys = path.split(".")
    if not path or not all(keys):
        raise OverrideError(f"{label}: {path!r} is not a dotted field path (e.g. terminal.alpha)")
    node: Any = data
    parent: Any = None
    last: Any = None
    for depth, key in enumerate(keys):
        where = ".".join(keys[:depth]) or "the config"
        if isinstance(node, tuple):  # a dumped tuple field: made a list to change an item in it
            node = parent[last] = list(node)
        if isinstance(node, list):
            if not (key.isdigit() and int(key) < len(node)):
                raise OverrideError(f"{label}: {where} is a list of {len(node)}; {key!r} is not an index into it")
            key = int(key)
        elif not isinstance(node, dict):
            raise OverrideError(f"{label}: {where} is a value, not a section (no field {key!r} in it)")
        elif key not in node:
            known = ", ".join(sorted(node)) or "none"
            raise OverrideError(f"{label}: no field {key!r} in {where} (fields: {known})")
        if depth < len(keys) - 1:
            parent, last, node = node, key, node[key]
        else:
            node[key] = value


def _loader():
    """PyYAML's safe loader with YAML 1.2's floats: PyYAML (YAML 1.1) reads ``2e-2`` and ``1e3`` as text."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
    float12 = re.compile(
        r"^[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?$|^[-+]?\.(inf|Inf|INF)$|^\.(nan|NaN|NAN)$"
    )
    Loader.add_implicit_resolver("tag:yaml.org,2002:float", float12, list("-+0123456789."))
    return Loader


def parse_value(label: str, text: str) -> Any:
    """A value typed on the command line, read as YAML (``25``, ``0.02``, ``2e-2``, ``true``, ``[1, 2]``, text).

    Numbers in exponent form (``2e-2``, also inside lists) are floats, as in YAML 1.2. Text that is not
    YAML is an :class:`OverrideError` naming ``label``.
    """
    import yaml

    try:
        return yaml.load(text, Loader=_loader())  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        reason = str(exc).splitlines()[0]
        raise OverrideError(f"{label}: {text!r} is not a YAML value ({reason})") from None
