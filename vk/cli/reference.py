"""The reference pages of the docs site, generated from the code so that they cannot drift from it.

:func:`cli_reference` walks the ``vk`` parser (:func:`vk.cli._parser`) and every subparser, recursively,
and renders one Markdown section per command: its description, usage, arguments and options (default,
choices, help) and the exit codes (:data:`vk.cli.common.EXIT_MEANINGS`, :data:`vk.cli.ERRORS`).
:func:`config_reference` renders, for every config kind (:data:`vk.config.KINDS`), the presets and a
table of every field of the model and of the models nested in it: dotted path, type, default,
constraints and description.  ``docs/hooks.py`` calls both at build time (``mkdocs build``), in place
of the markers :data:`CLI_MARKER` and :data:`CONFIG_MARKER` of ``docs/cli.md`` and ``docs/config.md``.
"""

from __future__ import annotations

import argparse
import ast
import inspect
import json
import os
import re
import textwrap
import types
import typing
from collections.abc import Iterator
from dataclasses import dataclass

import annotated_types as at
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

__all__ = [
    "CLI_MARKER",
    "CONFIG_MARKER",
    "Command",
    "FieldRow",
    "anchor",
    "cli_reference",
    "commands",
    "config_fields",
    "config_reference",
    "exit_codes",
]

#: The line of ``docs/cli.md`` that the generated CLI reference replaces.
CLI_MARKER = "<!-- vk:cli-reference -->"
#: The line of ``docs/config.md`` that the generated config reference replaces.
CONFIG_MARKER = "<!-- vk:config-reference -->"

#: Column width of the usage lines (argparse otherwise wraps at the terminal's width).
USAGE_WIDTH = 100


# --- shared ------------------------------------------------------------------------------------------


def anchor(*parts: str) -> str:
    """A stable heading id: the parts joined by ``-``, lower case, runs of other characters as one ``-``."""
    return re.sub(r"[^a-z0-9]+", "-", "-".join(parts).lower()).strip("-")


_ROLE = re.compile(r":(?:py:)?[a-z]+:`~?([^`]+)`")


def _prose(text: str | None) -> str:
    """Docstring or help text as Markdown: Sphinx roles (``:class:`X```) as code, ``~a.b.c`` as ``c``."""
    if not text:
        return ""

    def role(m: re.Match) -> str:
        name = m.group(1)
        if m.group(0).startswith((":class:`~", ":func:`~", ":mod:`~", ":meth:`~", ":data:`~", ":attr:`~")):
            name = name.rsplit(".", 1)[-1]
        return f"`{name}`"

    text = _ROLE.sub(role, inspect.cleandoc(text))
    # outside code, ``<name>`` is text, not an HTML tag for Markdown to pass through
    parts = re.split(r"(`+[^`]*?`+)", text)
    return "".join(p if i % 2 else _TAG.sub("&lt;", p) for i, p in enumerate(parts))


_TAG = re.compile(r"<(?=[A-Za-z/!?])")


def _cell(text: object) -> str:
    """One table cell: on one line, ``|`` escaped."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _code(text: object) -> str:
    """Inline code that may itself hold backticks."""
    text = str(text)
    fence = "``" if "`" in text else "`"
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


# --- the CLI -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Command:
    """One command of the ``vk`` parser tree: its words (``("vk", "kernel", "train")``), parser and help."""

    path: tuple[str, ...]
    parser: argparse.ArgumentParser
    help: str

    @property
    def name(self) -> str:
        return " ".join(self.path)

    @property
    def anchor(self) -> str:
        return anchor(*self.path)

    @property
    def subcommands(self) -> list[Command]:
        out = []
        for action in self.parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                helps = {a.dest: a.help or "" for a in action._choices_actions}
                seen: set[int] = set()
                for word, sub in action.choices.items():
                    if id(sub) in seen:  # an alias of a command already listed
                        continue
                    seen.add(id(sub))
                    out.append(Command((*self.path, word), sub, sub.description or helps.get(word, "")))
        return out


def commands(parser: argparse.ArgumentParser | None = None) -> Iterator[Command]:
    """Every command of ``parser`` (default: ``vk``'s), depth first in the order of ``--help``: ``vk`` itself,
    then each command, each group followed by its subcommands."""
    if parser is None:
        from vk.cli import _parser

        parser = _parser()
    stack = [Command((parser.prog,), parser, parser.description or "")]
    while stack:
        cmd = stack.pop(0)
        yield cmd
        stack[:0] = cmd.subcommands


def _usage(parser: argparse.ArgumentParser) -> str:
    before = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(USAGE_WIDTH)
    try:
        return parser.format_usage().strip().removeprefix("usage: ")
    finally:
        if before is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = before


def _help(action: argparse.Action, prog: str) -> str:
    text = action.help or ""
    if "%" in text:
        params = {k: v for k, v in vars(action).items() if v is not argparse.SUPPRESS}
        params["prog"] = prog
        for key in ("choices",):
            if params.get(key) is not None:
                params[key] = ", ".join(map(str, params[key]))
        try:
            text = text % params
        except (KeyError, TypeError, ValueError):
            pass
    return text


def _metavar(action: argparse.Action) -> str:
    if action.nargs == 0:
        return ""
    if action.metavar is not None:
        mv = action.metavar if isinstance(action.metavar, str) else " ".join(action.metavar)
    elif action.choices is not None and not action.option_strings:
        mv = "{" + ",".join(map(str, action.choices)) + "}"
    else:
        mv = action.dest.upper() if action.option_strings else action.dest
    if action.nargs in ("*",):
        return f"[{mv} ...]"
    if action.nargs in ("+",):
        return f"{mv} [{mv} ...]"
    if action.nargs == "?":
        return f"[{mv}]"
    if isinstance(action.nargs, int) and action.nargs > 1:
        return " ".join([mv] * action.nargs)
    return mv


def _default(action: argparse.Action) -> str:
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        return "off" if isinstance(action, argparse._StoreTrueAction) else "on"
    if isinstance(action, argparse._CountAction):
        return "0" if action.default is None else str(action.default)
    default = action.default
    if default is None or default is argparse.SUPPRESS or action.nargs == 0:
        return ""
    if isinstance(default, (list, tuple)):
        return _code(" ".join(map(str, default))) if default else ""
    return _code(default)


def _visible(action: argparse.Action) -> bool:
    return action.help is not argparse.SUPPRESS and not isinstance(
        action, (argparse._HelpAction, argparse._SubParsersAction, argparse._VersionAction)
    )


def exit_codes() -> list[tuple[int, str, list[type]]]:
    """``(code, meaning, exception classes)`` of ``vk``: every code of :data:`vk.cli.common.EXIT_MEANINGS`,
    with the errors :data:`vk.cli.ERRORS` maps to it (argparse's usage errors are 2 too)."""
    from vk import cli
    from vk.cli.common import EXIT_MEANINGS

    raised: dict[int, list[type]] = {}
    for code, kinds in cli.ERRORS:
        raised.setdefault(code, []).extend(kinds)
    return [(code, meaning, raised.get(code, [])) for code, meaning in EXIT_MEANINGS.items()]


def _exit_section(level: str) -> list[str]:

    lines = [f"{level} Exit codes {{#exit-codes}}", ""]
    lines += ["Every command ends with one of these (`vk.cli.common.EXIT_MEANINGS`, `vk.cli.ERRORS`):", ""]
    lines += ["| code | meaning | raised as |", "| --- | --- | --- |"]
    for code, meaning, kinds in exit_codes():
        raised = []
        for exc in kinds:
            own = exc.__module__ != "builtins"
            doc = " ".join((inspect.getdoc(exc) or "").split("\n\n")[0].split()) if own else ""
            raised.append(_code(exc.__name__) + (f" ({_cell(_prose(doc))})" if doc else ""))
        if code == 2:
            raised.insert(0, "argparse usage errors")
        lines.append(f"| {code} | {_cell(meaning)} | {', '.join(raised) or '—'} |")
    lines.append("")
    return lines


def _action_text(a: argparse.Action, prog: str) -> str:
    """An argument's help as Markdown prose, with its choices."""
    text = _prose(_help(a, prog))
    if a.choices is not None:
        text += " (one of: " + ", ".join(_code(c) for c in a.choices) + ")"
    return text


def _command_section(cmd: Command, level: int) -> list[str]:
    hashes = "#" * level
    subs = cmd.subcommands
    lines = [f"{hashes} `{cmd.name}` {{#{cmd.anchor}}}", ""]
    if cmd.help:
        lines += [_prose(cmd.help), ""]
    lines += ["```text", _usage(cmd.parser), "```", ""]
    if subs:
        lines += ["| command | what it does |", "| --- | --- |"]
        lines += [f"| [`{s.name}`](#{s.anchor}) | {_cell(_prose(s.help))} |" for s in subs]
        lines.append("")
    positionals = [a for a in cmd.parser._actions if _visible(a) and not a.option_strings]
    options = [a for a in cmd.parser._actions if _visible(a) and a.option_strings]
    if positionals:
        lines += ["| argument | help |", "| --- | --- |"]
        for a in positionals:
            text = _action_text(a, cmd.parser.prog)
            lines.append(f"| {_code(_metavar(a))} | {_cell(text)} |")
        lines.append("")
    if options:
        lines += ["| option | value | default | help |", "| --- | --- | --- | --- |"]
        for a in options:
            text = _action_text(a, cmd.parser.prog)
            if isinstance(a, argparse._AppendAction) and "repeatable" not in text:
                text += " (repeatable)"
            if a.required:
                text += " (required)"
            names = ", ".join(_code(s) for s in a.option_strings)
            mv = _metavar(a)
            lines.append(f"| {names} | {_code(mv) if mv else ''} | {_default(a)} | {_cell(text)} |")
        lines.append("")
    return lines


def cli_reference(parser: argparse.ArgumentParser | None = None) -> str:
    """The Markdown reference of every command of ``parser`` (default: ``vk``'s): an index, then one section
    per command (heading id: the words joined by ``-``, e.g. ``#vk-kernel-train``), then the exit codes."""
    cmds = list(commands(parser))
    lines = ["| command | what it does |", "| --- | --- |"]
    lines += [f"| [`{c.name}`](#{c.anchor}) | {_cell(_prose(c.help))} |" for c in cmds[1:]]
    lines.append("")
    for cmd in cmds:
        lines += _command_section(cmd, min(2 + max(len(cmd.path) - 2, 0), 6))
    lines += _exit_section("##")
    return "\n".join(lines)


# --- the configs -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FieldRow:
    """One field of a config model: its dotted path from the kind's root (``terminal.alpha``; an item of a
    tuple of models as ``variants[].name``), the model it belongs to and its pydantic field."""

    path: str
    model: type[BaseModel]
    name: str
    info: FieldInfo


def _models_in(tp: object) -> list[type[BaseModel]]:
    """The config models inside an annotation (``X``, ``X | None``, ``tuple[X, ...]``, ``Annotated[X, ...]``)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    out: list[type[BaseModel]] = []
    for arg in typing.get_args(tp):
        if typing.get_origin(tp) is typing.Annotated and arg is not typing.get_args(tp)[0]:
            continue
        out += _models_in(arg)
    return out


def _is_sequence(tp: object) -> bool:
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _is_sequence(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType):
        return any(_is_sequence(a) for a in typing.get_args(tp))
    return origin in (tuple, list)


def config_fields(model: type[BaseModel], prefix: str = "") -> Iterator[FieldRow]:
    """Every field of ``model`` and, depth first after the field that holds it, of every model nested in it."""
    for name, info in model.model_fields.items():
        path = f"{prefix}{name}"
        yield FieldRow(path, model, name, info)
        for sub in dict.fromkeys(_models_in(info.annotation)):
            yield from config_fields(sub, f"{path}[]." if _is_sequence(info.annotation) else f"{path}.")


def _type(tp: object) -> str:
    """An annotation as short text: ``float``, ``int | None``, ``"a" | "b"``, ``tuple[float × 3]``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is type(None):
        return "null"
    if origin is typing.Annotated:
        return _type(args[0])
    if origin is typing.Literal:
        return " \\| ".join(json.dumps(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " \\| ".join(_type(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list[{_type(args[0])}]"
        if args and all(a == args[0] for a in args):
            return f"list[{_type(args[0])} × {len(args)}]"
        return "[" + ", ".join(_type(a) for a in args) + "]"
    if origin in (list, set, frozenset):
        return f"list[{_type(args[0])}]" if args else "list"
    if origin is dict:
        return "mapping"
    if tp is typing.Any:
        return "any"
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return f"[{tp.__name__}](#{anchor('model', tp.__name__)})"
    return getattr(tp, "__name__", str(tp))


def _bounds(metadata: list) -> list[str]:
    out = []
    metadata = [x for m in metadata for x in ([m, *m.metadata] if isinstance(m, FieldInfo) else [m])]
    for m in metadata:
        for attr, sym in (("ge", "≥"), ("gt", ">"), ("le", "≤"), ("lt", "<")):
            value = getattr(m, attr, None)
            if isinstance(m, (at.Ge, at.Gt, at.Le, at.Lt, at.Interval)) or hasattr(m, attr):
                if value is not None:
                    out.append(f"{sym} {value:g}" if isinstance(value, float) else f"{sym} {value}")
        for attr, label in (("min_length", "length ≥"), ("max_length", "length ≤"), ("multiple_of", "multiple of")):
            if (value := getattr(m, attr, None)) is not None:
                out.append(f"{label} {value}")
        if (pattern := getattr(m, "pattern", None)) is not None:
            out.append(f"matches {_code(pattern)}")
    return list(dict.fromkeys(out))


def _item_bounds(tp: object, depth: int = 0) -> list[str]:
    """Bounds of the parts of an annotation (the items of a tuple, the non-None side of an optional)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Annotated:
        own = _bounds(list(args[1:]))
        return own if depth else [*own, *_item_bounds(args[0], depth)]
    if origin in (typing.Union, types.UnionType):
        sides = [b for a in args for b in _item_bounds(a, depth)]
        return list(dict.fromkeys(sides))
    if origin is tuple:
        items = list(dict.fromkeys(b for a in args if a is not Ellipsis for b in _item_bounds(a, depth + 1)))
        return [f"each {b}" for b in items]
    return []


def _constraints(info: FieldInfo) -> str:
    return ", ".join(dict.fromkeys([*_bounds(info.metadata), *_item_bounds(info.annotation)]))


def _value(value: object) -> str:
    if isinstance(value, BaseModel):
        return "(see its fields)"
    if isinstance(value, tuple):
        value = list(value)
    if isinstance(value, float) and value.is_integer() and abs(value) >= 1e6:
        return _code(f"{value:g}")
    try:
        return _code(json.dumps(value))
    except TypeError:
        return _code(repr(value))


def _default_of(info: FieldInfo) -> str:
    if info.default_factory is not None:
        try:
            return _value(info.default_factory())  # type: ignore[call-arg]
        except TypeError:
            return "(computed)"
    if info.default is PydanticUndefined:
        return "**required**"
    return _value(info.default)


def _source_notes(model: type[BaseModel]) -> dict[str, str]:
    """Per field, an attribute docstring (a string right after the field) or a trailing ``# comment``."""
    try:
        source = textwrap.dedent(inspect.getsource(model))
    except (OSError, TypeError):
        return {}
    notes: dict[str, str] = {}
    lines = source.splitlines()
    body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
    for stmt, after in zip(body, [*body[1:], None], strict=True):
        if not isinstance(stmt, ast.AnnAssign) or not isinstance(stmt.target, ast.Name):
            continue
        name = stmt.target.id
        if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
            notes[name] = after.value.value
            continue
        line = lines[stmt.end_lineno - 1]  # type: ignore[operator]
        if "#" in line:
            comment = line.split("#", 1)[1].strip()
            if comment and not comment.startswith(("noqa", "fmt:", "type:")):
                notes[name] = comment
    return notes


_ABBREVIATIONS = ("Sec.", "eq.", "Eq.", "Fig.", "e.g.", "i.e.", "cf.", "vs.", "etc.", "approx.")


def _mentions(doc: str, name: str) -> str:
    """The sentences (or ``;`` clauses) of a model's docstring that name the field as ````name````."""
    text = " ".join(doc.split())
    parts: list[str] = []
    for part in re.split(r"(?<=[.;])\s+(?=[A-Z`(])", text):
        if parts and parts[-1].endswith(_ABBREVIATIONS):
            parts[-1] += " " + part
        else:
            parts.append(part)
    own = [p for p in parts if p.lstrip("(").startswith(f"``{name}``")]
    return " ".join(own or [p for p in parts if f"``{name}``" in p])


def _description(row: FieldRow, notes: dict[str, str]) -> str:
    info = row.info
    if info.description:
        return _prose(info.description)
    if row.name in notes:
        return _prose(notes[row.name])
    nested = _models_in(info.annotation)
    mentions = _mentions(_prose(row.model.__doc__), row.name)
    if mentions:
        return mentions
    if nested:
        return (_prose(nested[0].__doc__).split("\n\n")[0]).split("\n")[0]
    return ""


def _aliases(info: FieldInfo) -> str:
    alias = info.validation_alias
    names = [a for a in getattr(alias, "choices", [alias] if isinstance(alias, str) else []) if isinstance(a, str)]
    return ", ".join(_code(a) for a in names)


def _validators(model: type[BaseModel]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for dec in model.__pydantic_decorators__.field_validators.values():
        doc = (inspect.getdoc(dec.func) or "").split("\n")[0]
        for field in dec.info.fields:
            out.setdefault(field, []).append(doc or f"checked by `{dec.cls_var_name}`")
    return out


def _model_table(model: type[BaseModel], kind: str) -> list[str]:
    lines = ["| field | type | default | constraints | description |", "| --- | --- | --- | --- | --- |"]
    notes_of: dict[type, dict[str, str]] = {}
    checks_of: dict[type, dict[str, list[str]]] = {}
    for row in config_fields(model):
        notes = notes_of.setdefault(row.model, _source_notes(row.model))
        checks = checks_of.setdefault(row.model, _validators(row.model))
        description = _description(row, notes)
        if aliases := _aliases(row.info):
            description += f" (YAML keys: {aliases})"
        if row.info.exclude:
            description += " (not part of the config's hash or its saved copy)"
        constraint = _constraints(row.info)
        for check in checks.get(row.name, []):
            constraint = f"{constraint}; {check}" if constraint else check
        lines.append(
            f'| <span id="{anchor(kind, row.path)}"></span>`{row.path}` | {_type(row.info.annotation)} | '
            f"{_default_of(row.info)} | {_cell(constraint)} | {_cell(description)} |"
        )
    return lines


def _nested_models(model: type[BaseModel]) -> list[type[BaseModel]]:
    seen: dict[type[BaseModel], None] = {}
    for row in config_fields(model):
        for sub in _models_in(row.info.annotation):
            seen.setdefault(sub, None)
    return list(seen)


def config_reference(kinds: dict[str, type[BaseModel]] | None = None) -> str:
    """The Markdown reference of every config kind (default: :data:`vk.config.KINDS`): per kind, its presets,
    the model's docstring and one table of every field, nested ones by dotted path (heading id: the kind;
    row ids: ``<kind>-<path>``); then each nested model's own docstring (heading id ``model-<Name>``)."""
    from vk.config import presets

    if kinds is None:
        from vk.config import KINDS

        kinds = KINDS
    lines = ["| kind | model | presets (`experiments/<kind>/`) |", "| --- | --- | --- |"]
    for kind, model in kinds.items():
        names = ", ".join(_code(p) for p in presets(kind)) or "—"
        lines.append(f"| [{kind}](#{anchor(kind)}) | `{model.__name__}` | {names} |")
    lines.append("")
    nested_all: dict[type[BaseModel], str] = {}
    for kind, model in kinds.items():
        names = presets(kind)
        lines += [f"## {kind} {{#{anchor(kind)}}}", ""]
        lines += [f"Model: `{model.__module__}.{model.__name__}`. Presets: "
                  + (", ".join(_code(p) for p in names) if names else "none") + ".", ""]  # fmt: skip
        if doc := _prose(model.__doc__):
            lines += [doc, ""]
        lines += [*_model_table(model, kind), ""]
        for sub in _nested_models(model):
            nested_all.setdefault(sub, kind)
    if nested_all:
        lines += ["## Nested models {#nested-models}", ""]
        lines += ["The models that config fields hold; their fields are in the tables above, by dotted path.", ""]
        for sub, kind in nested_all.items():
            lines += [f"### {sub.__name__} {{#{anchor('model', sub.__name__)}}}", ""]
            lines += [f"`{sub.__module__}.{sub.__name__}`, first used by [{kind}](#{anchor(kind)}).", ""]
            if doc := _prose(sub.__doc__):
                lines += [doc, ""]
    return "\n".join(lines)
