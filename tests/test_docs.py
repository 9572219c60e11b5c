"""The docs site's generated parts: the CLI and config references (vk.cli.reference, docs/hooks.py) and the
results pages (vk docs results, vk.service.docs_results)."""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
from pathlib import Path

import pytest
from PIL import Image
from pydantic import BaseModel

from vk.cli import _parser
from vk.cli import docs as docs_cli
from vk.cli.reference import (
    CLI_MARKER,
    CONFIG_MARKER,
    anchor,
    cli_reference,
    commands,
    config_fields,
    config_reference,
    exit_codes,
)
from vk.config import KINDS, PlantConfig, presets
from vk.service.docs_results import GENERATED_BY, read_front_matter, result_pages, write_index, write_result_page

ROOT = Path(__file__).resolve().parents[1]


# --- the CLI reference -------------------------------------------------------------------------------


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    """Every (words, parser) of a parser tree, walked here independently of vk.cli.reference."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for word, sub in action.choices.items():
                yield from _walk(sub, (*path, word))


def _sections(text: str) -> dict[str, str]:
    """The reference's command sections by heading id."""
    parts = re.split(r"^#{2,6} `[^`]+` \{#([a-z0-9-]+)\}$", text, flags=re.M)
    return dict(zip(parts[1::2], parts[2::2], strict=True))


def test_cli_reference_has_a_section_per_command_with_every_option():
    parser = _parser()
    text = cli_reference(parser)
    sections = _sections(text)
    walked = list(_walk(parser, ("vk",)))
    assert len(walked) > 20  # vk, its commands and the subcommands of its groups
    for words, sub in walked:
        key = anchor(*words)
        assert key in sections, f"no section for {' '.join(words)}"
        body = sections[key]
        for action in sub._actions:
            if action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
                continue
            for option in action.option_strings:
                assert f"`{option}`" in body, f"{' '.join(words)}: {option} not documented"
            if isinstance(action, argparse._SubParsersAction):
                for word in action.choices:
                    assert f"(#{anchor(*words, word)})" in body  # the group links each subcommand
    assert {"vk-train", "vk-kernel-predict", "vk-bench-mpc", "vk-vboc-horizon-check"} <= set(sections)
    assert len(sections) == len(walked)  # one section each, no duplicate anchors


def test_cli_reference_walks_nested_groups_and_renders_defaults_and_choices():
    p = argparse.ArgumentParser(prog="tool", description="a tool")
    sub = p.add_subparsers(dest="cmd", required=True)
    group = sub.add_parser("outer", help="the outer group")
    inner = group.add_subparsers(dest="inner", required=True).add_parser("mid", help="a nested group")
    leaf = inner.add_subparsers(dest="leaf", required=True).add_parser("leaf", description="the leaf")
    leaf.add_argument("path", help="a file")
    leaf.add_argument("--mode", choices=["fast", "exact"], default="exact", help="how (default: %(default)s)")
    leaf.add_argument("--hidden", help=argparse.SUPPRESS)
    leaf.add_argument("--out", metavar="DIR", help="a folder (default: results/<name>)")
    text = cli_reference(p)
    sections = _sections(text)
    assert set(sections) == {"tool", "tool-outer", "tool-outer-mid", "tool-outer-mid-leaf"}
    body = sections["tool-outer-mid-leaf"]
    assert "| `--mode` | `MODE` | `exact` | how (default: exact) (one of: `fast`, `exact`) |" in body
    assert "`path`" in body and "a file" in body
    assert "--hidden" not in body
    assert "(default: results/&lt;name>)" in body  # text, not an HTML tag
    assert "#### `tool outer mid leaf`" in text  # one heading level deeper per group
    assert [c.name for c in commands(p)] == ["tool", "tool outer", "tool outer mid", "tool outer mid leaf"]


def test_the_exit_codes_are_those_main_returns():
    from vk import cli
    from vk.config import ConfigError
    from vk.service.reach import Unreachable

    codes = {code: kinds for code, _, kinds in exit_codes()}
    assert set(codes) == {0, 1, 2, 3, 141}
    assert ConfigError in codes[2] and FileExistsError in codes[1] and Unreachable in codes[3]
    assert [(c, k) for c, k in cli.ERRORS] == [(c, tuple(codes[c])) for c, _ in cli.ERRORS]
    # main maps an error to its code by that table
    page = cli_reference()
    for code in codes:
        assert f"| {code} |" in page


# --- the config reference ----------------------------------------------------------------------------


def _paths(model: type[BaseModel], prefix: str = "") -> list[str]:
    """Every dotted field path of a model, nested models included (walked here independently)."""
    import typing

    out = []
    for name, info in model.model_fields.items():
        out.append(prefix + name)
        stack, seen = [info.annotation], []
        while stack:
            tp = stack.pop()
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                seen.append(tp)
            else:
                stack += [a for a in typing.get_args(tp) if not isinstance(a, (str, int, float, type(Ellipsis)))]
        for sub in dict.fromkeys(seen):
            many = typing.get_origin(info.annotation) is tuple or "tuple[" in str(info.annotation)
            out += _paths(sub, f"{prefix}{name}{'[].' if many else '.'}")
    return out


def test_config_reference_covers_every_field_of_every_kind():
    text = config_reference()
    total = 0
    for kind, model in KINDS.items():
        assert f"## {kind} {{#{kind}}}" in text
        for preset in presets(kind):
            assert f"`{preset}`" in text
        paths = _paths(model)
        assert [r.path for r in config_fields(model)] == paths
        for path in paths:
            assert f'<span id="{anchor(kind, path)}"></span>`{path}`' in text, f"{kind}: {path} missing"
        total += len(paths)
    assert total > 150
    assert len(re.findall(r'<span id="', text)) == total


def test_config_reference_shows_type_default_and_constraints():
    text = config_reference({"plant": PlantConfig})
    row = next(line for line in text.splitlines() if 'id="plant-input-delay"' in line)
    assert "| int | `0` | ≥ 0, ≤ 2 |" in row
    assert "``input_delay``" in row  # its description: the docstring's sentence on the field
    dt = next(line for line in text.splitlines() if 'id="plant-dt"' in line)
    assert "> 0, ≤ 0.1" in dt
    mpc = config_reference({"mpc": KINDS["mpc"]})
    assert 'id="mpc-terminal-alpha"' in mpc and "≥ 0, < 1" in mpc  # a Fraction, nested
    assert "YAML keys: `input_weight`, `r`" in mpc  # an alias
    assert '"hpipm-ocp" \\| "casadi-hpipm"' in mpc  # a Literal


# --- the hooks ---------------------------------------------------------------------------------------


def _hooks():
    spec = importlib.util.spec_from_file_location("vk_docs_hooks", ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_hooks_replace_the_markers_and_list_the_results_pages(tmp_path):
    hooks = _hooks()
    page = hooks.on_page_markdown(f"# CLI\n\n{CLI_MARKER}\n", page=None)
    assert CLI_MARKER not in page and "{#vk-simulate}" in page
    page = hooks.on_page_markdown(f"# Config\n\n{CONFIG_MARKER}\n", page=None)
    assert CONFIG_MARKER not in page and 'id="mpc-horizon"' in page
    assert hooks.on_page_markdown("# plain\n", page=None) == "# plain\n"
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "b.md").write_text("---\ntitle: Bee\n---\n\n# Bee\n")
    (tmp_path / "results" / "a.md").write_text("# Ay\n")
    config = {"docs_dir": str(tmp_path), "nav": [{"Home": "index.md"}, {"Results": "results/index.md"}]}
    out = hooks.on_config(config)
    assert out["nav"][1] == {"Results": ["results/index.md", {"Ay": "results/a.md"}, {"Bee": "results/b.md"}]}


def test_the_docs_pages_hold_the_markers():
    assert CLI_MARKER in (ROOT / "docs" / "cli.md").read_text()
    assert CONFIG_MARKER in (ROOT / "docs" / "config.md").read_text()


# --- the results pages -------------------------------------------------------------------------------


def _result_folder(root: Path) -> Path:
    folder = root / "result"
    folder.mkdir()
    for name, size in (("outcomes.png", (2800, 600)), ("worst-a@N25.png", (300, 200)), ("big.png", (900, 900))):
        Image.new("RGBA", size, (30, 90, 200, 255)).save(folder / name)
    (folder / "report.md").write_text(
        "# Evaluation report\n\n"
        "Model: m. Episodes: 4.\n\n"
        "| variant | time [s] [95 % CI] |\n| --- | --- |\n| a | 1 |\n\n"
        "![outcomes.png](outcomes.png)\n\n"
        "| episode |\n| --- |\n| [a@N25](worst-a@N25.png) |\n\n"
        "![worst-a@N25.png](worst-a@N25.png)\n\n"
        "![big.png](big.png)\n\n"
        "See [the HTML report](report.html) and [the paper](https://example.org/paper) per <variant>.\n\n"
        '## Configuration\n\n```\n{"a": [1, 2]}\n```\n'
    )
    (folder / "summary.json").write_text(json.dumps({"episodes": 4, "wall_s": 12.5, "workers": 2, "model": "m"}))
    (folder / "config.json").write_text(json.dumps({"name": "tiny-eval", "seed": 0}))
    (folder / "code_version.txt").write_text("0.1.0+gabc\n")
    return folder


def test_result_page_is_generated_with_its_figures_and_provenance(tmp_path):
    folder = _result_folder(tmp_path)
    docs = tmp_path / "docs"
    done = write_result_page(folder, "tiny", docs_dir=docs, title="Tiny run", image_budget=10**7)
    page = (docs / "results" / "tiny.md").read_text()
    meta, body = read_front_matter(page)
    assert meta["generated_by"] == GENERATED_BY and meta["code_version"] == "0.1.0+gabc"
    assert meta["title"] == "Tiny run" and meta["config"] == "tiny-eval"
    assert body.count("# Tiny run") == 1 and "# Evaluation report" not in body
    assert "do not edit" in body and f"vk docs results {folder} --name tiny" in body
    assert "`vk evaluate` with the recorded config `tiny-eval`" in body  # not a preset: the recorded config
    assert "| code version | `0.1.0+gabc` |" in body
    assert "![outcomes.png](tiny/outcomes.png)" in body
    assert "[a@N25](tiny/worst-a-N25.png)" in body  # the copied file, renamed to a safe name
    assert "report.html" not in body and "See the HTML report and" in body  # not copied: plain text
    assert "[the paper](https://example.org/paper) per &lt;variant>." in body
    assert "time \\[s\\] \\[95 % CI\\]" in body  # not a reference link
    assert '{"a": [1, 2]}' in body  # code untouched
    assets = docs / "results" / "tiny"
    assert sorted(p.name for p in assets.iterdir()) == ["big.png", "config.json", "outcomes.png", "worst-a-N25.png"]
    with Image.open(assets / "outcomes.png") as im:
        assert im.size[0] <= 1400 or im.size[1] <= 400  # downscaled
        assert im.size[0] < 2800
    assert json.loads((assets / "config.json").read_text())["name"] == "tiny-eval"
    assert done.skipped == []
    index = (docs / "results" / "index.md").read_text()
    assert "[Tiny run](tiny.md)" in index and "`0.1.0+gabc`" in index
    assert [p.title for p in result_pages(docs / "results")] == ["Tiny run"]


def test_result_page_refuses_to_clobber(tmp_path):
    folder = _result_folder(tmp_path)
    docs = tmp_path / "docs"
    write_result_page(folder, "tiny", docs_dir=docs)
    page = docs / "results" / "tiny.md"
    before = page.read_text()
    with pytest.raises(FileExistsError, match=re.escape(str(page))):
        write_result_page(folder, "tiny", docs_dir=docs, title="Other")
    assert page.read_text() == before
    write_result_page(folder, "tiny", docs_dir=docs, title="Other", force=True)
    assert "# Other" in page.read_text()
    hand = docs / "results" / "hand.md"
    hand.write_text("# Written by hand\n")
    with pytest.raises(FileExistsError, match="not generated"):
        write_result_page(folder, "hand", docs_dir=docs, force=True)
    assert hand.read_text() == "# Written by hand\n"
    with pytest.raises(ValueError, match="--name"):
        write_result_page(folder, "index", docs_dir=docs)
    with pytest.raises(FileNotFoundError, match=r"report\.md"):
        write_result_page(tmp_path, "empty", docs_dir=docs)
    (docs / "results" / "index.md").write_text("# my own index\n")
    with pytest.raises(FileExistsError, match=r"index\.md"):
        write_index(docs / "results")


def test_result_page_keeps_the_image_budget(tmp_path):
    folder = _result_folder(tmp_path)
    docs = tmp_path / "docs"
    done = write_result_page(folder, "tiny", docs_dir=docs, image_budget=0)
    body = (docs / "results" / "tiny.md").read_text()
    assert done.copied == ["config.json"] and len(done.skipped) == 3
    assert "*Figure `outcomes.png`: in the result folder (not copied to the site).*" in body
    assert "| a@N25 |" in body  # its link dropped with its figure
    assert "0 of 3 copied" in body


def test_docs_results_command(tmp_path, capsys):
    folder = _result_folder(tmp_path)
    p = argparse.ArgumentParser(prog="vk")
    docs_cli.add_parser(p.add_subparsers(dest="command", required=True))
    argv = ["docs", "results", str(folder), "--name", "tiny", "--docs-dir", str(tmp_path / "d"), "--json"]
    args = p.parse_args([*argv, "--image-budget", "0.01"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["page"] == str(tmp_path / "d" / "results" / "tiny.md") and out["image_bytes"] <= 10_000
    args = p.parse_args(argv)
    with pytest.raises(FileExistsError, match="--force"):
        args.func(args)
    with pytest.raises(SystemExit):
        p.parse_args([*argv, "--image-budget", "-1"])
    with pytest.raises(SystemExit):  # a usage error (exit 2), before anything is read
        p.parse_args(["docs", "results", str(folder), "--name", "Bad Name"])
    assert "a page name is lower-case letters" in capsys.readouterr().err
