"""mkdocs hooks (``hooks:`` in ``mkdocs.yml``): the generated parts of the docs site.

* ``docs/cli.md`` and ``docs/config.md`` hold a marker line that is replaced, at build time, by the
  CLI reference (every command of ``vk``'s argparse parser) and the config reference (every field of
  every config model), rendered by :mod:`vk.cli.reference`; they cannot drift from the code.
* The ``Results`` entry of the nav (``results/index.md``) becomes a section holding the index and
  every page under ``docs/results/`` (written by ``vk docs results``), titled by its front matter.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # the checkout's vk, also without an installed package
    sys.path.insert(0, str(ROOT))

from vk.cli.reference import CLI_MARKER, CONFIG_MARKER, cli_reference, config_reference  # noqa: E402
from vk.service.docs_results import INDEX, result_pages  # noqa: E402

_GENERATED = {CLI_MARKER: cli_reference, CONFIG_MARKER: config_reference}


def on_config(config, **_):
    """Expand the nav's ``results/index.md`` into the Results section: the index, then every results page."""
    docs = Path(config["docs_dir"])
    pages = [{p.title: f"results/{p.path.name}"} for p in result_pages(docs / "results")]
    if pages and config["nav"]:
        config["nav"] = _expand(config["nav"], f"results/{INDEX}", pages)
    return config


def _expand(items, target: str, pages: list):
    out = []
    for item in items:
        if isinstance(item, dict):
            ((title, value),) = item.items()
            if value == target:
                item = {title: [target, *pages]}
            elif isinstance(value, list):
                item = {title: _expand(value, target, pages)}
        out.append(item)
    return out


def on_page_markdown(markdown: str, page, **_) -> str:
    """Replace each generator marker by what it generates (the marker alone on its line)."""
    for marker, render in _GENERATED.items():
        if marker in markdown:
            markdown = markdown.replace(marker, render())
    return markdown
