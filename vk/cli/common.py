"""What every command group shares: argument types, option helpers, config overrides (``--set``), errors."""

from __future__ import annotations

import argparse
import sys
from typing import get_args

import numpy as np

from vk.config.mpc import TerminalKind
from vk.config.override import OverrideError, override_labelled, parse_value

__all__ = [
    "EXIT_CODES",
    "EXIT_MEANINGS",
    "JSON_HELP",
    "UsageError",
    "address_option",
    "command",
    "configured",
    "flight_configs",
    "json_option",
    "model_options",
    "out_option",
    "set_option",
    "tracking_option",
    "workers_option",
]


class UsageError(ValueError):
    """A command-line argument that is well-formed but not acceptable (exit code 2)."""


# --- argument types: a bad value is an argparse error (exit 2, the subcommand's usage) -------------


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def _nonnegative(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _fraction(text: str) -> float:
    value = _number(text)
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must lie in (0, 1), got {text!r}")
    return value


def _integer(minimum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {text!r}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


_count, _count0 = _integer(1), _integer(0)


def _override(cfg, options: dict[str, tuple[str, object]]):
    """``cfg`` with fields replaced, ``{option: (dotted field path, value)}``; None values are skipped.

    A value the config refuses is a :class:`UsageError` naming the option the user typed.
    """
    return _replace(cfg, [(opt, path, value) for opt, (path, value) in options.items() if value is not None])


def _replace(cfg, changes: list[tuple[str, str, object]]):
    """``cfg`` with ``(option, dotted field path, value)`` applied in order (a later one wins).  A path the
    config lacks, or a value it refuses, is a :class:`UsageError` naming the option."""
    try:
        return override_labelled(cfg, changes)
    except OverrideError as exc:
        raise UsageError(str(exc)) from None


# --- --set KEY=VALUE: any field of a command's config ------------------------------------------------


def _assignment(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. ocp.dt=0.02), got {text!r}")
    return key.strip(), value


_assignment.__name__ = "KEY=VALUE"


def _yaml_value(key: str, text: str):
    try:
        return parse_value(f"--set {key}", text)
    except OverrideError as exc:
        raise UsageError(str(exc)) from None


def _sets(args: argparse.Namespace) -> list[tuple[str, str, object]]:
    """``(option, key, value)`` of every ``--set KEY=VALUE``, values parsed as YAML."""
    return [(f"--set {key}", key, _yaml_value(key, text)) for key, text in getattr(args, "set", None) or []]


def configured(cfg, args: argparse.Namespace, options: dict[str, tuple[str, object]] | None = None, prefix=None):
    """``cfg`` with the command's ``--set`` (keys under ``prefix.``, that part removed, when given), then its
    shorthand options ``{option: (dotted field path, value)}`` (None: not given) applied; a shorthand wins."""
    changes = []
    for option, key, value in _sets(args):
        if prefix is None:
            changes.append((option, key, value))
        elif key.startswith(prefix + "."):
            changes.append((option, key[len(prefix) + 1 :], value))
    changes += [(opt, path, value) for opt, (path, value) in (options or {}).items() if value is not None]
    return _replace(cfg, changes)


def check_set_prefixes(args: argparse.Namespace, prefixes: tuple[str, ...]) -> None:
    """Every ``--set`` key starts with one of ``prefixes`` (the config it changes)."""
    for option, key, _ in _sets(args):
        head = key.split(".")[0]
        if head not in prefixes or "." not in key:
            names = ", ".join(f"{p}." for p in prefixes)
            raise UsageError(f"{option}: the key starts with the config it changes: {names} (e.g. {prefixes[0]}.name)")


def flight_configs(args: argparse.Namespace, plant: bool = True):
    """(scenario, mpc, plant or None) of a flight command: loaded, ``--set scenario.* / mpc.* / plant.*``
    applied, then ``--terminal`` and ``--model``."""
    from vk.config import load_mpc, load_plant, load_scenario
    from vk.service.flight import with_terminal

    check_set_prefixes(args, ("scenario", "mpc", "plant") if plant else ("scenario", "mpc"))
    scenario = configured(load_scenario(args.scenario), args, prefix="scenario")
    mpc = with_terminal(configured(load_mpc(args.mpc), args, prefix="mpc"), args.terminal, args.model)
    label = set_label(args, "scenario.duration", f"--scenario {args.scenario}: duration")
    check_duration(scenario.duration, mpc.ts, label)
    return scenario, mpc, configured(load_plant(args.plant), args, prefix="plant") if plant else None


def set_label(args: argparse.Namespace, key: str, otherwise: str) -> str:
    """How the user named the field ``key``: ``--set KEY`` when they set it (the last one), else ``otherwise``."""
    labels = [option for option, k, _ in _sets(args) if k == key]
    return labels[-1] if labels else otherwise


def check_duration(duration: float, ts: float, label: str, step: str = "mpc.ts") -> None:
    """A flight (or an episode's budget) of ``duration`` s lasts at least one control step of ``ts`` s."""
    if duration < ts:
        raise UsageError(f"{label}: {duration:g} s is shorter than one control step ({step} = {ts:g} s): nothing "
                         f"would be flown; give at least {ts:g} s")  # fmt: skip


def _unit_direction(d, option: str = "--d") -> np.ndarray:
    """The twist direction d / ||d|| (every tool that takes d normalises it; d = 0 is refused)."""
    d = np.asarray(d, dtype=float)
    norm = np.linalg.norm(d)
    if not norm > 0:
        raise UsageError(f"{option}: the twist direction must be non-zero")
    return d / norm


def out_option(c: argparse.ArgumentParser, kind: str, text: str, resume: str | None = None, what: str = "run",
               **kwargs) -> None:  # fmt: skip
    """``--out``, checked before the command does any work (``vk.cli._preflight``): a ``kind="file"`` that
    exists, a folder that is a file or holds anything but the command's own run (its ``resume`` marker file),
    is refused with exit code 1 and nothing written."""
    if kind == "file":
        rule = "never overwritten: an existing file is refused (exit 1)"
    elif resume is None:
        rule = (f"a new or empty folder: one that holds anything is refused (exit 1, nothing written; a {what} "
                "never resumes)")  # fmt: skip
    else:
        rule = (f"a new or empty folder, or the folder of this same {what} (its {resume}) to resume it; one that "
                f"holds anything else, or another {what}, is refused (exit 1, nothing written)")  # fmt: skip
    c.add_argument("--out", metavar="FILE" if kind == "file" else "DIR", help=f"{text}; {rule}", **kwargs)
    c.set_defaults(out_is=kind, out_resume=resume, out_what=what)


def _presets(kind: str, default: str | None = None) -> str:
    from vk.config import presets

    names = ", ".join(presets(kind)) or "none"
    return f"{kind} preset ({names}) or YAML file" + (f" (default: {default})" if default else "")


JSON_HELP = "print the result as JSON (keys: see the README's CLI section)"


#: what each exit code of a command means (``vk <command> --help`` ends with them; ``vk.cli.main`` returns them;
#: the errors that map to 1, 2 and 3 are ``vk.cli.ERRORS``)
EXIT_MEANINGS: dict[int, str] = {
    0: "done",
    1: "the command could not do it (an --out that exists or is not empty: nothing written; a file that is "
    "missing; a value the command refuses)",
    2: "bad input (an option, a config or --set value, an input file or a damaged dataset manifest, a malformed "
    "--address or --tracking-uri, an unknown model reference)",
    3: "the Ray cluster or the MLflow tracking server does not answer (checked before anything is written)",
    141: "the output pipe closed (e.g. `| head`; nothing printed)",
}
EXIT_CODES = "exit codes: " + "; ".join(f"{code} {text}" for code, text in EXIT_MEANINGS.items())


def command(parent, name: str, func, text: str) -> argparse.ArgumentParser:
    # argparse %-formats a subcommand's help in its parent's listing (not the description): "95 % intervals"
    # would read as a "% i" conversion and crash ``vk kernel -h``
    c = parent.add_parser(name, help=text.replace("%", "%%"), description=text, epilog=EXIT_CODES)
    c.set_defaults(func=func, command_parser=c)
    return c


def json_option(c: argparse.ArgumentParser, always: bool = False) -> None:
    c.add_argument("--json", action="store_true", help="accepted for uniformity: the output is JSON anyway"
                   if always else JSON_HELP)  # fmt: skip


def set_option(c: argparse.ArgumentParser, keys: str, example: str) -> None:
    c.add_argument(
        "--set",
        action="append",
        type=_assignment,
        metavar="KEY=VALUE",
        help=f"override {keys}, e.g. {example} (a dotted field path; the value is YAML: 25, 0.02, 2e-2, true, [1, 2], "
        "text); repeatable; the command's own options (--workers, --dt, ...) win over --set of the same field",
    )


def model_options(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--model",
        metavar="REF",
        help="kernel: a kernel folder, 'shipped', 'shipped-ipopt', runs:/<run_id>, models:/<name>@<alias> or "
        "models:/<name>/<version> (default: the config's, else the shipped kernel)",
    )
    tracking_option(c)


def tracking_option(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--tracking-uri",
        metavar="URI",
        help="MLflow tracking URI: sqlite:///PATH, http(s)://HOST[:PORT], postgresql:// / mysql:// / mssql://HOST/DB "
        "or databricks (default: the config's mlflow.tracking_uri, else MLFLOW_TRACKING_URI, else "
        "sqlite:///mlflow.db in the working folder); another form is exit 2, a server that does not answer within "
        "VK_CONNECT_TIMEOUT_S (5 s) exit 3, both before anything is written",
    )


def address_option(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--address",
        metavar="RAY",
        help="Ray address host:6379 (the cluster's GCS), ray://host:port, or 'auto' for the cluster started on this "
        "machine (default: RAY_ADDRESS, else a new local Ray); another form is exit 2, a cluster that does not "
        "answer within VK_CONNECT_TIMEOUT_S (5 s) exit 3, both before anything is written",
    )


def workers_option(c: argparse.ArgumentParser) -> None:
    c.add_argument("--workers", type=_count, metavar="N", help="Ray workers (default: the config's, else all CPUs)")


#: every terminal kind (``TerminalConfig.kind``)
TERMINAL_KINDS = get_args(TerminalKind)


def flight_options(c: argparse.ArgumentParser) -> None:
    c.add_argument("--scenario", default="paper", help=_presets("scenario", "paper"))
    c.add_argument("--mpc", default="paper", help=_presets("mpc", "paper"))
    c.add_argument("--terminal", choices=TERMINAL_KINDS, help="override the MPC's terminal.kind")
    model_options(c)


def _fail(args: argparse.Namespace, exc: Exception, code: int) -> int:
    """The error as argparse prints its own: the subcommand's usage, then ``vk <command>: error: ...``."""
    parser = getattr(args, "command_parser", None)
    if parser is not None and code == 2:
        parser.print_usage(sys.stderr)
    prog = parser.prog if parser is not None else "vk"
    print(f"{prog}: error: {exc}", file=sys.stderr)
    return code
