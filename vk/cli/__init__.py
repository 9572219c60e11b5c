"""The ``vk`` command line: thin shells over the library and the service layer.

One module per command group, its parser beside its handlers, each with ``add_parser(sub)``:
:mod:`vk.cli.flight` (run, simulate, scene), :mod:`vk.cli.geometry` (box, platform, layouts),
:mod:`vk.cli.vboc` (generate, vboc), :mod:`vk.cli.kernel` (train, kernel), :mod:`vk.cli.evaluate`
(evaluate, report, pipeline), :mod:`vk.cli.bench` (bench) and :mod:`vk.cli.setup` (setup); what they
share is in :mod:`vk.cli.common`.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
from collections.abc import Sequence

from vk.cli import bench, docs, evaluate, flight, geometry, kernel, setup, vboc
from vk.cli.common import EXIT_CODES, JSON_HELP, UsageError, _fail
from vk.config import ConfigError
from vk.service.models import ModelRefError
from vk.service.outputs import MalformedAddress
from vk.service.pipeline import NoChampion
from vk.service.predict import InputFileError
from vk.service.reach import Unreachable
from vk.viability.kernel import KernelFormatError

__all__ = ["ERRORS", "JSON_HELP", "UsageError", "main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vk", description="Safe flight by learned viability kernels.", epilog=EXIT_CODES)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # the order of `vk --help`
    flight.add_parser(sub)
    geometry.add_parser(sub)
    vboc.add_parser(sub, ("generate",))
    kernel.add_parser(sub, ("train",))
    evaluate.add_parser(sub)
    kernel.add_parser(sub, ("kernel",))
    vboc.add_parser(sub, ("vboc",))
    bench.add_parser(sub)
    setup.add_parser(sub)
    docs.add_parser(sub)
    return p


def _preflight(args: argparse.Namespace) -> None:
    """What every command checks before it does any work (nothing written yet): the Ray address and the
    tracking URI are well formed (exit 2), ``--out`` is new, empty or the command's own run to resume (exit 1,
    :func:`vk.service.outputs.check_output`), the Ray cluster answers (exit 3)."""
    from vk.service.outputs import check_output, check_ray, ray_address_form, ray_source, tracking_uri_form

    address, source = ray_source(getattr(args, "address", None)) if hasattr(args, "address") else (None, "")
    if address is not None:
        ray_address_form(address, source)
    if getattr(args, "tracking_uri", None):
        tracking_uri_form(args.tracking_uri, "--tracking-uri")
    out = getattr(args, "out", None)
    if out:
        check_output(out, "--out", getattr(args, "out_is", "folder"), getattr(args, "out_resume", None),
                     getattr(args, "out_what", "run"))  # fmt: skip
    if address is not None:
        check_ray(address, source)


#: the errors a command ends with, and the exit code of each (:data:`vk.cli.common.EXIT_MEANINGS`); the first
#: that matches wins, anything else is a bug and ends in a traceback
ERRORS: tuple[tuple[int, tuple[type[BaseException], ...]], ...] = (
    (2, (ConfigError, UsageError, ModelRefError, KernelFormatError, InputFileError, NoChampion, MalformedAddress)),
    (3, (Unreachable,)),  # the cluster or the tracking server does not answer
    (1, (ValueError, FileExistsError, FileNotFoundError, NotADirectoryError, IsADirectoryError)),
)

#: the exit code of a command whose output pipe was closed (``vk layouts FILE | head``): 128 + SIGPIPE, as a
#: process the signal ended; nothing is printed
EXIT_BROKEN_PIPE = 141


def _quiet_stdout() -> None:
    """Point stdout at /dev/null: the interpreter's last flush of a closed pipe then raises nothing."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):  # stdout without a file (a test)
        pass


def _flush_stdout() -> None:
    """Flush stdout now; a closed pipe ends the command quietly with :data:`EXIT_BROKEN_PIPE`."""
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        _quiet_stdout()
        raise SystemExit(EXIT_BROKEN_PIPE) from None


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``vk ARGV``; the exit code is one of :data:`vk.cli.common.EXIT_MEANINGS` (the errors behind 1, 2 and 3:
    :data:`ERRORS`)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit:  # --help, or argparse's own usage error: printed, then exit
        _flush_stdout()
        raise
    except BrokenPipeError:  # `vk --help | head`
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    try:
        _preflight(args)
        code = args.func(args)
        sys.stdout.flush()  # a closed pipe fails here, not in the interpreter's last flush
        return code
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    except Exception as exc:
        for code, kinds in ERRORS:
            if isinstance(exc, kinds):
                return _fail(args, exc, code)
        raise


if __name__ == "__main__":
    sys.exit(main())
