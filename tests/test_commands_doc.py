"""docs/commands.md and the command line's --help agree: each command's documented options are exactly argparse's
(names, aliases, positionals and choices), and every command is in the page's and the README's command tables."""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from orchestration.cli import _output_parent, _parser, _run_parent

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "commands.md"
GROUPS = {"the run options": _run_parent, "the output options": _output_parent}


def _documented_actions(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))
            and a.help != argparse.SUPPRESS]


def _names(action: argparse.Action) -> set[str]:
    return set(action.option_strings) if action.option_strings else {action.metavar or action.dest}


def _argparse_options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {name: a for a in _documented_actions(parser) for name in _names(a)}


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = _parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _sections() -> dict[str, str]:
    text = DOC.read_text()
    parts = re.split(r"^## (.+)$", text, flags=re.M)
    return {title.strip(): body for title, body in zip(parts[1::2], parts[2::2])}


def _rows(body: str) -> list[str]:
    return [m.group(1).strip() for m in re.finditer(r"^\| (.+?) \| .* \|$", body, re.M)
            if m.group(1).strip() not in ("option", "---", "command")]


def _documented(body: str) -> tuple[dict[str, str], set[str]]:
    """{option name: its cell} of a section's table, and the groups it names."""
    options, groups = {}, set()
    for cell in _rows(body):
        if cell in GROUPS:
            groups.add(cell)
            continue
        for code in re.findall(r"`([^`]+)`", cell):
            options[code.split()[0]] = code
    return options, groups


def _expanded(body: str) -> dict[str, str]:
    options, groups = _documented(body)
    for g in groups:
        options.update(_documented(_sections()[g.replace("the ", "").capitalize()])[0])
    return options


def _check(options: dict[str, str], actions: dict[str, argparse.Action], where: str) -> None:
    assert set(options) == set(actions), (f"{where}: documented but not in argparse: "
                                          f"{sorted(set(options) - set(actions))}; in argparse but not documented: "
                                          f"{sorted(set(actions) - set(options))}")
    for name, code in options.items():
        choices = re.search(r"\{(.+?)\}", code)
        if choices and actions[name].choices:
            assert choices.group(1).split(",") == [str(c) for c in actions[name].choices], (where, name)


@pytest.mark.parametrize("command", sorted(_subcommands()))
def test_each_command_documents_exactly_its_options(command):
    sections = _sections()
    assert f"ssmr-cosim {command}" in sections, f"docs/commands.md has no section 'ssmr-cosim {command}'"
    _check(_expanded(sections[f"ssmr-cosim {command}"]), _argparse_options(_subcommands()[command]),
           f"ssmr-cosim {command}")


def test_the_option_groups_and_the_global_options():
    sections = _sections()
    for title, make in (("Run options", _run_parent), ("Output options", _output_parent)):
        _check(_documented(sections[title])[0], _argparse_options(make()), title)
    _check(_documented(sections["Global options"])[0], _argparse_options(_parser()), "Global options")


def test_a_command_using_a_group_has_all_of_it():
    """A section that names "the run options" is for a command whose parser has every one of them."""
    for command, parser in _subcommands().items():
        _, groups = _documented(_sections()[f"ssmr-cosim {command}"])
        own = set(_argparse_options(parser))
        for g, make in GROUPS.items():
            assert (g in groups) == (set(_argparse_options(make())) <= own), (command, g)


@pytest.mark.parametrize("page", ["docs/commands.md", "README.md"])
def test_every_command_is_in_the_command_tables(page):
    text = (ROOT / page).read_text()
    listed = set(re.findall(r"^\| `ssmr-cosim ([a-z-]+)", text, re.M))
    assert listed == set(_subcommands()), (page, sorted(set(_subcommands()) ^ listed))
