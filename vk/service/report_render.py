"""A report as Markdown and as one standalone HTML page, from a list of blocks.

A block is ``(h1|h2|h3|p|pre, text)``, ``("table", head, rows)`` or ``("img", png name)``; a table cell is a
value or ``(text, png name)``, a link to that figure.  :func:`render_report` writes the blocks as Markdown
(``report.md``: pipe tables, images and links by file name) and converts that Markdown to HTML with
Python-Markdown (``report.html``): raw HTML in the text is shown as text (escaped), every image is embedded
as a ``data:`` URI in a ``<figure>`` whose id is its file name, and a link to a figure points at that id,
so the page needs no other file.
"""

from __future__ import annotations

import base64
import html
import math
import xml.etree.ElementTree as etree
from pathlib import Path
from typing import Any

import markdown
from markdown.extensions import Extension
from markdown.treeprocessors import Treeprocessor

__all__ = ["format_number", "format_rate", "render_report"]

_HEADINGS = {"h1": "# ", "h2": "## ", "h3": "### "}
_STYLE = (
    "body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
    "td,th{border:1px solid #bbb;padding:2px 6px;font-size:90%}img{max-width:100%}"
)


def format_rate(entry: dict | None) -> str:
    """``12.5 % [8.1, 18.9]`` from ``{"rate": 0.125, "ci95": [0.081, 0.189]}`` (rates as fractions)."""
    if not entry or entry.get("rate") is None:
        return "–"
    lo, hi = entry.get("ci95") or (float("nan"), float("nan"))
    return f"{100 * entry['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def format_number(x: Any, fmt: str = ".3f") -> str:
    """``x`` formatted with ``fmt``; ``–`` for None and non-finite numbers, ``str(x)`` for non-numbers."""
    try:
        return "–" if x is None or not math.isfinite(float(x)) else format(float(x), fmt)
    except (TypeError, ValueError):
        return str(x)


def _target(name: str) -> str:
    """A link destination: in angle brackets when the file name holds white space."""
    return f"<{name}>" if any(c.isspace() for c in name) else name


def _cell(c: Any) -> str:
    text = str(c[0] if isinstance(c, tuple) else c).replace("|", "\\|").replace("\n", " ")
    return f"[{text}]({_target(c[1])})" if isinstance(c, tuple) else text


def _markdown(blocks: list[tuple]) -> str:
    out = []
    for kind, *rest in blocks:
        if kind == "table":
            head, rows = rest
            lines = [head, ["---"] * len(head), *rows]
            out.append("\n".join("| " + " | ".join(map(_cell, row)) + " |" for row in lines))
        elif kind == "img":
            out.append(f"![{rest[0]}]({_target(rest[0])})")
        elif kind == "pre":
            out.append(f"```\n{rest[0]}\n```")
        else:
            out.append(_HEADINGS.get(kind, "") + rest[0])
    return "\n\n".join(out) + "\n"


class _EmbedFigures(Treeprocessor):
    """Each paragraph that is one image of ``images`` becomes ``<figure id=name>`` with the PNG as a data URI
    and the name as its caption; each link to such an image points at its figure."""

    def __init__(self, md: markdown.Markdown, images: dict[str, Path]):
        super().__init__(md)
        self.images = images

    def run(self, root: etree.Element) -> None:
        for parent in list(root.iter()):
            for i, child in enumerate(list(parent)):
                img = child[0] if child.tag == "p" and len(child) == 1 else None
                if img is None or img.tag != "img" or (child.text or "").strip() or (img.tail or "").strip():
                    continue
                name = img.get("src", "")
                if name not in self.images:
                    continue
                data = base64.b64encode(self.images[name].read_bytes()).decode("ascii")
                figure = etree.Element("figure", {"id": name})
                # the <img> goes through the raw-HTML stash: Python-Markdown's serializer would sort its attributes
                alt = html.escape(img.get("alt", ""), quote=True)
                figure.text = self.md.htmlStash.store(f'<img src="data:image/png;base64,{data}" alt="{alt}">')
                etree.SubElement(figure, "figcaption").text = name
                figure.tail = child.tail
                parent[i] = figure
        for a in root.iter("a"):
            if a.get("href") in self.images:
                a.set("href", "#" + a.get("href"))


class _ReportExtension(Extension):
    """Text, never raw HTML (Python-Markdown's raw-HTML block and inline handlers removed), and the figures
    embedded (:class:`_EmbedFigures`)."""

    def __init__(self, images: dict[str, Path]):
        super().__init__()
        self.images = images

    def extendMarkdown(self, md: markdown.Markdown) -> None:
        md.preprocessors.deregister("html_block")
        md.inlinePatterns.deregister("html")
        md.treeprocessors.register(_EmbedFigures(md, self.images), "vk_embed_figures", 15)


def render_report(blocks: list[tuple], images: dict[str, Path], title: str = "Evaluation report") -> tuple[str, str]:
    """(Markdown, standalone HTML page) of ``blocks``; ``images``: png name -> file, embedded in the page."""
    md = _markdown(blocks)
    body = markdown.markdown(md, extensions=["tables", "fenced_code", _ReportExtension(images)], output_format="html")
    head = f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>{title}</title><style>{_STYLE}</style>'
    return md, f"{head}</head><body>\n{body}\n</body></html>\n"
