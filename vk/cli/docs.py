"""``vk docs results`` (a results page of the docs site from an evaluation result folder) and ``vk docs index``
(:mod:`vk.service.docs_results`)."""

from __future__ import annotations

import argparse
import json

from vk.cli.common import command, json_option

__all__ = ["add_parser"]


def _megabytes(text: str) -> int:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of MB, got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return round(value * 1e6)


_megabytes.__name__ = "MB"


def _name(text: str) -> str:
    from vk.service.docs_results import page_name

    try:
        return page_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--name ")) from None


_name.__name__ = "page name"


def _cmd_results(args: argparse.Namespace) -> int:
    from vk.service.docs_results import write_result_page

    done = write_result_page(
        args.result_dir,
        args.name,
        docs_dir=args.docs_dir,
        title=args.title,
        command=args.produced_by,
        force=args.force,
        image_budget=args.image_budget,
    )
    if args.json:
        print(json.dumps(done.as_dict(), indent=2))
        return 0
    figures = [f for f in done.copied if f != "config.json"]
    print(f"wrote {done.page} ({len(figures)} figures, {done.image_bytes / 1e6:.2f} MB, in {done.assets})")
    if done.skipped:
        n = len(done.skipped)
        what = "1 figure over the image budget stays" if n == 1 else f"{n} figures over the image budget stay"
        print(f"  {what} in the result folder")
    print(f"wrote {done.index}")
    return 0


def _cmd_index(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vk.service.docs_results import write_index

    index = write_index(Path(args.docs_dir) / "results")
    print(json.dumps({"index": str(index)}) if args.json else f"wrote {index}")
    return 0


def add_parser(sub) -> None:
    docs = sub.add_parser("docs", help="the docs site's generated pages: results pages from result folders")
    dsub = docs.add_subparsers(dest="docs", required=True, metavar="WHAT")
    r = command(
        dsub,
        "results",
        _cmd_results,
        "write docs/results/NAME.md from an evaluation result folder (report.md, summary.json, config.json, "
        "code_version.txt, figures), its figures into docs/results/NAME/, and the results index",
    )
    r.add_argument("result_dir", metavar="RESULT_DIR", help="an evaluation result folder (vk evaluate --out)")
    r.add_argument(
        "--name", required=True, type=_name, help="the page's file name under docs/results/ (lower case, - and _)"
    )
    r.add_argument("--title", help="the page's title (default: 'Results: <config name>')")
    r.add_argument(
        "--produced-by",
        metavar="COMMAND",
        help="the command that produced the folder, as shown on the page (default: derived from config.json)",
    )
    r.add_argument("--docs-dir", default="docs", metavar="DIR", help="the docs folder (default: docs)")
    r.add_argument(
        "--image-budget",
        type=_megabytes,
        default="0.8",
        metavar="MB",
        help="MB of figures to copy, in the report's order, after compression, up to the first that does not fit; "
        "the rest stay in the result folder (default: 0.8)",
    )
    r.add_argument(
        "--force", action="store_true", help="replace a page this command generated before (never a hand-written one)"
    )
    json_option(r)
    i = command(dsub, "index", _cmd_index, "write docs/results/index.md: the list of the results pages")
    i.add_argument("--docs-dir", default="docs", metavar="DIR", help="the docs folder (default: docs)")
    json_option(i)
