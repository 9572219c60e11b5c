"""The ``vk`` command line: thin shells over the library and the service layer.

One module per command group, its parser beside its handlers, each with ``add_parser(sub)``:
:mod:`vk.cli.flight` (run, simulate, scene), :mod:`vk.cli.geometry` (box, platform, layouts),
:mod:`vk.cli.vboc` (generate, vboc), :mod:`vk.cli.kernel` (train, kernel), :mod:`vk.cli.evaluate`
(evaluate, report, pipeline), :mod:`vk.cli.bench` (bench) and :mod:`vk.cli.setup` (setup); what they
share is in :mod:`vk.cli.common`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from vk.cli import bench, evaluate, flight, geometry, kernel, setup, vboc
from vk.cli.common import JSON_HELP, UsageError, _fail
from vk.config import ConfigError
from vk.service.models import ModelRefError
from vk.service.pipeline import NoChampion
from vk.service.predict import InputFileError
from vk.service.reach import Unreachable
from vk.viability.kernel import KernelFormatError

__all__ = ["JSON_HELP", "UsageError", "main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vk", description="Safe flight by learned viability kernels.")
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
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from pathlib import Path

    args = _parser().parse_args(argv)
    try:
        out = getattr(args, "out", None)
        if out and getattr(args, "out_is", "folder") == "folder" and Path(out).exists() and not Path(out).is_dir():
            raise FileExistsError(f"--out {out}: is a file, not a folder (never overwritten); choose another path")
        return args.func(args)
    except (ConfigError, UsageError, ModelRefError, KernelFormatError, InputFileError, NoChampion) as exc:
        return _fail(args, exc, 2)
    except Unreachable as exc:  # the cluster or the tracking server does not answer
        return _fail(args, exc, 3)
    except (ValueError, FileExistsError, FileNotFoundError, NotADirectoryError, IsADirectoryError) as exc:
        return _fail(args, exc, 1)


if __name__ == "__main__":
    sys.exit(main())
