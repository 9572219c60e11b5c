"""Results pages of the docs site, generated from evaluation result folders (``vk docs results``).

An evaluation writes a result folder (:func:`vk.service.eval_report.write_report`): ``report.md`` with
its PNG figures, ``summary.json``, ``config.json`` and ``code_version.txt``.  :func:`write_result_page`
turns one into ``docs/results/<name>.md``: a header that says it is generated, by which command, from
which folder, config and code version, then the report itself, its figures copied (downscaled and
palette-compressed, within an image budget) into ``docs/results/<name>/`` and its links to files
that were not copied turned into plain text, so that the strict site build finds no broken link.
:func:`write_index` (called after every page) lists the generated pages in ``docs/results/index.md``.

A page is never pasted or edited by hand: its front matter says ``generated_by: vk docs results``, an
existing page is replaced only with ``force`` and only when it was generated, and anything else under
``docs/results/`` is refused.
"""

from __future__ import annotations

import io
import json
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import yaml

__all__ = [
    "GENERATED_BY",
    "IMAGE_BUDGET",
    "INDEX",
    "PageInfo",
    "ResultPage",
    "page_name",
    "read_front_matter",
    "result_pages",
    "write_index",
    "write_result_page",
]

#: The front-matter mark of a generated page (and of the generated index).
GENERATED_BY = "vk docs results"
#: The index page of ``docs/results/``.
INDEX = "index.md"
#: Bytes of figures one page may copy (after compression); the rest stay in the result folder.
IMAGE_BUDGET = 800_000
#: Figures wider than this (pixels) are downscaled, unless that would leave them lower than MIN_HEIGHT.
MAX_WIDTH = 1400
MIN_HEIGHT = 400

_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")
_LINK = re.compile(r"(!?)\[([^\]\n]*)\]\(([^)\s]+)\)")
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".gif", ".svg", ".webp")


@dataclass(frozen=True)
class PageInfo:
    """A page under ``docs/results/``: its file, its title and its front matter."""

    path: Path
    title: str
    meta: dict = field(default_factory=dict)

    @property
    def generated(self) -> bool:
        return self.meta.get("generated_by") == GENERATED_BY


@dataclass(frozen=True)
class ResultPage:
    """What :func:`write_result_page` wrote: the page, its figure folder, the figures copied and skipped."""

    page: Path
    assets: Path
    title: str
    command: str
    code_version: str
    copied: list[str]
    skipped: list[str]
    image_bytes: int
    index: Path

    def as_dict(self) -> dict:
        return {
            "page": str(self.page),
            "assets": str(self.assets),
            "title": self.title,
            "command": self.command,
            "code_version": self.code_version,
            "copied": self.copied,
            "skipped": self.skipped,
            "image_bytes": self.image_bytes,
            "index": str(self.index),
        }


# --- reading pages -------------------------------------------------------------------------------------


def read_front_matter(text: str) -> tuple[dict, str]:
    """``(front matter, body)`` of a Markdown page (``{}`` and the text when it has none)."""
    if text.startswith("---\n"):
        end = text.find("\n---\n", 4)
        if end >= 0:
            try:
                meta = yaml.safe_load(text[4:end]) or {}
            except yaml.YAMLError:
                meta = {}
            if isinstance(meta, dict):
                return meta, text[end + 5 :]
    return {}, text


def _page_info(path: Path) -> PageInfo:
    meta, body = read_front_matter(path.read_text(encoding="utf-8"))
    title = meta.get("title")
    if not title:
        heading = re.search(r"^# (.+)$", body, flags=re.M)
        title = heading.group(1).strip() if heading else path.stem
    return PageInfo(path, str(title), meta)


def result_pages(results_dir: str | Path) -> list[PageInfo]:
    """The pages of ``results_dir`` other than the index, by file name (none when it does not exist)."""
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        return []
    return [_page_info(p) for p in sorted(results_dir.glob("*.md")) if p.name != INDEX]


# --- the page ------------------------------------------------------------------------------------------


def _read_json(path: Path) -> dict:
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    return data if isinstance(data, dict) else {}


def _code_version(folder: Path, summary: dict) -> str:
    path = folder / "code_version.txt"
    if path.is_file() and (text := path.read_text(encoding="utf-8").strip()):
        return text
    return str(summary.get("code_version") or "unknown")


def _preset_differences(config: dict) -> tuple[bool, list[str]]:
    """Whether the config's name is an eval preset, and the top-level fields in which the recorded config
    differs from that preset as it is now."""
    from vk.config import ConfigError, load_eval, presets

    name = config.get("name")
    if not isinstance(name, str) or name not in presets("eval"):
        return False, []
    try:
        preset = load_eval(name).model_dump(mode="json")
    except ConfigError:
        return True, ["(the preset no longer loads)"]
    return True, [k for k in config if preset.get(k) != config[k]]


def _produced_by(config: dict, command: str | None) -> list[str]:
    """The header lines that say which command and config produced the result."""
    name = config.get("name")
    if command:
        return [f"| produced by | {_code(command)} |"]
    if not config:
        return ["| produced by | `vk evaluate` (the folder records no config.json) |"]
    is_preset, diffs = _preset_differences(config)
    if is_preset and not diffs:
        return [f"| produced by | {_code(f'vk evaluate --config {name}')} (the preset as it is now) |"]
    note = f"the recorded config `{name}`"
    if is_preset:
        note += f", which differs from today's preset `{name}` in: {', '.join(diffs)}"
    return [f"| produced by | `vk evaluate` with {note}; rerun it with `vk evaluate --config config.json` |"]


def _code(text: str) -> str:
    return f"``{text}``" if "`" in text else f"`{text}`"


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", name)


def _compressed(path: Path) -> bytes:
    """A PNG figure for the site: on white, at most MAX_WIDTH wide (unless it would be lower than MIN_HEIGHT),
    in a 256-colour palette.  Other formats are copied as they are."""
    if path.suffix.lower() != ".png":
        return path.read_bytes()
    from PIL import Image

    with Image.open(path) as im:
        im.load()
        rgba = im.convert("RGBA")
    flat = Image.new("RGB", rgba.size, "white")
    flat.paste(rgba, mask=rgba.getchannel("A"))
    w, h = flat.size
    scale = min(1.0, MAX_WIDTH / w)
    scale = max(scale, min(1.0, MIN_HEIGHT / h))
    if scale < 1.0:
        flat = flat.resize((max(1, round(w * scale)), max(1, round(h * scale))), Image.Resampling.LANCZOS)
    palette = flat.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    out = io.BytesIO()
    palette.save(out, "PNG", optimize=True)
    data = out.getvalue()
    original = path.read_bytes()
    return data if len(data) < len(original) or scale < 1.0 else original


def _is_local(target: str) -> bool:
    return not (target.startswith(("#", "/")) or re.match(r"^[a-z][a-z0-9+.-]*:", target, flags=re.I))


def page_name(name: str) -> str:
    """``name`` if it can name a results page (lower-case letters, digits, ``-``, ``_``; not ``index``), else a
    :class:`ValueError` that says what a name is."""
    if not _NAME.match(name) or name == Path(INDEX).stem:
        raise ValueError(
            f"--name {name!r}: a page name is lower-case letters, digits, '-' and '_', starting with a letter or "
            f"digit, and not {Path(INDEX).stem!r}"
        )
    return name


def _refuse_clobber(page: Path, assets: Path, force: bool) -> None:
    if page.exists():
        if not page.is_file():
            raise FileExistsError(f"{page}: exists and is not a file; remove it or choose another --name")
        if not _page_info(page).generated:
            raise FileExistsError(
                f"{page}: exists and was not generated by `{GENERATED_BY}` (never overwritten); choose another --name"
            )
        if not force:
            raise FileExistsError(f"{page}: exists (a generated results page); pass --force to generate it again")
    if assets.exists():
        if not assets.is_dir():
            raise FileExistsError(f"{assets}: exists and is not a folder; remove it or choose another --name")
        if not page.exists() and any(assets.iterdir()):
            raise FileExistsError(f"{assets}: holds files but {page} does not exist (never overwritten); remove it")
        if page.exists() and not force:
            raise FileExistsError(f"{assets}: exists; pass --force to generate the page again")


def _rewrite(body: str, folder: Path, name: str, budget: int) -> tuple[str, dict[str, bytes], list[str]]:
    """The report's Markdown with local links rewritten; the figures to copy (file name -> bytes) and those
    skipped for the budget, in order of first appearance."""
    targets = []
    for m in _LINK.finditer(body):
        target = m.group(3)
        if _is_local(target) and target.lower().endswith(_IMAGE_SUFFIXES) and (folder / target).is_file():
            targets.append(target)
    keep: dict[str, bytes] = {}
    skipped: list[str] = []
    used = 0
    for target in dict.fromkeys(targets):  # the report's first figures, in order, until the budget is spent
        data = _compressed(folder / target) if not skipped else b""
        if not skipped and used + len(data) <= budget:
            keep[target] = data
            used += len(data)
        else:
            skipped.append(target)

    def link(m: re.Match) -> str:
        bang, label, target = m.groups()
        if not _is_local(target):
            return m.group(0)
        if target in keep:
            return f"{bang}[{label}]({name}/{_safe_name(target)})"
        if bang:
            return f"*Figure `{target}`: in the result folder (not copied to the site).*"
        return label

    return _escape_brackets(_LINK.sub(link, body)), {_safe_name(t): d for t, d in keep.items()}, skipped


_CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1")


def _escape_brackets(text: str) -> str:
    """Square brackets and tag-like ``<`` of the prose escaped (outside code and links): ``[s] [95 % CI]`` in a
    table header is text, not a reference link for Markdown or the docs' cross-references, and ``<variant>``
    is text, not an HTML tag."""

    def escape(text: str) -> str:
        return re.sub(r"<(?=[A-Za-z/!?])", "&lt;", text.replace("[", "\\[").replace("]", "\\]"))

    def prose(segment: str) -> str:
        out, last = [], 0
        for m in _LINK.finditer(segment):
            out += [escape(segment[last : m.start()]), m.group(0)]
            last = m.end()
        out.append(escape(segment[last:]))
        return "".join(out)

    lines, fenced = [], False
    for line in text.split("\n"):
        if line.lstrip().startswith(("```", "~~~")):
            fenced = not fenced
            lines.append(line)
            continue
        if fenced:
            lines.append(line)
            continue
        parts, last = [], 0
        for m in _CODE_SPAN.finditer(line):
            parts += [prose(line[last : m.start()]), m.group(0)]
            last = m.end()
        parts.append(prose(line[last:]))
        lines.append("".join(parts))
    return "\n".join(lines)


def _drop_title(body: str) -> str:
    """The report without its own ``# `` title (the page has its own)."""
    lines = body.lstrip("\n").splitlines()
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    return "\n".join(lines).strip("\n") + "\n"


def _yaml_quote(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)


def write_result_page(
    result_dir: str | Path,
    name: str,
    docs_dir: str | Path = "docs",
    title: str | None = None,
    command: str | None = None,
    force: bool = False,
    image_budget: int = IMAGE_BUDGET,
) -> ResultPage:
    """Write ``<docs_dir>/results/<name>.md`` from the evaluation result folder ``result_dir``, its figures into
    ``<docs_dir>/results/<name>/``, and the index (:func:`write_index`).

    ``title``: the page's title (default: the config's name); ``command``: the command that produced the
    folder, as shown (default: derived from ``config.json``); ``image_budget``: bytes of figures to copy, in
    the report's order, after compression, up to the first that does not fit (that one and the rest are named
    in the page, left in the folder).
    Refuses (:class:`FileExistsError`, naming the file) an existing page unless ``force``, and a page that
    was not generated even then; a folder without ``report.md`` is a :class:`FileNotFoundError`.
    """
    page_name(name)
    folder = Path(result_dir)
    if not folder.is_dir():
        raise NotADirectoryError(f"{folder}: not a result folder (no such folder)")
    report = folder / "report.md"
    if not report.is_file():
        raise FileNotFoundError(f"{report}: no report.md (not an evaluation result folder, or its report not written)")
    if image_budget < 0:
        raise ValueError(f"image budget must be >= 0, got {image_budget}")
    results = Path(docs_dir) / "results"
    page, assets = results / f"{name}.md", results / name
    _refuse_clobber(page, assets, force)

    summary = _read_json(folder / "summary.json")
    config = _read_json(folder / "config.json") or dict(summary.get("config") or {})
    code_version = _code_version(folder, summary)
    given_title = title
    title = title or f"Results: {config.get('name') or name}"
    body, figures, skipped = _rewrite(report.read_text(encoding="utf-8"), folder, name, image_budget)
    if config:
        figures["config.json"] = (json.dumps(config, indent=1, sort_keys=True) + "\n").encode()
    produced = _produced_by(config, command)
    shown = command or (f"vk evaluate --config {config['name']}" if config.get("name") else "vk evaluate")

    meta = [
        "---",
        f"title: {_yaml_quote(title)}",
        f"generated_by: {GENERATED_BY}",
        f"source: {_yaml_quote(str(folder))}",
        f"config: {_yaml_quote(str(config.get('name', '')))}",
        f"code_version: {_yaml_quote(code_version)}",
        "---",
        "",
    ]
    regenerate = (
        f"vk docs results {folder} --name {name}" + (f' --title "{given_title}"' if given_title else "") + " --force"
    )
    head = [
        f"# {title}",
        "",
        '!!! info "Generated page: do not edit"',
        f"    Written by `{GENERATED_BY}` from the evaluation result folder `{folder}`; to change it, run the",
        "    evaluation again and regenerate the page:",
        "",
        f"    ```text\n    {regenerate}\n    ```",
        "",
        "| provenance | |",
        "| --- | --- |",
        *produced,
    ]
    if config:
        head.append(f"| evaluation config | `{config.get('name', '?')}` ([config.json]({name}/config.json)) |")
    head.append(f"| code version | `{code_version}` |")
    if model := summary.get("model"):
        head.append(f"| kernel | {model} |")
    if "episodes" in summary:
        wall = summary.get("wall_s")
        workers = summary.get("workers")
        line = f"| episodes | {summary['episodes']}"
        if isinstance(wall, (int, float)):
            line += f"; wall time {wall:.0f} s"
        if workers:
            line += f" on {workers} workers"
        head.append(line + " |")
    n_figures = len(figures) - (1 if config else 0)
    figure_bytes = sum(len(d) for k, d in figures.items() if k != "config.json")
    note = f"{n_figures} of {n_figures + len(skipped)} copied ({figure_bytes / 1e6:.2f} MB, compressed)"
    if skipped:
        note += "; the others are in the result folder"
    head += [f"| figures | {note} |", ""]

    text = "\n".join(meta + head) + "\n" + _drop_title(body)
    if assets.exists():
        shutil.rmtree(assets)
    assets.mkdir(parents=True)
    for file, data in figures.items():
        (assets / file).write_bytes(data)
    tmp = page.with_name(f".{page.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(page)
    index = write_index(results)
    return ResultPage(page, assets, title, shown, code_version, sorted(figures), skipped, figure_bytes, index)


# --- the index -----------------------------------------------------------------------------------------


def write_index(results_dir: str | Path) -> Path:
    """Write ``<results_dir>/index.md``: a table of every page of the folder (title, config, code version,
    source).  Refuses (:class:`FileExistsError`) an index that was not generated."""
    results_dir = Path(results_dir)
    index = results_dir / INDEX
    if index.exists() and not _page_info(index).generated:
        raise FileExistsError(f"{index}: exists and was not generated by `{GENERATED_BY}` (never overwritten)")
    lines = [
        "---",
        "title: Results",
        f"generated_by: {GENERATED_BY}",
        "---",
        "",
        "# Results",
        "",
        '!!! info "Generated page: do not edit"',
        f"    Written by `{GENERATED_BY}`, which also writes every page listed here from an evaluation result",
        "    folder (`vk docs results RESULT_DIR --name NAME`); no number on these pages is typed by hand.",
        "",
    ]
    pages = result_pages(results_dir)
    if pages:
        lines += ["| page | config | code version | result folder |", "| --- | --- | --- | --- |"]
        for p in pages:
            meta = p.meta
            cells = [f"[{p.title}]({p.path.name})", meta.get("config") or "", meta.get("code_version") or "",
                     meta.get("source") or ""]  # fmt: skip
            lines.append("| " + " | ".join(f"`{c}`" if c and i else str(c) for i, c in enumerate(cells)) + " |")
    else:
        lines.append("No results pages yet.")
    results_dir.mkdir(parents=True, exist_ok=True)
    index.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return index
